"""ConvGRU for dflow: `python -m dflow.train cell=convgru` once this plugin is installed or found."""

from dflow_convgru.cell import ConvGRU

__all__ = ["ConvGRU"]
