# python -m dflow.train [group=option ...] [key=value ...]
# Groups are the folders beside this file; `python -m dflow.train --help` lists their options.
defaults:
  - _self_
  - data: spl
  - trainer: default    # before the model: a model's recipe (conf/recipe) may set trainer keys
  - model: dflow
  - cell: convmgu
  - colour: null        # null: the model's own colours; e.g. colour=rgb_hsv swaps them
  - loss: bce
  - optim: adam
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
# torch.compile the network (fuses the cells' element-wise gate arithmetic, so a training step
# runs faster once compiled). auto: compile when the run plans enough steps to pay the compile
# back (dflow.training.precision); true | false
compile: auto
# reuse: glibc keeps large freed blocks for the next step instead of unmapping them (a training
# step at 320x240 then spends almost no system time on page faults; dflow.training.memory) | system
allocator: reuse
# the training task (dflow.training.task.SegmentationTask)
task:
  # the frames of a training clip the loss is taken on: every (each frame after the warm-up) |
  # last (the paper's one-step prediction: the last frame's mask only)
  supervise: every
  # frames at the start of each sequence (window clips: of each clip) left unsupervised
  warmup: 0
  # the first low_res_epochs epochs train on smaller batches, low_res_factor times smaller per
  # side (about factor^2 times cheaper steps); the rest, test and the shipped model at full size.
  # low_res_mode: crop (a random window of each clip at the data's own resolution: a fully
  # convolutional cell learns at the scale it runs at) | resize (whole frames shrunk by block
  # means: progressive resizing).
  low_res_epochs: 4
  low_res_factor: 4
  low_res_mode: crop
  # resize mode: validate the low-res epochs at their training size too (the logits scaled back to
  # the frame's; about factor^2 times cheaper); crop-mode epochs validate at full size. false:
  # every epoch at full size
  low_res_val: true
# after fitting, test the best checkpoint (by val Dice) on the test split
test: true
# the run's folder name (logs/train/runs/<run_name>); the start time unless given
run_name: ${now:%Y-%m-%d}_${now:%H-%M-%S}
# resume: `last` is this run's own checkpoints/last.ckpt (a fresh start while there is none, so the
# first launch and a restart after a kill are the same command), or a path to any .ckpt
ckpt_path: null
# fine-tune: start from the weights of a checkpoint of the same model (pretrained:<name>, or a .ckpt)
init: null
# a NaN or infinite loss or gradient: stop (before the optimiser step, keeping the weights and
# checkpoints good) | skip (drop that batch's update and go on)
on_nonfinite: stop
