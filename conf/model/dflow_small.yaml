# D-Flow_small (paper Table "Quantitative Results": 45K parameters).
#
# Derivation. The paper gives only the count. Halving D-Flow's width (n = 40 -> 20, a quarter of
# the parameters) with the same two RGB and YUV flows gives
#   2 * [2 (9 * 23 + 1) 20 + 2 (9 * 40 + 1) 20] + (9 * 20 + 1) = 2 * 22,760 + 181 = 45,701 -> 46K,
# one layer per flow at any width misses 45K too (n = 34: 45,731). The configuration of the
# paper's own parts that lands on 45K keeps the halved width and feeds the second flow the luma
# channel only, the appendix's RGB + YUV(Y-only) double flow:
#   RGB flow: 2 (9 * 23 + 1) 20 + 2 (9 * 40 + 1) 20 = 8,320 + 14,440 = 22,760
#   Y flow:   2 (9 * 21 + 1) 20 + 2 (9 * 40 + 1) 20 = 7,600 + 14,440 = 22,040
#   decoder Conv2d(20 -> 1, 3x3) = 181
#   total 44,981 -> 45K
# `colour=rgb_yuv` gives the 45,701-parameter RGB + full-YUV alternative.
name: dflow
colours: [rgb, y]
hidden_channels: [20, 20]
kernel_size: 3
decoder_kernel_size: 3
