# D-Flow_fast: D-Flow_small behind a strided stem, for robots whose CPU lacks fast bf16 convolutions.
# Each flow first runs a 3x3 convolution with stride 2 (colour channels -> 8, ReLU), so its ConvMGU
# cells work on a quarter of the pixels (160x120 of a 320x240 frame); the logits are upsampled
# bilinearly to the frame's size.
name: dflow
colours: [rgb, y]
hidden_channels: [20, 20]
kernel_size: 3
decoder_kernel_size: 3
stem_stride: 2
stem_channels: 8
