# @package _global_
# The paper's "D-Flow_small" (BCE), Table "Quantitative Results": python -m dflow.train experiment=spl_dflow_small_bce
defaults:
  - override /data: spl
  - override /model: dflow_small
  - override /loss: bce
label: D-Flow_small
trainer:
  check_val_every_n_epoch: 1   # validate every epoch, as the paper's runs
  max_epochs: 20
# the paper's training: clips from a zero state, the loss on each clip's last frame only
task:
  supervise: last
  low_res_epochs: 0   # every epoch at the data's resolution
data:
  train_batches: windows
  train_clip_len: null   # 4-frame clips (data.clip_len), one ending at every frame
  clip_stride: 1
  batch_size: 4
