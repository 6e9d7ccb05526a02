# @package model.cell
# Causal 3D convolution (Tran et al. 2015): no recurrence, a buffer of the last frames
name: conv3d
time_kernel_size: 3
