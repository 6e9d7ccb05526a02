# @package _global_
# The paper's "D-Flow_Focal" (comparison figures): python -m dflow.train experiment=spl_dflow_focal
defaults:
  - override /data: spl
  - override /model: dflow
  - override /loss: focal
label: D-Flow_Focal
trainer:
  max_epochs: 20
