"""Models: flow compositions (D-Flow and its variants) registered by name."""

from dflow.models.dflow import DFlow, Flow, build_model

__all__ = ["DFlow", "Flow", "build_model"]
