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
# resume from this checkpoint
ckpt_path: null
