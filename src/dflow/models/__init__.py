"""Models registered by name: D-Flow and its variants, and the paper's baselines."""

from dflow.models import context_flow, fastscnn, fcn_vgg, handcrafted  # noqa: F401  registers them
from dflow.models.base import RecurrentModel, SegmentationModel
from dflow.models.build import build_model
from dflow.models.dflow import DFlow, Flow

__all__ = ["DFlow", "Flow", "RecurrentModel", "SegmentationModel", "build_model"]
