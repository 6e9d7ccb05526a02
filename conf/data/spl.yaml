# RoboCup SPL layout: <root>/<sequence>/frames/<stem>.png|jpg, <root>/<sequence>/labels/<stem>.png,
# optional <root>/splits.yaml {train, val, test}. root unset (null): the built-in synthetic SPL
# benchmark, generated once into cache_dir (the log says so); a root that holds no SPL set stops the run.
name: spl
root: null
clip_len: 4            # frames per val/test window (and deployed window); the label is the last frame's mask
# frames per training clip (null: clip_len). 8: every frame supervised over a state up to 8 frames
# old, so that it does not close its own update gate as it ages (docs/training.md#the-default-recipe)
train_clip_len: 8
width: 320             # the paper's input: 1280x960 down-sampled four times
height: 240
# clips per optimiser step. 2 clips of 8 frames: as many frames per step as 4 clips of 4, and
# twice the steps of 4 per epoch
batch_size: 2
# one clip per val/test batch: on a CPU a 320x240 window runs faster per frame alone than in a
# batch of 8, whose activations outgrow the caches; raise it on a GPU
eval_batch_size: 1
num_workers: 0
clip_stride: 2         # a training clip ending at every other frame (8-frame clips: each frame in 4)
eval_clip_stride: 2
# windows: independent training clips, each from a zero state | streams: each batch slot
# continues its sequence clip after clip, the state carried (truncated backprop through time)
train_batches: windows
# keep the label of every N-th training frame only (1: all): what sparse labelling costs;
# a recording labelled sparsely just leaves frames without a label (docs/data.md#sparse-labels)
train_label_every: 1
val_fraction: 0.2      # used only without splits.yaml; the split is by sequence
test_fraction: 0.2
split_seed: 0
# labels: weak, drawn as an annotator would (the paper's kind) | the synthetic set's carpet (its exact
# outline, objects included) or exact (the visible field, objects excluded; also scored as dice_exact)
label_dir: labels
on_bad_sample: error   # error: stop at the first bad file | skip: leave it out and count it in the log
cache: memory          # memory: decode once per run | disk: also keep decoded arrays in cache_dir
# One random draw per clip, applied to every frame (training split only); augment=false turns it off.
augment:
  hflip: 0.5                # probability of a horizontal flip
  scale: [0.8, 1.0]         # crop this fraction of the frame side, resized back
  brightness: 0.3           # gain in [1 - b, 1 + b]
  contrast: 0.3
  gamma: [0.7, 1.4]
  colour_temperature: 0.1   # red/blue white-balance shift
  illumination: 0.3         # local light: a smooth random gain field, log-std 0.3 (pools of lamp light, shadows)
  saturation: 0.0           # chroma scaled by a factor in [1 - s, 1 + s], the luma kept
  hue: 0.0                  # the colour wheel turned by up to this fraction of a turn (0.1: 36 degrees)
# The synthetic SPL benchmark: the 20 sequences of the paper's Table "Dataset Information" with
# their lighting, motion and scenes; scale multiplies the frame counts (1.0: the table's 2,585).
synthetic:
  scale: 0.25
  width: 320
  height: 240
  seed: 0
# the tiny synthetic set debug=smoke uses
smoke_synthetic:
  scale: 0.01
  width: 64
  height: 48
  seed: 0
cache_dir: ${paths.cache_dir}
