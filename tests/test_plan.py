"""The run plan against what Lightning then does: where checkpoints go, and how many optimiser
steps compile=auto weighs (a smoke-sized run, a few steps)."""

from __future__ import annotations

from pathlib import Path

from dflow.training.plan import plan_run
from tests.conftest import paths_under

QUIET = ["debug=smoke", "test=false", "logger=csv"]


def planned(compose_config, base: Path, *overrides: str):
    cfg = compose_config(
        [*QUIET, *paths_under(base), f"paths.output_dir={base / 'run'}", *overrides], return_hydra_config=False
    )
    return plan_run(cfg)


def test_every_checkpoint_goes_to_the_checkpoint_dir(compose_config, tmp_path):
    # callbacks=none writes none: Lightning's own default checkpoint would go to the logger's folder
    for callbacks in ("default", "none"):
        plan = planned(compose_config, tmp_path, f"callbacks={callbacks}")
        folders = {Path(cb.dirpath) if cb.dirpath else None for cb in plan.trainer.checkpoint_callbacks}
        assert folders == ({plan.checkpoints} if callbacks == "default" else set()), callbacks


def test_compile_auto_weighs_the_steps_the_run_takes(compose_config, tmp_path, monkeypatch):
    """The epoch limit ends this run after 2 optimiser steps (3 batches, 2 per step: the last
    epoch's odd batch steps too), long before max_steps=500: compile=auto is handed 2. A resumed
    run is handed the steps it has left."""
    import dflow.training.plan
    import dflow.training.task

    weighed = []

    def record(setting, accelerator, net, steps):
        weighed.append(steps)
        return False

    for module in (dflow.training.plan, dflow.training.task):
        monkeypatch.setattr(module, "resolve_compile", record, raising=False)
    limits = ["trainer.max_epochs=1", "+trainer.max_steps=500", "+trainer.limit_train_batches=3"]
    limits += ["+trainer.accumulate_grad_batches=2", "+trainer.limit_val_batches=1", "trainer.log_every_n_steps=1"]
    plan = planned(compose_config, tmp_path, "compile=auto", "callbacks=none", *limits)
    plan.trainer.fit(plan.task, datamodule=plan.datamodule)
    assert plan.trainer.global_step == 2
    assert weighed == [2]
    # a 1-epoch run of 2 batches (2 steps) resumed with 3 epochs: 3 * 2 - 2 = 4 steps are left
    limits = ["+trainer.limit_train_batches=2", "+trainer.limit_val_batches=1", "trainer.log_every_n_steps=1"]
    for epochs, resume in ((1, None), (3, tmp_path / "last.ckpt")):
        plan = planned(
            compose_config, tmp_path, "compile=auto", "callbacks=none", f"trainer.max_epochs={epochs}", *limits
        )
        plan.trainer.fit(plan.task, datamodule=plan.datamodule, ckpt_path=resume)
        plan.trainer.save_checkpoint(tmp_path / "last.ckpt")
    assert plan.trainer.global_step == 6
    assert weighed == [2, 2, 4]
