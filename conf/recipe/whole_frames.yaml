# @package _global_
# Whole frames at the data's size, 4-frame clips (one ending at every frame), 4 per step,
# validated after every epoch: for a model cheap enough to train at the size it runs at and whose
# context reaches across the frame (ContextFlow). A model config chooses it in its defaults list;
# the command line still overrides any key (`~recipe@_global_` drops the recipe altogether).
task:
  low_res_epochs: 0
trainer:
  check_val_every_n_epoch: 1
data:
  train_clip_len: null
  clip_stride: 1
  batch_size: 4
  augment:                # colour jitter as well: the turf of other venues is not the training set's green
    saturation: 0.4
    hue: 0.1
