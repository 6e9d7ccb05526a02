# D-Flow_cpu: the CPU-first D-Flow, for a robot's or a laptop's CPU without AMX. Not a paper model:
# D-Flow_small's flows, cells and widths behind a stride-4 7x7 stem, so the ConvMGU cells run on
# 1/16 of the pixels (80x60 of a 320x240 frame) and the logits are upsampled bilinearly to the frame.
#
# Derivation. Real time on a robot-class core (the Nao V6's Atom: SSE4.2, no AVX or FMA) allows
# about 0.5 GFLOP a frame; stride 4 divides the cells' work by 16 and keeps every cell of
# D-Flow_fast. The stem's kernel is 7x7: a 3x3 one at stride 4 reads 9 of every 16 pixels (thin
# lines and edges fall between its taps), 7x7 windows overlap and read them all.
#   RGB flow: stem Conv2d(3 -> 8, 7x7) = 8 (147 + 1) = 1,184; ConvMGU 28 -> 20: 2 (9 * 28 + 1) 20 = 10,120;
#             ConvMGU 40 -> 20: 2 (9 * 40 + 1) 20 = 14,440; together 25,744
#   Y flow:   stem Conv2d(1 -> 8, 7x7) = 8 (49 + 1) = 400; the same two cells: 24,960
#   decoder Conv2d(20 -> 1, 3x3) = 181
#   total 50,885 parameters, 0.502 GFLOP per 320x240 frame (0.015 of it the bilinear upsampling to
#   the frame, two matrix products)
# A 4x larger receptive field per frame pixel than D-Flow_small's. Its Dice and latency:
# docs/results.md "The race".
defaults:
  - /recipe@_global_: whole_frames_half   # the training keys this model trains best with (conf/recipe)
  - _self_

name: dflow
colours: [rgb, y]
hidden_channels: [20, 20]
kernel_size: 3
decoder_kernel_size: 3
stem_stride: 4
stem_channels: 8
stem_kernel_size: 7
