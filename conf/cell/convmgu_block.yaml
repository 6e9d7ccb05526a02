# @package model.cell
# ConvMGU block (paper figure "ConvMGU Block"): two ConvMGU layers + a 3D-conv shortcut.
# Each entry of model.hidden_channels becomes one block (two layers).
name: convmgu_block
shortcut_kernel_size: 3
shortcut_in_state: true
