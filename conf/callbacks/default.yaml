# Checkpoints (best by val Dice, and last) and a progress bar.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch{epoch:03d}-val_dice{val/dice:.4f}"
  monitor: val/dice
  mode: max
  save_last: true
  auto_insert_metric_name: false
progress_bar:
  _target_: dflow.callbacks.progress_bar   # rich in a terminal, tqdm lines in a log file
  refresh_rate: 1
  log_refresh_rate: 20
