# RoboCup SPL layout: <root>/<sequence>/frames/<stem>.png|jpg, <root>/<sequence>/labels/<stem>.png,
# optional <root>/splits.yaml {train, val, test}. When root holds no data set, the built-in
# synthetic SPL benchmark is generated into cache_dir and used (the log says so).
name: spl
root: ${paths.data_dir}/spl
clip_len: 4            # frames per sample; the label is the last frame's mask
width: 320             # the paper's input: 1280x960 down-sampled four times
height: 240
batch_size: 4
eval_batch_size: 8
num_workers: 0
clip_stride: 1         # one training clip ending at every frame
eval_clip_stride: 2
val_fraction: 0.2      # used only without splits.yaml; the split is by sequence
test_fraction: 0.2
split_seed: 0
augment: true          # clip-wide flip and lighting change, training split only
synthetic:
  num_sequences: 12
  frames_per_sequence: 48
  width: 320
  height: 240
  seed: 0
cache_dir: ${paths.cache_dir}
