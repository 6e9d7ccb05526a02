"""Multiruns as a user starts them: jobs in parallel worker processes (launcher=local_parallel),
on SLURM (launcher=slurm: the resolved resources and the sbatch script submitit writes) and through
submitit's local executor end to end, and an Optuna search (hparams_search=spl_optuna), each on the
smoke-sized synthetic set. The launchers and the sweeper are optional extras (dflow[launchers],
dflow[optuna]) that the dev extra installs: a test whose plugin is missing or broken fails."""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from tests.conftest import REPO_ROOT, seed_cache

FAST = ["debug=smoke", "test=false", "callbacks=none", "logger=csv"]
# the probe reports the pids and torch threads of the process that fitted a job (tests/helpers.py)
PROBE = "+callbacks.probe._target_=tests.helpers.ProcessProbe"
# the variables joblib sets in its workers to share the cores among them
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "BLIS_NUM_THREADS")
# two nodes of four GPUs (++: trainer=default has no num_nodes key, trainer=ddp has one)
TWO_NODES_OF_FOUR = ["trainer.devices=4", "++trainer.num_nodes=2", "hydra.launcher.partition=gpu"]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    """One synthetic smoke set for every sweep here, generated before the parallel jobs need it."""
    return seed_cache(tmp_path_factory.mktemp("cache"))


def sweep(base: Path, cache: Path, *overrides: str, env: dict | None = None, unset: tuple = (), timeout: int = 600):
    """`python -m dflow.train -m overrides...` under base, with env added and the variables in unset
    removed; returns (the pid of that process, its CompletedProcess).

    One torch thread per process unless unset: on a busy machine, torch's default of one thread per
    core makes a smoke job ten times slower."""
    paths = [f"paths.log_dir={base / 'logs'}", f"paths.cache_dir={cache}"]
    args = [sys.executable, "-m", "dflow.train", "-m", *overrides, *paths]
    python_path = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH")) if p)
    full_env = {**os.environ, "PYTHONPATH": python_path, "OMP_NUM_THREADS": "1", **(env or {})}
    for var in unset:
        full_env.pop(var, None)
    with subprocess.Popen(args, cwd=base, env=full_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as p:
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            raise
    return p.pid, subprocess.CompletedProcess(args, p.returncode, out, err)


def plugin(name: str) -> None:
    """Import the Hydra plugin hydra_plugins.<name>, which the dev extra installs: a missing or
    broken one fails the test instead of skipping it."""
    importlib.import_module(f"hydra_plugins.{name}")


def sweep_dir(base: Path) -> Path:
    (folder,) = (base / "logs" / "train" / "multiruns").iterdir()
    return folder


def job_dirs(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))


def job_config(job: Path, name: str = "config") -> dict:
    return yaml.safe_load((job / ".hydra" / f"{name}.yaml").read_text())


def report(result) -> str:
    return result.stdout[-3000:] + result.stderr[-3000:]


def test_local_parallel_runs_each_job_in_a_worker_process_of_its_own(tmp_path, cache_dir):
    plugin("hydra_joblib_launcher")
    from joblib import cpu_count

    # without thread variables in the shell, joblib's own share of the cores applies
    pid, result = sweep(
        tmp_path, cache_dir, "launcher=local_parallel", "loss=bce,focal", *FAST, PROBE, unset=THREAD_VARS
    )
    assert result.returncode == 0, report(result)
    jobs = job_dirs(sweep_dir(tmp_path))
    assert [j.name for j in jobs] == ["0", "1"]
    assert [job_config(j)["loss"]["name"] for j in jobs] == ["bce", "focal"]  # each job its own override
    metrics = [json.loads((j / "metrics.json").read_text()) for j in jobs]
    assert all(0.0 <= m["val/dice"] <= 1.0 for m in metrics)
    # two worker processes, both started by the launching process
    assert len({m["probe/pid"] for m in metrics}) == 2 and pid not in {m["probe/pid"] for m in metrics}
    assert [m["probe/parent_pid"] for m in metrics] == [pid, pid]
    # joblib starts each of its n_jobs=2 workers with OMP_NUM_THREADS = cores // 2, which torch follows
    assert [m["probe/torch_threads"] for m in metrics] == [max(cpu_count() // 2, 1)] * 2


def test_slurm_launcher_asks_for_one_task_per_device_on_each_node(compose_config):
    plugin("hydra_submitit_launcher")
    cfg = compose_config(["launcher=slurm", *TWO_NODES_OF_FOUR])
    launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    assert launcher["_target_"].endswith("SlurmLauncher")
    assert (launcher["nodes"], launcher["tasks_per_node"], launcher["gpus_per_node"]) == (2, 4, 4)
    assert launcher["partition"] == "gpu"
    assert launcher["submitit_folder"].startswith(str(cfg.hydra.sweep.dir))
    default = OmegaConf.to_container(compose_config(["launcher=slurm"]).hydra.launcher, resolve=True)
    assert (default["nodes"], default["tasks_per_node"], default["partition"]) == (1, 1, None)
    # the plugin's own config, without dflow's launcher file, composes with dflow's config too
    assert compose_config(["hydra/launcher=submitit_slurm"]).hydra.launcher._target_.endswith("SlurmLauncher")


def test_slurm_sbatch_script_as_submitted(tmp_path, cache_dir):
    """The script submitit hands to sbatch, caught by a stand-in sbatch that submits nothing."""
    plugin("hydra_submitit_launcher")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    captured = tmp_path / "sbatch_script.sh"
    stand_in = f'#!/bin/sh\ncp "$1" {captured}\necho "sbatch: stand-in, nothing submitted" >&2\nexit 1\n'
    (bin_dir / "sbatch").write_text(stand_in)
    (bin_dir / "srun").write_text("#!/bin/sh\nexit 1\n")  # submitit looks for srun before it submits
    for tool in ("sbatch", "srun"):
        (bin_dir / tool).chmod(0o755)
    env = {"PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    _, result = sweep(tmp_path, cache_dir, "launcher=slurm", *TWO_NODES_OF_FOUR, "loss=bce,focal", *FAST, env=env)
    assert result.returncode != 0 and "stand-in, nothing submitted" in result.stderr, report(result)
    script = captured.read_text()
    sbatch = dict(re.findall(r"^#SBATCH --([\w-]+)=(\S+)$", script, re.M))
    assert (sbatch["nodes"], sbatch["ntasks-per-node"], sbatch["gpus-per-node"]) == ("2", "4", "4")
    assert sbatch["partition"] == "gpu"
    assert sbatch["array"] == "0-1%2"  # the sweep's two jobs, as one job array
    assert sbatch["output"].startswith(str(sweep_dir(tmp_path) / ".submitit"))
    assert script.index("# setup\n") < script.index("\nsrun ")
    setup = script.split("# setup\n", 1)[1].split("\n\n", 1)[0]
    # the setup hook gives torch the task's CPUs, and leaves OMP_NUM_THREADS unset when SLURM gives none
    shell = ["sh", "-c", f'{setup}\necho "[$OMP_NUM_THREADS]"']
    given = subprocess.run(shell, env={"PATH": os.environ["PATH"], "SLURM_CPUS_PER_TASK": "8"}, capture_output=True)
    assert given.stdout.decode().strip() == "[8]"
    none = subprocess.run(shell, env={"PATH": os.environ["PATH"]}, capture_output=True)
    assert none.stdout.decode().strip() == "[]"


def test_submitit_local_runs_a_job_end_to_end(tmp_path, cache_dir):
    plugin("hydra_submitit_launcher")
    pid, result = sweep(tmp_path, cache_dir, "hydra/launcher=submitit_local", "loss=focal", *FAST, PROBE)
    assert result.returncode == 0, report(result)
    folder = sweep_dir(tmp_path)
    (job,) = job_dirs(folder)
    metrics = json.loads((job / "metrics.json").read_text())
    assert 0.0 <= metrics["val/dice"] <= 1.0
    assert job_config(job)["loss"]["name"] == "focal"
    # submitit's local job id is the pid of the process it started, whose task process fitted the model
    job_id = str(job_config(job, "hydra")["hydra"]["job"]["id"])
    assert metrics["probe/parent_pid"] == int(job_id) and pid not in (metrics["probe/pid"], int(job_id))
    assert (folder / ".submitit" / job_id / f"{job_id}_0_result.pkl").is_file()


def test_optuna_search_keeps_the_best_trial(tmp_path, cache_dir):
    plugin("hydra_optuna_sweeper")
    _, result = sweep(tmp_path, cache_dir, "hparams_search=spl_optuna", "hydra.sweeper.n_trials=3", *FAST)
    assert result.returncode == 0, report(result)
    folder = sweep_dir(tmp_path)
    jobs = job_dirs(folder)
    assert [j.name for j in jobs] == ["0", "1", "2"]
    trials = []
    for job in jobs:
        overrides = dict(o.split("=", 1) for o in job_config(job, "overrides"))
        params = {k: overrides[k] for k in ("optim.lr", "loss", "model.hidden_channels")}
        config = job_config(job)
        assert 3e-4 <= float(params["optim.lr"]) <= 3e-2 and config["optim"]["lr"] == float(params["optim.lr"])
        assert params["loss"] in ("bce", "focal", "dice") and config["loss"]["name"] == params["loss"]
        # a list-valued choice reaches the model as the list
        assert config["model"]["hidden_channels"] == yaml.safe_load(params["model.hidden_channels"])
        assert config["model"]["hidden_channels"] in ([10, 10], [20, 20], [30, 30])
        trials.append((params, json.loads((job / "metrics.json").read_text())["val/dice"]))
    assert len({tuple(p.values()) for p, _ in trials}) == 3  # three different trials
    results = yaml.safe_load((folder / "optimization_results.yaml").read_text())
    best_params, best_dice = max(trials, key=lambda t: t[1])
    # maximised: dflow.train returns val/dice where nothing streams (callbacks=none)
    assert results["best_value"] == pytest.approx(best_dice, rel=1e-9)
    assert {k: str(v) for k, v in results["best_params"].items()} == best_params
