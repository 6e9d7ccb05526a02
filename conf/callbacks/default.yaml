# Checkpoints: the best by streaming val Dice (the split's sequences streamed with the state
# carried, as the model is deployed: callbacks.streaming), and last.ckpt rewritten after every epoch (ModelCheckpoint's
# own save_last only writes when a top-k checkpoint is written, so it would lag behind), and a
# progress bar.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.checkpoint_dir}
  filename: "epoch{epoch:03d}-val_dice_stream{val/dice_stream:.4f}"
  monitor: val/dice_stream
  mode: max
  save_top_k: 1
  auto_insert_metric_name: false
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.checkpoint_dir}
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  # after every training epoch, validated or not (trainer.check_val_every_n_epoch skips some)
  save_on_train_epoch_end: true
  enable_version_counter: false
# last.ckpt within an epoch too, for long epochs: callbacks.step_checkpoint.every_n_train_steps=500
# (0: off). A run resumed from such a checkpoint trains the rest of that epoch only.
step_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.checkpoint_dir}
  filename: last
  monitor: null
  save_top_k: 1
  every_n_train_steps: 0
  every_n_epochs: 0
  enable_version_counter: false
progress_bar:
  _target_: dflow.callbacks.progress.progress_bar   # rich in a terminal, tqdm lines in a log file
  refresh_rate: 1
  log_refresh_rate: 20
# IoU, silhouette, Dice against exact labels and temporal agreement at validation and test
quality:
  _target_: dflow.callbacks.quality.SegmentationQuality
  sample_size: 1024      # pixels per image for the silhouette (seeded, the same for every model)
  features: rgb          # colour space of the silhouette's pixel features
  seed: 0
# every val and test sequence streamed from its first frame to its last, the state carried:
# <split>/dice_stream (the headline), iou_stream, dice_exact_stream, temporal_agreement_stream, and
# the drift pair dice_stream_first / dice_stream_last over each sequence's first and last frames
streaming:
  _target_: dflow.callbacks.streaming.StreamingQuality
  drift_frames: 10
# ms per frame at batch 1, FLOPs and parameters of the trained model, once per run (dflow.bench
# and dflow.eval time more frames)
profiler:
  _target_: dflow.callbacks.profiler.InferenceProfiler
  frames: 10
  warmup: 2
# overlays of a few fixed validation clips in TensorBoard after every epoch
images:
  _target_: dflow.callbacks.prediction_images.PredictionImages
  clips: 4
# the learning rate by optimiser step (every trainer.log_every_n_steps) in TensorBoard (lr-Adam); skipped with ~logger
learning_rate:
  _target_: dflow.callbacks.learning_rate.LearningRate
  logging_interval: step
# <run dir>/history.csv: epoch-level train/val metrics (dflow.report plots its learning curves)
history:
  _target_: dflow.callbacks.history.EpochHistory
  path: ${paths.output_dir}/history.csv
