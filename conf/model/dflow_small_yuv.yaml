# D-Flow_small, the second reading: D-Flow halved in width, with D-Flow's own two flows, RGB and
# full YUV. The paper gives D-Flow_small only as "45K" parameters; this reading keeps D-Flow's
# colour pair, so D-Flow against it changes the width alone.
#
# Derivation (ConvMGU: 2 (m^2 (C_in + n) + 1) n per cell, m = 3, n = 20):
#   RGB flow: 2 (9 * 23 + 1) 20 + 2 (9 * 40 + 1) 20 = 8,320 + 14,440 = 22,760
#   YUV flow: the same, 22,760
#   decoder Conv2d(20 -> 1, 3x3) = 181
#   total 45,701 -> 46K, 1.6% over the paper's 45K
# `model=dflow_small` (RGB + Y, 44,981 -> 45K) is the reading the name refers to: it is the one
# whose count rounds to the paper's. `model=dflow_small colour=rgb_yuv` composes the same network.
name: dflow
colours: [rgb, yuv]
hidden_channels: [20, 20]
kernel_size: 3
decoder_kernel_size: 3
