# @package _global_
# One training and one validation batch, no checkpoints or logs: does it run at all?
trainer:
  fast_dev_run: true
test: false
compile: false
