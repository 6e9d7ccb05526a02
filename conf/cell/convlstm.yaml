# @package model.cell
# ConvLSTM (Shi et al. 2015): four gates; about twice a ConvMGU's parameters
name: convlstm
