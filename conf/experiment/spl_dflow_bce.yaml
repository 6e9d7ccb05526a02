# @package _global_
# The paper's "D-Flow" (BCE), Table "Quantitative Results": python -m dflow.train experiment=spl_dflow_bce
defaults:
  - override /data: spl
  - override /model: dflow
  - override /loss: bce
label: D-Flow
trainer:
  max_epochs: 20
