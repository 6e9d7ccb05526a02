# python -m dflow.train [group=option ...] [key=value ...]
# Groups are the folders beside this file; `python -m dflow.train --help` lists their options.
defaults:
  - _self_
  - data: spl
  - model: dflow
  - cell: convmgu
  - colour: null        # null: the model's own colours; e.g. colour=rgb_hsv swaps them
  - loss: bce
  - optim: adam
  - trainer: default
  - callbacks: default
  - logger: tensorboard
  - paths: default
  - hydra: default
  - experiment: null
  - launcher: null      # launcher=slurm | local_parallel: where a multirun's jobs run
  - hparams_search: null  # e.g. hparams_search=spl_optuna: an Optuna search over a sweep
  - debug: null

task_name: train
# a name for this run in tables and figures (dflow.eval, dflow.report); experiments set it
label: null
seed: 42
# torch.compile the network (fuses the cells' element-wise gate arithmetic; about 2x faster
# training on CPU after a compile of under a minute); false for quick runs
compile: true
# after fitting, test the best checkpoint (by val Dice) on the test split
test: true
# the run's folder name (logs/train/runs/<run_name>); the start time unless given
run_name: ${now:%Y-%m-%d}_${now:%H-%M-%S}
# resume: `last` is this run's own checkpoints/last.ckpt (a fresh start while there is none, so the
# first launch and a restart after a kill are the same command), or a path to any .ckpt
ckpt_path: null
# a NaN or infinite loss or gradient: stop (before the optimiser step, keeping the weights and
# checkpoints good) | skip (drop that batch's update and go on)
on_nonfinite: stop
