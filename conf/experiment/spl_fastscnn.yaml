# @package _global_
# The paper's Fast-SCNN baseline (single frame, 1.1M parameters): python -m dflow.train experiment=spl_fastscnn
# It sees the last frame of the same clips as D-Flow, so all models are scored on the same frames.
defaults:
  - override /data: spl
  - override /model: fastscnn
  - override /loss: bce
label: Fast-SCNN
trainer:
  max_epochs: 20
