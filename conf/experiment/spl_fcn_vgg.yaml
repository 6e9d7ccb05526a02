# @package _global_
# The paper's FCN(VGG) baseline (single frame, 33.6M parameters against the paper's 32M):
# python -m dflow.train experiment=spl_fcn_vgg. Trained from scratch (no ImageNet weights here).
defaults:
  - override /data: spl
  - override /model: fcn_vgg
  - override /loss: bce
label: FCN(VGG)
optim:
  lr: 1.0e-4          # 33.6M weights from scratch: Adam at D-Flow's 1e-3 diverges in the first epoch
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
