# @package model.cell
# ConvGRU (Ballas et al. 2016): update and reset gates; 1.5x a ConvMGU's parameters
name: convgru
