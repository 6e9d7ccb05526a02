"""The registry: lookup, building, and the error for an unknown name."""

from __future__ import annotations

import pytest

import dflow.cells  # noqa: F401  registers the built-in cells
from dflow.registry import CELLS, COLOURS, DATASETS, LOSSES, MODELS, Registry


def test_register_get_build():
    reg = Registry("widget")

    @reg.register("box")
    class Box:
        def __init__(self, size: int = 1):
            self.size = size

    assert reg.get("box") is Box
    assert reg.build("box", size=3).size == 3
    assert "box" in reg and reg.names() == ["box"] and len(reg) == 1
    assert reg.origin("box") == "built-in"


def test_unknown_name_lists_the_known_names():
    with pytest.raises(KeyError) as err:
        CELLS.get("convmgx")
    message = str(err.value)
    assert "unknown cell 'convmgx'" in message
    for name in ("conv3d", "convlstm", "convmgu", "convmgu_block"):
        assert name in message
    assert "Did you mean 'convmgu'" in message


def test_name_clash_is_refused():
    reg = Registry("widget")
    reg.register("box", object)
    with pytest.raises(KeyError, match="already registered"):
        reg.register("box", dict)


def test_every_kind_has_its_registry():
    import dflow.data.folder  # noqa: F401  registers the spl data set
    import dflow.losses  # noqa: F401
    import dflow.models  # noqa: F401

    assert "dflow" in MODELS
    assert {"bce", "focal", "dice"} <= set(LOSSES.names())
    assert "spl" in DATASETS
    assert {"rgb", "yuv", "hsv", "y"} <= set(COLOURS.names())
    assert [r.kind for r in (CELLS, MODELS, LOSSES, DATASETS, COLOURS)] == [
        "cell",
        "model",
        "loss",
        "dataset",
        "colour",
    ]


def test_items_registered_while_a_plugin_loads_carry_its_origin():
    from dflow.registry import registering_as

    reg = Registry("widget")
    reg.register("builtin_box", object)
    with registering_as("local plugin /somewhere/boxes"):
        reg.register("plugin_box", dict)
    assert reg.origin("builtin_box") == "built-in"
    assert reg.origin("plugin_box") == "local plugin /somewhere/boxes"


def test_clash_message_names_both_origins_and_the_fix():
    from dflow.registry import NameClashError, registering_as

    reg = Registry("widget")
    with registering_as("package boxes 1.0"):
        reg.register("box", object)
    with registering_as("local plugin /tmp/other"), pytest.raises(NameClashError) as err:
        reg.register("box", dict)
    message = str(err.value)
    assert message.startswith("widget 'box' from local plugin /tmp/other clashes with the widget 'box'")
    assert "registered from package boxes 1.0" in message and "under another name" in message


def test_restore_undoes_registrations_since_a_snapshot():
    reg = Registry("widget")
    reg.register("kept", object)
    snapshot = reg.snapshot()
    reg.register("undone", dict)
    reg.restore(snapshot)
    assert reg.names() == ["kept"]
