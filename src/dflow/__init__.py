"""dflow: real-time spatio-temporal target-area segmentation (D-Flow and friends)."""

__version__ = "0.1.0"

__all__ = ["Segmenter", "__version__"]


def __getattr__(name: str):
    # `from dflow import Segmenter` without importing torch for `import dflow` alone
    if name == "Segmenter":
        from dflow.deploy.segmenter import Segmenter

        return Segmenter
    raise AttributeError(f"module 'dflow' has no attribute {name!r}")
