# @package _global_
# The paper's colour-space ablation (appendix, Table "Experiment Settings"), on SMD, as one sweep:
#   python -m dflow.train -m experiment=smd_colour_ablation
#   python -m dflow.report <the sweep folder>      # the learning-curve figure
# Single flow: RGB, HSV, YUV; double flow: RGB+YUV, RGB+HSV, HSV+YUV, RGB+YUV(Y only).
defaults:
  - override /data: smd
  - override /model: dflow
  - override /loss: bce
label: ${hydra:runtime.choices.colour}
trainer:
  check_val_every_n_epoch: 1   # validate every epoch, as the paper's runs
  max_epochs: 100       # the paper compares the curves at the 100th epoch
hydra:
  sweeper:
    params:
      colour: rgb,hsv,yuv,rgb_yuv,rgb_hsv,hsv_yuv,rgb_y
# the paper's training: clips from a zero state, the loss on each clip's last frame only
task:
  supervise: last
  low_res_epochs: 0   # every epoch at the data's resolution
data:
  train_batches: windows
  train_clip_len: null   # 4-frame clips (data.clip_len), one ending at every frame
  clip_stride: 1
