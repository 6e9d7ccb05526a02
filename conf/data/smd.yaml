# Singapore Maritime Dataset, on-board subset, as distributed:
#   <root>/VIS_Onboard/Videos/<stem>.avi, <root>/VIS_Onboard/HorizonGT/<stem>[_]HorizonGT.mat
# (a doubled VIS_Onboard/VIS_Onboard/ works too). The target is the sea below the horizon line.
# root unset (null): a synthetic set in exactly that layout, generated into cache_dir; a root that
# holds no SMD stops the run.
# The paper's split is 9 train / 2 test videos: write splits.yaml {train, val, test} next to Videos/.
name: smd
root: null
clip_len: 4
train_clip_len: null   # frames per training clip (null: clip_len; data=spl trains on 8)
width: 320
height: 240
batch_size: 4
# one clip per val/test batch: on a CPU a 320x240 window runs faster per frame alone than in a
# batch of 8, whose activations outgrow the caches; raise it on a GPU
eval_batch_size: 1
num_workers: 0
clip_stride: 1
eval_clip_stride: 2
# windows: independent training clips, each from a zero state | streams: each batch slot
# continues its sequence clip after clip, the state carried (truncated backprop through time)
train_batches: windows
# keep the label of every N-th training frame only (1: all): what sparse labelling costs;
# a recording labelled sparsely just leaves frames without a label (docs/data.md#sparse-labels)
train_label_every: 1
max_frames: 300        # the paper's 300 frames per video; null for all
# horizon: train on the sea below the exact horizon line | rectangle: the paper's weak mask, a
# rectangle from the horizon's mean height down; the exact sea is then scored too (dice_exact)
label: horizon
val_fraction: 0.1      # without splits.yaml: by video, seeded; 11 videos give 8 / 1 / 2
test_fraction: 0.2
split_seed: 0
on_bad_sample: skip    # SMD has known faults (frame counts off, empty fields): skip them, logged
cache: memory
augment:
  hflip: 0.5
  scale: [0.8, 1.0]
  brightness: 0.3
  contrast: 0.3
  gamma: [0.7, 1.4]
  colour_temperature: 0.1
synthetic:
  num_videos: 11
  frames_per_video: 60
  width: 640
  height: 360
  seed: 0
# the tiny synthetic set debug=smoke uses
smoke_synthetic:
  num_videos: 4
  frames_per_video: 8
  width: 96
  height: 54
  seed: 0
cache_dir: ${paths.cache_dir}
