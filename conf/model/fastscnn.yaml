# Fast-SCNN (Poudel et al. 2019), binary head, single frame: 1,135,473 parameters
# (paper Table "Quantitative Results": 1.1M). Pyramid pooling runs at any size (320x240: 10x8).
defaults:
  - /recipe@_global_: whole_frames_half   # the training keys this model trains best with (conf/recipe)
  - _self_

name: fastscnn
downsample_channels: [32, 48, 64]
block_channels: [64, 96, 128]
blocks_per_stage: 3
expansion: 6
pyramid_bins: [1, 2, 3, 6]
fusion_channels: 128
