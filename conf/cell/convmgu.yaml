# @package model.cell
# ConvMGU (paper eq. 1-2): the D-Flow cell
name: convmgu
