# D-Flow (paper fig. 1, Table "Quantitative Results": 0.178M parameters).
#
# Derivation. Fig. 1 draws two flows, RGB and YUV, each a stack of two ConvMGU layers, whose
# outputs are added and decoded by one Conv2d. Table "Unit Setting" gives kernel m = 3 and
# kappa = n = 40 feature maps. A ConvMGU layer (eq. 1-2) has two gates, f and the candidate, each
# with an input conv (C_in -> n, with bias) and a state conv (n -> n):
#   ConvMGU(C_in -> n) = 2 (m^2 (C_in + n) + 1) n
#   layer 1: C_in = 3:  2 (9 * 43 + 1) 40 = 31,040
#   layer 2: C_in = 40: 2 (9 * 80 + 1) 40 = 57,680
#   per flow 88,720; two flows 177,440
#   decoder Conv2d(40 -> 1, 3x3) = 9 * 40 + 1 = 361
#   total 177,801 -> 0.178M (a 1x1 decoder would give 177,481 -> 0.177M, so the decoder is 3x3)
# `python -m dflow.summary model=dflow` counts the built model.
name: dflow
colours: [rgb, yuv]
hidden_channels: [40, 40]
kernel_size: 3
decoder_kernel_size: 3
