"""dflow: real-time spatio-temporal target-area segmentation (D-Flow and friends)."""

__version__ = "0.1.0"
