# @package _global_
# D-Flow with each recurrent cell on SPL, as one sweep: python -m dflow.train -m experiment=spl_cell_comparison
# convmgu (the paper's), convlstm (Shi et al.), conv3d (causal 3D-CNN), convmgu_block (the paper's block).
defaults:
  - override /data: spl
  - override /model: dflow
  - override /loss: bce
label: cell=${hydra:runtime.choices.cell}
trainer:
  check_val_every_n_epoch: 1   # validate every epoch, as the paper's runs
  max_epochs: 20
hydra:
  sweeper:
    params:
      cell: convmgu,convlstm,conv3d,convmgu_block
# the paper's training: clips from a zero state, the loss on each clip's last frame only
task:
  supervise: last
  low_res_epochs: 0   # every epoch at the data's resolution
data:
  train_batches: windows
  train_clip_len: null   # 4-frame clips (data.clip_len), one ending at every frame
  clip_stride: 1
  batch_size: 4
