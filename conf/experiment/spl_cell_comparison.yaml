# @package _global_
# D-Flow with each recurrent cell on SPL, as one sweep: python -m dflow.train -m experiment=spl_cell_comparison
# convmgu (the paper's), convlstm (Shi et al.), conv3d (causal 3D-CNN), convmgu_block (the paper's block).
defaults:
  - override /data: spl
  - override /model: dflow
  - override /loss: bce
label: cell=${hydra:runtime.choices.cell}
trainer:
  max_epochs: 20
hydra:
  sweeper:
    params:
      cell: convmgu,convlstm,conv3d,convmgu_block
