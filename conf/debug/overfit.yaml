# @package _global_
# Overfit a few training batches: the loss should go towards zero if the model can learn.
trainer:
  overfit_batches: 4
  max_epochs: 30
data:
  augment: false
test: false
