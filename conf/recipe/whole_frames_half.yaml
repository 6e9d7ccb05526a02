# @package _global_
# Whole frames shrunk to half size by block means for the first task.low_res_epochs epochs (all 4
# of the default run; progressive resizing), tested at full size; 4-frame clips (one ending at
# every frame), 4 per step, validated after every epoch: for Fast-SCNN and D-Flow_cpu, whose
# random 80x60 crops of the default run are too small for their strided encoders.
task:
  low_res_factor: 2
  low_res_mode: resize
trainer:
  check_val_every_n_epoch: 1
data:
  train_clip_len: null
  clip_stride: 1
  batch_size: 4
