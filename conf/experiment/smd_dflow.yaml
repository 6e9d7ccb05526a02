# @package _global_
# The paper's maritime run: D-Flow on the SMD on-board videos, the sea below the horizon as target.
# python -m dflow.train experiment=smd_dflow
defaults:
  - override /data: smd
  - override /model: dflow
  - override /loss: bce
label: D-Flow (SMD)
trainer:
  max_epochs: 20
