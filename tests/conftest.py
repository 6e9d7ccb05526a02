"""Shared helpers: composing the project's Hydra configs and running its commands."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from dflow.config import config_dir, plain

REPO_ROOT = Path(__file__).resolve().parents[1]
# for a subprocess whose config names a test callback (`+callbacks.x._target_=tests.helpers...`)
WITH_TEST_HELPERS = {"PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}


_SMOKE_HOME: list[Path] = []  # this session's folder for the smoke set (set by the fixture below)
_SCRATCH: list[Path] = []  # this session's folder for what would go to the user's caches (below)
_SCRATCH_VARIABLES = ("DFLOW_CACHE_DIR", "HYPOTHESIS_STORAGE_DIRECTORY")
_OUTER_VALUES: dict[str, str | None] = {}


def pytest_configure(config):
    """The tests write only under temporary folders: paths.cache_dir's default (DFLOW_CACHE_DIR,
    else ~/.cache/dflow) and Hypothesis's storage (its example database and the constants it
    caches, else .hypothesis/ in the working folder) go to a folder of this session's, removed at
    its end; the commands the tests start inherit both."""
    _SCRATCH[:] = [Path(tempfile.mkdtemp(prefix="dflow-tests-"))]
    for variable, folder in zip(_SCRATCH_VARIABLES, ("cache", "hypothesis"), strict=True):
        _OUTER_VALUES[variable] = os.environ.get(variable)
        os.environ[variable] = str(_SCRATCH[0] / folder)


def pytest_unconfigure(config):
    for variable, value in _OUTER_VALUES.items():
        if value is None:
            os.environ.pop(variable, None)
        else:
            os.environ[variable] = value
    for folder in _SCRATCH:
        shutil.rmtree(folder, ignore_errors=True)
    _SCRATCH.clear()


@pytest.fixture(scope="session", autouse=True)
def _smoke_home(tmp_path_factory):
    _SMOKE_HOME[:] = [tmp_path_factory.mktemp("smoke-cache")]
    yield
    _SMOKE_HOME.clear()


def seed_cache(cache_dir: Path) -> Path:
    """cache_dir with a copy of the tiny synthetic SPL set that debug=smoke trains on
    (conf/data/spl.yaml's smoke_synthetic; generated in this process once per session) unless it
    has one: a command pointed at it finds the set already generated, as every run after a data
    set's first does. The copy is the command's own to change. Returns cache_dir."""
    from dflow.data.datamodule import resolve_root

    synthetic = plain(OmegaConf.load(config_dir() / "data" / "spl.yaml").smoke_synthetic)
    source = resolve_root("spl", None, synthetic, _SMOKE_HOME[0])
    if not (Path(cache_dir) / source.name).exists():
        shutil.copytree(source, Path(cache_dir) / source.name)
    return Path(cache_dir)


def paths_under(base: Path, *, fresh_data: bool = False) -> list[str]:
    """The overrides that put a command's logs, cache and data under base; the cache starts with
    the smoke set already generated unless fresh_data."""
    if not fresh_data:
        seed_cache(Path(base) / "cache")
    return [f"paths.log_dir={base / 'logs'}", f"paths.cache_dir={base / 'cache'}"]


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


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """A D-Flow_small checkpoint of a smoke run and the first 9 frames of one synthetic SPL
    sequence, (base folder, checkpoint, frame paths): what predict, export and bench deploy."""
    base = tmp_path_factory.mktemp("predict")
    result = run_module(
        "dflow.train", "model=dflow_small", "debug=smoke", "test=false", "logger=csv", *paths_under(base), cwd=base
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (ckpt,) = (base / "logs" / "train" / "runs").glob("*/checkpoints/last.ckpt")
    sequence = sorted((base / "cache").glob("synthetic_spl_*/*/frames"))[0]
    return base, ckpt, sorted(sequence.glob("*.png"))[:9]
