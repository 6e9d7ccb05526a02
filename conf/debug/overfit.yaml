# @package _global_
# Overfit a few training batches: a model that can learn drives their Dice above 0.95 in well
# under a minute (tests/test_learning.py holds D-Flow_small to it); one whose output is constant,
# or whose gradients never reach its cells, stays far below. Tiny synthetic frames at 64x48, no
# augmentation, a fixed order of the same 4 batches every epoch.
data:
  root: null
  width: 64
  height: 48
  clip_len: 3
  train_clip_len: null   # training clips of clip_len frames, one ending at every frame
  clip_stride: 1
  batch_size: 2
  eval_batch_size: 4
  augment: false
  synthetic: ${data.smoke_synthetic}
compile: false
task:
  low_res_epochs: 0   # the batches as they are: a learning test of the model at the data size
test: false
trainer:
  overfit_batches: 4
  max_epochs: 30
  log_every_n_steps: 1
  # fp32 on every machine (auto is bf16 on CPUs with AMX): the tests take one numeric path
  precision: 32-true
