"""dflow: real-time spatio-temporal target-area segmentation (D-Flow and friends).

Importing it connects the registries to the plugin loader, so a name no built-in provides is looked
up among the plugins; neither module, nor torch, is imported until a registry is first asked.
"""

from dflow import registry as _registry

__version__ = "0.1.0"

__all__ = ["Segmenter", "__version__"]


def _load_plugins() -> None:
    from dflow.plugins import load_plugins

    load_plugins()


def _failed_plugins() -> list[str]:
    from dflow.plugins import failed_plugins

    return [f"{p.name} ({p.location}): {p.error}" for p in failed_plugins()]


_registry.use_plugin_loader(_load_plugins, _failed_plugins)


def __getattr__(name: str):
    # `from dflow import Segmenter` without importing torch for `import dflow` alone
    if name == "Segmenter":
        from dflow.deploy.segmenter import Segmenter

        return Segmenter
    raise AttributeError(f"module 'dflow' has no attribute {name!r}")
