"""Temporal encoder cells, one file each, all under the contract of `dflow.cells.base`."""

from dflow.cells.base import RecurrentCell, State
from dflow.cells.conv3d import Conv3D
from dflow.cells.convlstm import ConvLSTM
from dflow.cells.convmgu import ConvMGU
from dflow.cells.convmgu_block import ConvMGUBlock

__all__ = ["Conv3D", "ConvLSTM", "ConvMGU", "ConvMGUBlock", "RecurrentCell", "State"]
