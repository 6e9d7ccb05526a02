# @package _global_
# A run of a few seconds on a tiny synthetic set at 64x48: for tests and quick checks.
data:
  root: null
  width: 64
  height: 48
  clip_len: 3
  train_clip_len: null   # training clips of clip_len frames, one ending at every frame
  clip_stride: 1
  batch_size: 2
  eval_batch_size: 4
  synthetic: ${data.smoke_synthetic}   # each data set's own tiny synthetic stand-in
compile: false
trainer:
  max_epochs: 1
  log_every_n_steps: 1
  # fp32 on every machine (auto is bf16 on CPUs with AMX): the tests take one numeric path
  precision: 32-true
