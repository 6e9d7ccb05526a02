"""Shared helpers: composing the project's Hydra configs and running its commands."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from dflow.config import config_dir

REPO_ROOT = Path(__file__).resolve().parents[1]
# for a subprocess whose config names a test callback (`+callbacks.x._target_=tests.helpers...`)
WITH_TEST_HELPERS = {"PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}


@pytest.fixture
def compose_config():
    """compose_config(overrides, config_name="train") -> DictConfig, composed as the CLI would."""

    def _compose(overrides: list[str] | None = None, config_name: str = "train", return_hydra_config: bool = True):
        GlobalHydra.instance().clear()
        with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
            return compose(config_name, overrides=overrides or [], return_hydra_config=return_hydra_config)

    yield _compose
    GlobalHydra.instance().clear()


def run_module(module: str, *args: str, cwd: Path, env: dict[str, str] | None = None, timeout: int = 600):
    """Run `python -m module args...` in a subprocess; returns the CompletedProcess (output captured)."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=cwd,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
