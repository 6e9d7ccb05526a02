"""What a class declares about its config keys, and how the validator reads it: the declaration
vocabulary (dflow.config.schema), the signature reader that reads it from source without
importing (dflow.config.signatures), against typing's own reading of the imported classes."""

from __future__ import annotations

import sys
import textwrap
import typing
from collections.abc import Sequence
from typing import Annotated, Literal

import pytest

from dflow.config.schema import NonEmpty, Note, Odd, Range, choices, describe, fits
from dflow.config.signatures import Signature, alias, signature_of, source_signature
from dflow.errors import ConfigError
from dflow.training.validate import check_section


@pytest.mark.parametrize(
    ("hint", "says"),
    [
        (Annotated[int, Range(1), Note("frames per clip")], "an integer >= 1 (frames per clip)"),
        (Annotated[float, Range(0, 1)] | None, "a number >= 0 and <= 1 or null"),
        (Annotated[float, Range(above=0)], "a number > 0"),
        (Annotated[float, Range(0, below=1)], "a number >= 0 and < 1"),
        (Literal["mean", "sum", "none"], "one of mean, sum, none"),
        (Annotated[Sequence[int], NonEmpty(), Range(1)], "a non-empty list of integers >= 1"),
        (Annotated[int, Odd(), Range(1)], "an odd integer >= 1"),
        (Literal["cosine", "none"] | None, "one of cosine, none or null"),
        (bool, "true or false"),
    ],
)
def test_a_declaration_reads_as_a_message_says_it(hint, says):
    assert describe(hint) == says


@pytest.mark.parametrize(
    ("value", "hint", "ok"),
    [
        (3, Annotated[int, Range(1)], True),
        (0, Annotated[int, Range(1)], False),
        (True, Annotated[int, Range(0)], False),  # a bool is no integer here
        (2.5, int, False),
        (float("nan"), Annotated[float, Range(above=0)], False),
        (float("inf"), float, False),
        (None, Annotated[float, Range(0, 1)] | None, True),
        (1.5, Annotated[float, Range(0, 1)] | None, False),
        (4, Annotated[int, Odd()], False),
        (5, Annotated[int, Odd()], True),
        ([], Annotated[Sequence[int], NonEmpty()], False),
        ([8, 0], Annotated[Sequence[int], Range(1)], False),  # bounds hold for every item
        ([8, 16], Annotated[Sequence[int], NonEmpty(), Range(1)], True),
        ("8", Sequence[int], False),
        ("skip", Literal["stop", "skip"], True),
        ("Skip", Literal["stop", "skip"], False),
        (1, Literal[True], False),
    ],
)
def test_a_value_fits_or_not(value, hint, ok):
    assert fits(value, hint) is ok


def test_choices_are_the_literals_values():
    assert choices(Literal["stop", "skip"]) == ("stop", "skip")
    assert choices(Annotated[Literal[1, 2], Note("x")]) == (1, 2)


def owners():
    """Every class whose keys the validator checks, with its import path."""
    import dflow.cells  # noqa: F401
    import dflow.data.folder  # noqa: F401
    import dflow.data.smd  # noqa: F401
    import dflow.losses  # noqa: F401
    import dflow.models  # noqa: F401
    from dflow.registry import DATASETS, LOSSES, MODELS

    found = [(f"{c.__module__}.{c.__qualname__}", c) for r in (MODELS, LOSSES, DATASETS) for c in r._items.values()]
    from dflow.callbacks import ChosenClips, InferenceProfiler, PredictionImages, SegmentationQuality
    from dflow.data.datamodule import SegmentationDataModule
    from dflow.training.task import SegmentationTask

    for cls in (SegmentationQuality, InferenceProfiler, ChosenClips, PredictionImages, SegmentationDataModule):
        found.append((f"{cls.__module__}.{cls.__qualname__}", cls))
    found.append(("dflow.training.task.SegmentationTask", SegmentationTask))
    return found


def test_reading_the_source_gives_what_typing_reads_off_the_imported_class():
    """The reader parses a module without importing it; typing evaluates the imported class's
    annotations. Both must give the same parameters and hints, constraints and choices included."""
    for path, cls in owners():
        read = source_signature(path)
        imported = Signature.of(cls)
        if read is None:  # no __init__ of its own: the validator imports the class, as typing does
            continue
        assert read.params == imported.params, path
        assert read.any_keyword == imported.any_keyword, path


def test_lightnings_precision_list_is_read_from_lightnings_own_source():
    """The Trainer's `precision` hint, followed through three modules' imports, is the union of
    the Literal aliases Lightning defines; Lightning imported says which values those are."""
    from lightning.fabric.plugins.precision import precision as lightning_precision

    hint = signature_of("lightning.pytorch.trainer.trainer.Trainer").params["precision"]
    expected = typing.Optional[lightning_precision._PRECISION_INPUT]  # noqa: UP045  Lightning's own spelling
    assert hint == expected
    assert fits("bf16-mixed", hint) and fits(32, hint) and not fits(17, hint) and not fits("auto", hint)


def test_a_type_only_alias_reads_as_any_type():
    """An alias that names types only (Lightning's `_PATH`) is not a declaration of values: a
    value reaching it through an interpolation is not judged."""
    assert alias("lightning.fabric.utilities.types._PATH") is typing.Any
    assert alias("dflow.losses._reduce.Reduction") == Literal["mean", "sum", "none"]


def test_the_validator_reads_a_new_owners_declaration(tmp_path, monkeypatch):
    """A class outside dflow declares its keys; the validator's one-line message comes from that
    declaration alone, read from source without importing the module."""
    (tmp_path / "owner_pkg").mkdir()
    (tmp_path / "owner_pkg" / "__init__.py").write_text("")
    (tmp_path / "owner_pkg" / "thing.py").write_text(
        textwrap.dedent(
            """
            from typing import Annotated, Literal

            from dflow.config.schema import Note, Range

            Mode = Literal["fast", "exact"]
            raise RuntimeError("the validator must not import this module")


            class Thing:
                def __init__(self, width: Annotated[int, Range(3), Note("pixels")] = 3, mode: Mode = "fast"):
                    pass
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    signature = signature_of("owner_pkg.thing.Thing")
    assert "owner_pkg.thing" not in sys.modules
    check_section("thing", {"width": 4, "mode": "exact"}, signature, "Thing")
    with pytest.raises(ConfigError, match=r"^thing.width: 2 is not allowed; it must be an integer >= 3 \(pixels\)$"):
        check_section("thing", {"width": 2}, signature, "Thing")
    with pytest.raises(ConfigError, match=r"^thing.mode: 'slow' is not allowed; it must be one of fast, exact$"):
        check_section("thing", {"mode": "slow"}, signature, "Thing")
    with pytest.raises(ConfigError, match=r"^thing.widht: Thing takes no such key; did you mean thing.width\?"):
        check_section("thing", {"widht": 3}, signature, "Thing")
