# D-Flow_cpu: the CPU-first D-Flow, for a robot's or a laptop's CPU without AMX. Not a paper model:
# D-Flow_small's flows, cells and widths behind a stride-4 stem, so the ConvMGU cells run on 1/16
# of the pixels (80x60 of a 320x240 frame) and the logits are upsampled bilinearly to the frame.
#
# Derivation. Real time on a robot-class core (the Nao V6's Atom: SSE4.2, no AVX or FMA, about
# 20 GFLOP/s fp32 in dflow's convolutions on one core) needs at most 33 ms, so about 0.5 GFLOP a
# frame; D-Flow_small needs 6.88 and D-Flow_fast (stride 2) 1.90. Stride 4 divides the cells' work
# by 16 and keeps every parameter of D-Flow_fast:
#   RGB flow: stem Conv2d(3 -> 8, 3x3) = 8 (27 + 1) = 224; ConvMGU 28 -> 20: 2 (9 * 28 + 1) 20 = 10,120;
#             ConvMGU 40 -> 20: 2 (9 * 40 + 1) 20 = 14,440; together 24,784
#   Y flow:   stem Conv2d(1 -> 8, 3x3) = 8 (9 + 1) = 80; the same two cells: 24,640
#   decoder Conv2d(20 -> 1, 3x3) = 181
#   total 49,605 parameters, 0.475 GFLOP per 320x240 frame
# A 4x larger receptive field per frame pixel than D-Flow_small's. README "Deploy on a robot" has
# its Dice (3 seeds, at D-Flow_small's training time) and its latency per CPU class and engine.
name: dflow
colours: [rgb, y]
hidden_channels: [20, 20]
kernel_size: 3
decoder_kernel_size: 3
stem_stride: 4
stem_channels: 8
