# @package _global_
# The paper's "D-Flow_small" (BCE), Table "Quantitative Results": python -m dflow.train experiment=spl_dflow_small_bce
defaults:
  - override /data: spl
  - override /model: dflow_small
  - override /loss: bce
label: D-Flow_small
trainer:
  max_epochs: 20
