"""Bad input thrown at the data readers: frames and labels, splits.yaml, SMD videos and their
horizon ground truth (.mat), and the disk cache of decoded arrays.

A reader either reads its input, and then agrees with an independent oracle (Pillow decoding the
same image bytes, the values a .mat file was written with, OpenCV's own video decoding loop, the
splits.yaml contract), or raises a DataError that names the file; never anything else. Whatever
happens, the data folder is left byte for byte as it was and the cache holds no half-written entry.
"""

from __future__ import annotations

import errno
import hashlib
import io
import tempfile
import zlib
from contextlib import contextmanager
from pathlib import Path
from unittest import mock

import cv2
import numpy as np
import pytest
import scipy.io
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from dflow.data import clips
from dflow.data.clips import BadSampleError
from dflow.data.folder import SPLFolder, find_sequences, read_mask, read_rgb, split_sequences
from dflow.data.smd import SMDVideos, read_horizon_gt
from dflow.errors import DataError


def examples(n: int):
    """Hypothesis settings for n examples: no deadline (the machine may be busy) and no example
    database written into the checkout."""
    return settings(max_examples=n, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


def tree_state(root: Path) -> list[tuple[str, str]]:
    """Every path under root with the SHA-256 of its bytes ("dir" for a folder)."""
    return [
        (str(p.relative_to(root)), hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir")
        for p in sorted(root.rglob("*"))
    ]


def assert_no_partial_cache_entry(cache: Path) -> None:
    """No temporary file is left, and every cached array belongs to an entry with its .done marker."""
    if not cache.exists():
        return
    names = [p.name for p in cache.iterdir()]
    assert not [n for n in names if n.endswith(".tmp")], names
    keys = {n[: -len(".done")] for n in names if n.endswith(".done")}
    assert all(n.split(".")[0] in keys for n in names if n.endswith(".npy")), names


@contextmanager
def workdir():
    with tempfile.TemporaryDirectory() as tmp:
        yield Path(tmp)


# ---------------------------------------------------------------------------------------------
# Image files: valid ones of many kinds, damaged copies of them, random bytes

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_START = b"\xff\xd8\xff"


@st.composite
def valid_images(draw, size: tuple[int, int] | None = None, formats=(".png", ".jpg")) -> bytes:
    """A PNG (8 or 16 bits, 1, 3 or 4 channels) or JPEG (8 bits, 1 or 3 channels) written by OpenCV,
    of `size` (width, height) or a random one; its pixels mask-like (one value or 0, the same in
    every channel) or noise."""
    ext = draw(st.sampled_from(formats))
    width, height = size or (draw(st.integers(1, 24)), draw(st.integers(1, 24)))
    channels = draw(st.sampled_from([1, 3] if ext == ".jpg" else [1, 1, 3, 4]))
    dtype = np.uint16 if ext == ".png" and draw(st.integers(0, 4)) == 0 else np.uint8
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    top = np.iinfo(dtype).max
    if draw(st.booleans()):
        mask = rng.random((height, width)) < 0.4
        pixels = np.repeat((mask * draw(st.integers(1, top))).astype(dtype)[..., None], channels, axis=2)
    else:
        pixels = rng.integers(0, top + 1, (height, width, channels), dtype=dtype)
    ok, encoded = cv2.imencode(ext, pixels[..., 0] if channels == 1 else pixels)
    assert ok
    return encoded.tobytes()


@st.composite
def damaged(draw, raw: bytes) -> tuple[bytes, str]:
    """(raw cut short, with bytes changed, cut out or appended, or its header followed by garbage; which)."""
    how = draw(st.sampled_from(["truncated", "bytes changed", "header + garbage", "slice removed", "appended"]))
    if how == "truncated":  # often near the end, where a decoder fills in the rows it lacks
        return raw[: draw(st.integers(0, len(raw) - 1) | st.integers(len(raw) * 3 // 4, len(raw) - 1))], how
    if how == "bytes changed":
        changed = bytearray(raw)
        for position in draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=6)):
            changed[position] ^= draw(st.integers(1, 255))
        return bytes(changed), how
    if how == "header + garbage":
        return raw[: draw(st.integers(1, min(len(raw), 64)))] + draw(st.binary(min_size=1, max_size=400)), how
    if how == "slice removed":
        start = draw(st.integers(0, len(raw) - 1))
        return raw[:start] + raw[start + draw(st.integers(1, len(raw) - start)) :], how
    return raw + draw(st.binary(min_size=1, max_size=40)), how


@st.composite
def image_bytes(draw, size: tuple[int, int] | None = None, formats=(".png", ".jpg")) -> tuple[bytes, str]:
    """(the bytes of a file, "valid" as written, "truncated" or otherwise "damaged")."""
    kind = draw(st.sampled_from(["valid", "valid, another size", "damaged", "damaged", "signature + random", "random"]))
    if kind == "random":
        return draw(st.binary(max_size=600)), "damaged"
    if kind == "signature + random":
        return draw(st.sampled_from([PNG_SIGNATURE, JPEG_START])) + draw(st.binary(max_size=400)), "damaged"
    raw = draw(valid_images(None if kind == "valid, another size" else size, formats))
    if kind != "damaged":
        return raw, "valid"
    raw, how = draw(damaged(raw))
    return raw, "truncated" if how == "truncated" else "damaged"


def pillow_image(raw: bytes) -> tuple[str, int, np.ndarray] | None:
    """(format, bits per sample, pixels as Pillow decodes them: (H, W) or (H, W, C), 8 bits, RGB
    order) for a PNG or JPEG file Pillow decodes completely, else None.

    Pillow is the laxer reader (it checks no IDAT checksum, it reads a PNG without its IEND chunk,
    or a JPEG with data after its end): a damaged file it reads may still be refused, but whatever
    dflow reads, Pillow must read the same."""
    try:
        with Image.open(io.BytesIO(raw)) as image:
            image.load()
            kind, mode = image.format, image.mode
            pixels = np.asarray(image)
    except Exception:
        return None
    if kind not in ("PNG", "JPEG"):
        return None
    bits = raw[24] if kind == "PNG" else 8  # a PNG's bit depth is in its IHDR chunk
    if mode.startswith("I;16"):
        pixels = (pixels >> 8).astype(np.uint8)  # what OpenCV makes of 16 bits too: the high byte
    if mode in ("LA", "RGBA"):
        pixels = pixels[..., :-1]
    if pixels.ndim == 3 and pixels.shape[2] == 1:
        pixels = pixels[..., 0]
    return kind, bits, pixels


def expected_frame(raw: bytes) -> tuple[bool, np.ndarray] | None:
    """(exactly, (H, W, 3) uint8 RGB): what a frame read from raw must equal, exactly or (two JPEG
    decoders) up to rounding; None where there is nothing to read.

    Pillow's decoding, but for a JPEG whose compressed data is damaged: OpenCV's libjpeg decodes
    it, with a warning only and garbage in the damaged blocks, where Pillow refuses it; dflow cannot
    tell, so for such a file the oracle is OpenCV's own decoding of the same bytes."""
    image = pillow_image(raw)
    if image is not None:
        kind, _, pixels = image
        return kind == "PNG", np.repeat(pixels[..., None], 3, axis=2) if pixels.ndim == 2 else pixels
    if raw.startswith(JPEG_START):
        try:
            bgr = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
        except cv2.error:
            return None
        return None if bgr is None else (True, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return None


def expected_label(raw: bytes) -> np.ndarray | None:
    """(H, W) uint8 a label must read as, by Pillow: an 8-bit PNG whose colour channels agree, a
    transparent pixel background; else None."""
    image = pillow_image(raw)
    if image is None or image[0] != "PNG" or image[1] != 8:
        return None
    pixels = image[2]
    with Image.open(io.BytesIO(raw)) as opened:
        alpha = np.asarray(opened)[..., -1] if opened.mode in ("LA", "RGBA") else None
    if alpha is not None:  # a transparent pixel is background, any other keeps its value
        pixels = np.where((alpha > 0)[..., None] if pixels.ndim == 3 else alpha > 0, pixels, 0).astype(np.uint8)
    if pixels.ndim == 3:
        if not (pixels == pixels[..., :1]).all():
            return None
        pixels = pixels[..., 0]
    return pixels


def assert_frame_matches(read: np.ndarray, expected: tuple[bool, np.ndarray]) -> None:
    exactly, pixels = expected
    assert read.shape == pixels.shape and read.dtype == np.uint8
    if exactly:
        np.testing.assert_array_equal(read, pixels)
    else:
        assert np.abs(read.astype(int) - pixels).mean() <= 1.0


# ---------------------------------------------------------------------------------------------
# Frames and labels, one file at a time


@examples(150)
@given(file=image_bytes(), suffix=st.sampled_from([".png", ".jpg"]))
def test_a_frame_reads_as_pillow_reads_it_or_is_named(file, suffix):
    raw, status = file
    with workdir() as tmp:
        path = tmp / f"00001{suffix}"
        path.write_bytes(raw)
        expected = expected_frame(raw)
        try:
            rgb = read_rgb(path)
        except BadSampleError as err:
            assert str(path) in str(err)
            assert status != "valid", f"a valid frame was refused: {err}"
        else:
            assert status != "truncated", "a truncated frame was accepted"
            assert expected is not None, "a frame no independent decoder reads was accepted"
            assert_frame_matches(rgb, expected)
        assert path.read_bytes() == raw


@examples(150)
@given(file=image_bytes(formats=(".png", ".png", ".jpg")))
def test_a_label_reads_as_pillow_reads_it_or_is_named(file):
    raw, status = file
    with workdir() as tmp:
        path = tmp / "00001.png"
        path.write_bytes(raw)
        expected = expected_label(raw)
        try:
            mask = read_mask(path)
        except BadSampleError as err:
            assert str(path) in str(err)
            assert not (status == "valid" and expected is not None), f"a valid 8-bit grey PNG label was refused: {err}"
        else:
            assert status != "truncated", "a truncated label was accepted"
            assert expected is not None, "a label that is not a complete 8-bit grey PNG was accepted"
            assert mask.dtype == np.uint8
            np.testing.assert_array_equal(mask, expected)
        assert path.read_bytes() == raw


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")


def png_claiming(width: int, height: int) -> bytes:
    """A well-formed PNG whose IHDR chunk claims width x height 8-bit grey pixels."""
    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    return (
        PNG_SIGNATURE
        + png_chunk(b"IHDR", header)
        + png_chunk(b"IDAT", zlib.compress(bytes(9)))
        + png_chunk(b"IEND", b"")
    )


def jpeg_claiming(width: int, height: int) -> bytes:
    """A JPEG whose frame header (SOF0) claims width x height pixels."""
    raw = bytearray(cv2.imencode(".jpg", np.zeros((8, 8), np.uint8))[1].tobytes())
    sof = raw.index(b"\xff\xc0")
    raw[sof + 5 : sof + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    return bytes(raw)


@pytest.mark.parametrize("raw", [png_claiming(100_000, 100_000), jpeg_claiming(65_500, 65_500)], ids=["PNG", "JPEG"])
def test_an_image_claiming_too_many_pixels_is_named(tmp_path, raw):
    # OpenCV raises cv2.error on these (more than CV_IO_MAX_IMAGE_PIXELS = 2**30 pixels); a JPEG
    # label is refused before that, as not a PNG
    for name, read in (("frame.png", read_rgb), ("label.png", read_mask)):
        path = tmp_path / name
        path.write_bytes(raw)
        with pytest.raises(BadSampleError, match="cannot read") as err:
            read(path)
        assert str(path) in str(err.value)


# ---------------------------------------------------------------------------------------------
# Frames and labels in an SPL folder

SPL_FRAMES, SPL_SIZE, SPL_INPUT = 4, (16, 12), dict(width=8, height=6)


def write_spl(root: Path, frame_suffix: str) -> None:
    """Three sequences of SPL_FRAMES frames; splits.yaml puts seq_0 alone in train."""
    width, height = SPL_SIZE
    for k in range(3):
        for folder in ("frames", "labels"):
            (root / f"seq_{k}" / folder).mkdir(parents=True)
        for i in range(SPL_FRAMES):
            frame = np.full((height, width, 3), 30 * i + k, np.uint8)
            frame[..., 0] = 200
            cv2.imwrite(str(root / f"seq_{k}" / "frames" / f"{i:03d}{frame_suffix}"), frame)
            label = np.zeros((height, width), np.uint8)
            label[:, : 3 * (i + 1)] = 255
            cv2.imwrite(str(root / f"seq_{k}" / "labels" / f"{i:03d}.png"), label)
    (root / "splits.yaml").write_text("train: [seq_0]\nval: [seq_1]\ntest: [seq_2]\n")


def runs_without(index: int, n: int) -> list[str]:
    """The sequence names seq_0 splits into when its frame `index` is left out."""
    return [f"seq_0[{a}:{b}]" for a, b in ((0, index), (index + 1, n)) if b > a]


@examples(40)
@given(
    target=st.sampled_from(["frames", "labels"]),
    index=st.integers(0, SPL_FRAMES - 1),
    frame_suffix=st.sampled_from([".png", ".jpg"]),
    data=st.data(),
)
def test_a_bad_spl_file_is_named_or_skipped_and_nothing_is_written(target, index, frame_suffix, data):
    raw, status = data.draw(image_bytes(SPL_SIZE, (".png", ".jpg") if target == "frames" else (".png", ".png", ".jpg")))
    with workdir() as tmp:
        root, cache = tmp / "spl", tmp / "cache"
        write_spl(root, frame_suffix)
        bad = root / "seq_0" / target / f"{index:03d}{frame_suffix if target == 'frames' else '.png'}"
        original = bad.read_bytes()
        bad.write_bytes(raw)
        # the oracle: the file reads as an independent decoder reads it, a label is one 8-bit channel,
        # and both have one size
        if target == "frames":
            frame = expected_frame(raw)
            fits = frame is not None and frame[1].shape[:2] == SPL_SIZE[::-1]
        else:
            label = expected_label(raw)
            fits = label is not None and label.shape == SPL_SIZE[::-1]
        before = tree_state(root)
        kwargs = dict(split="train", clip_len=1, cache="disk", cache_dir=cache, **SPL_INPUT)
        outcomes = []
        for attempt in ("decoded", "from the cache"):
            try:
                strict = SPLFolder(root, **kwargs)
            except DataError as err:
                assert str(bad) in str(err), attempt
                assert not (status == "valid" and fits), f"a valid {target[:-1]} was refused ({attempt}): {err}"
                outcomes.append(str(err))
            else:
                assert status != "truncated", f"a truncated {target[:-1]} was accepted ({attempt})"
                assert fits, f"a {target[:-1]} no independent decoder reads so was accepted ({attempt})"
                assert strict.sequence_names == ["seq_0"]
                outcomes.append("read")
            assert tree_state(root) == before
            assert_no_partial_cache_entry(cache / "decoded")
        assert outcomes[0] == outcomes[1]  # the cached decoding changes nothing
        refused = outcomes[0] != "read"
        lenient = SPLFolder(root, on_bad_sample="skip", **kwargs)
        if not refused:
            assert lenient.sequence_names == ["seq_0"] and not lenient.bad_samples.skipped
            clip, mask = lenient[index]
            if target == "frames":
                exactly, pixels = frame
                resized = cv2.resize(pixels, (SPL_INPUT["width"], SPL_INPUT["height"]), interpolation=cv2.INTER_AREA)
                read = (clip[0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                assert_frame_matches(read, (exactly, resized))
            else:
                resized = cv2.resize(label, (SPL_INPUT["width"], SPL_INPUT["height"]), interpolation=cv2.INTER_NEAREST)
                np.testing.assert_array_equal(mask[0].numpy(), resized > 0)
        else:
            assert lenient.sequence_names == runs_without(index, SPL_FRAMES)
            assert len(lenient.bad_samples.skipped) == 1 and str(bad) in lenient.bad_samples.skipped[0]
            assert len(lenient) == SPL_FRAMES - 1
        assert tree_state(root) == before
        bad.write_bytes(original)
        assert SPLFolder(root, **kwargs).sequence_names == ["seq_0"]  # a later good read works


def test_a_missing_root_or_empty_layout_is_a_data_error_and_a_file_not_found_error(tmp_path):
    (tmp_path / "VIS_Onboard" / "Videos").mkdir(parents=True)
    (tmp_path / "VIS_Onboard" / "HorizonGT").mkdir()
    for make, where in [
        (lambda: SPLFolder(tmp_path / "nowhere"), tmp_path / "nowhere"),
        (lambda: SPLFolder(tmp_path / "VIS_Onboard"), tmp_path / "VIS_Onboard"),
        (lambda: SMDVideos(tmp_path / "nowhere"), tmp_path / "nowhere"),
        (lambda: SMDVideos(tmp_path), tmp_path / "VIS_Onboard" / "Videos"),
    ]:
        with pytest.raises(DataError) as err:
            make()
        assert isinstance(err.value, FileNotFoundError) and str(where) in str(err.value)


STEMS = ["000", "001", "002"]
ENTRIES = st.tuples(st.sampled_from(STEMS), st.sampled_from([False, False, False, True]))  # (stem, is a folder)


def make_entries(folder: Path, entries: list[tuple[str, bool]], suffixes: list[str]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for (stem, is_folder), suffix in zip(entries, suffixes, strict=True):
        path = folder / f"{stem}{suffix}"
        if path.exists():
            continue
        if is_folder:
            path.mkdir()
        else:
            path.write_bytes(b"not read here")


@examples(80)
@given(
    frames=st.lists(st.tuples(ENTRIES, st.sampled_from([".png", ".jpg", ".JPEG", ".txt"])), max_size=5),
    labels=st.none() | st.lists(st.tuples(ENTRIES, st.sampled_from([".png", ".txt"])), max_size=5),
)
def test_find_sequences_pairs_frames_and_labels_or_names_the_file(frames, labels):
    """Folder entries named <stem><suffix>; labels None for one label file per frame file. The
    oracle is the layout's rule: a frame file (.png, .jpg, .jpeg) has the label <stem>.png or
    none, a sequence's frames one label at least, every label a frame, and no two frames a stem."""
    with workdir() as tmp:
        seq = tmp / "data" / "seq"
        make_entries(seq / "frames", [e for e, _ in frames], [x for _, x in frames])
        frame_files = sorted(
            p.name for p in (seq / "frames").iterdir() if p.is_file() and p.suffix.lower() in (".png", ".jpg", ".jpeg")
        )
        stems = [Path(n).stem for n in frame_files]
        if labels is None:
            labels = [((stem, False), ".png") for stem in stems]
        make_entries(seq / "labels", [e for e, _ in labels], [x for _, x in labels])
        label_files = {p.stem for p in (seq / "labels").iterdir() if p.is_file() and p.suffix == ".png"}
        label_entries = {p.stem for p in (seq / "labels").glob("*.png")}
        labelled = not frame_files or bool(set(stems) & label_files)
        valid = len(set(stems)) == len(stems) and labelled and label_entries <= set(stems)
        before = tree_state(tmp)
        try:
            sequences = find_sequences(tmp / "data")
        except DataError as err:
            assert not valid, f"a valid layout was refused: {err}"
            assert str(seq) in str(err)
        else:
            assert valid, f"frames {frame_files} and labels {sorted(label_entries)} were accepted"
            if frame_files:
                assert [p.name for p in sequences["seq"].frames] == frame_files
                expected = [f"{s}.png" if s in label_files else None for s in stems]
                assert [p and p.name for p in sequences["seq"].labels] == expected
            else:
                assert sequences == {}
        assert tree_state(tmp) == before


# ---------------------------------------------------------------------------------------------
# splits.yaml

SEQUENCES = ["seq_0", "seq_1", "1", "yes", "two words"]  # "1" and "yes" need quotes in YAML


def splits_contract(raw: bytes) -> dict[str, list[str]] | None:
    """What a splits.yaml means under its contract: a mapping whose keys are among train, val, test
    and whose values are lists (or nothing) of known sequence names, each in one split once; else None."""
    try:
        content = yaml.safe_load(raw.decode("utf-8"))
    except Exception:
        return None
    if not isinstance(content, dict) or any(key not in ("train", "val", "test") for key in content):
        return None
    splits = {key: [] if content.get(key) is None else content[key] for key in ("train", "val", "test")}
    if not all(isinstance(names, list) and all(n in SEQUENCES for n in names) for names in splits.values()):
        return None
    listed = [n for names in splits.values() for n in names]
    return splits if len(listed) == len(set(listed)) else None


def assert_splits_read_or_named(raw: bytes) -> None:
    with workdir() as tmp:
        path = tmp / "splits.yaml"
        path.write_bytes(raw)
        expected = splits_contract(raw)
        try:
            splits = split_sequences(tmp, SEQUENCES)
        except DataError as err:
            assert str(path) in str(err)
            assert expected is None, f"a valid splits.yaml was refused: {err}"
        else:
            assert splits == expected
        assert path.read_bytes() == raw


@examples(150)
@given(raw=st.one_of(st.binary(max_size=200), st.text(max_size=200).map(str.encode)))
def test_random_text_as_splits_yaml_is_named(raw):
    assert_splits_read_or_named(raw)


SCALARS = st.one_of(
    st.sampled_from(SEQUENCES + ["seq_9", "train"]),
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    st.floats(allow_nan=True),
    st.text(max_size=5),
)
KEYS = st.one_of(
    st.sampled_from(["train", "val", "test", "valid", "Train"]), st.integers(0, 2), st.none(), st.booleans()
)
YAML_VALUES = st.recursive(
    SCALARS, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(KEYS, inner, max_size=4)
)


@examples(200)
@given(
    content=st.one_of(
        st.dictionaries(st.sampled_from(["train", "val", "test"]), st.lists(st.sampled_from(SEQUENCES), max_size=3)),
        st.dictionaries(KEYS, YAML_VALUES, max_size=4),
        YAML_VALUES,
    )
)
def test_random_yaml_values_as_splits_are_read_by_the_contract_or_named(content):
    assert_splits_read_or_named(yaml.safe_dump(content).encode())


@pytest.mark.parametrize(
    "text, what",
    [
        ("train: [seq_0, seq_0]\n", "listed twice in 'train'"),
        ("train: [seq_0]\ntest: [seq_0]\n", "in both 'train' and 'test'"),
        ("train: [1]\n", "quote it"),
        ("train: 0\n", "'train' must be a list"),
        ("1: []\ntrain: []\n", r"unknown key\(s\) \[1\]"),
        ("[" * 5000 + "]" * 5000, "nests lists or mappings too deeply"),
    ],
    ids=["twice in a split", "in two splits", "a number", "not a list", "a number as key", "5000 lists deep"],
)
def test_what_is_wrong_with_a_splits_yaml_is_said(tmp_path, text, what):
    (tmp_path / "splits.yaml").write_text(text)
    with pytest.raises(DataError, match=what) as err:
        split_sequences(tmp_path, SEQUENCES)
    assert str(tmp_path / "splits.yaml") in str(err.value)


# ---------------------------------------------------------------------------------------------
# SMD horizon ground truth (.mat)

FIELDS = ("X", "Y", "Nx", "Ny")


def cell() -> np.ndarray:
    """A 1 x 2 MATLAB cell array."""
    value = np.empty((1, 2), object)
    value[0, 0], value[0, 1] = np.array([[1.0]]), np.array([[2.0]])
    return value


NUMBERS = st.floats(allow_nan=True, allow_infinity=True, width=64)
FIELD_VALUES = st.one_of(
    NUMBERS.map(lambda v: ("number", v, np.array([[v]]))),
    st.integers(-(2**31), 2**31 - 1).map(lambda v: ("number", float(v), np.array([[v]], np.int32))),
    st.integers(0, 255).map(lambda v: ("number", float(v), np.array([[v]], np.uint8))),
    st.booleans().map(lambda v: ("number", float(v), np.array([[v]]))),
    st.just(("bad", None, np.zeros((0, 0)))),  # MATLAB's []
    st.lists(NUMBERS, min_size=2, max_size=3).map(lambda v: ("bad", None, np.array([v]))),
    st.text("abXY ", min_size=1, max_size=4).map(lambda v: ("bad", None, np.array([v]))),
    NUMBERS.map(lambda v: ("bad", None, np.array([[complex(v, 1.0)]]))),
    st.builds(lambda: ("bad", None, cell())),
)


def struct_array(entries: list[tuple], fields=FIELDS, shape=None) -> np.ndarray:
    struct = np.zeros(shape or (1, len(entries)), dtype=[(f, object) for f in fields])
    for index, entry in zip(np.ndindex(struct.shape), entries, strict=False):
        struct[index] = tuple(value for _, _, value in entry)
    return struct


def expected_line(entry: tuple) -> tuple[float, float, float, float] | None:
    """(X, Y, Nx, Ny) of an entry that can be used: four single finite numbers, Ny not 0; else None."""
    kinds, numbers = [k for k, _, _ in entry], [v for _, v, _ in entry]
    if kinds != ["number"] * 4 or not np.isfinite(numbers).all() or numbers[3] == 0:
        return None
    return tuple(numbers)


@examples(60)
@given(entries=st.lists(st.tuples(*[FIELD_VALUES] * 4), min_size=1, max_size=6), compressed=st.booleans())
def test_horizon_gt_entries_are_read_as_written(entries, compressed):
    with workdir() as tmp:
        path = tmp / "MVI_0001_VIS_OB_HorizonGT.mat"
        scipy.io.savemat(path, {"structXML": struct_array(entries)}, do_compression=compressed)
        truth = read_horizon_gt(path)
        assert len(truth) == len(entries)
        for i, entry in enumerate(entries):
            line = expected_line(entry)
            assert truth.good[i] == (line is not None), (entry, truth.problems[i])
            if line is None:
                assert np.isnan(truth.lines[i]).all() and truth.problems[i]
            else:
                np.testing.assert_array_equal(truth.lines[i], line)


VARIABLE = st.one_of(
    st.tuples(
        st.just("struct"),
        st.lists(st.sampled_from(FIELDS + ("extra",)), unique=True, max_size=5),
        st.tuples(st.integers(0, 3), st.integers(0, 3)),
    ),
    st.tuples(st.just("numbers"), st.just(()), st.tuples(st.integers(0, 3), st.integers(0, 3))),
    st.tuples(st.just("text"), st.just(()), st.just((1, 1))),
    st.tuples(st.just("cell"), st.just(()), st.just((1, 2))),
)


@examples(60)
@given(variables=st.dictionaries(st.sampled_from(["structXML", "horizon", "other"]), VARIABLE, max_size=3))
def test_a_mat_file_without_a_1_by_n_structxml_is_named(variables):
    """The oracle: a file is usable iff structXML is a struct array with fields X, Y, Nx, Ny, 1 x N or N x 1."""
    content = {}
    for name, (kind, fields, shape) in variables.items():
        if kind == "struct":
            fields = fields or ("X",)  # a struct has at least one field
            line = (("number", 1.0, np.array([[1.0]])),) * len(fields)
            content[name] = struct_array([line] * int(np.prod(shape)), fields, shape)
        else:
            content[name] = {"numbers": np.ones(shape), "text": "horizon", "cell": cell()}[kind]
    kind, fields, shape = variables.get("structXML", (None, (), (0,)))
    usable = kind == "struct" and set(FIELDS) <= set(fields) and min(shape) == 1
    with workdir() as tmp:
        path = tmp / "MVI_0001_VIS_OB_HorizonGT.mat"
        scipy.io.savemat(path, content)
        try:
            truth = read_horizon_gt(path)
        except DataError as err:
            assert str(path) in str(err)
            assert not usable, f"a usable ground truth was refused: {err}"
        else:
            assert usable, f"{variables} was accepted"
            assert len(truth) == int(np.prod(shape)) and truth.good.all()


def good_mat_bytes(n: int, compressed: bool) -> bytes:
    line = tuple(("number", v, np.array([[v]])) for v in (320.5, 90.0, 0.05, 1.0))
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {"structXML": struct_array([line] * n)}, do_compression=compressed)
    return buffer.getvalue()


@st.composite
def mat_bytes(draw) -> bytes:
    kind = draw(st.sampled_from(["damaged", "damaged", "damaged", "valid", "MATLAB header + random", "random"]))
    if kind == "random":
        return draw(st.binary(max_size=800))
    if kind == "valid":
        return good_mat_bytes(draw(st.integers(1, 8)), draw(st.booleans()))
    if kind == "MATLAB header + random":
        return good_mat_bytes(1, False)[:128] + draw(st.binary(max_size=600))
    return draw(damaged(good_mat_bytes(draw(st.integers(1, 8)), draw(st.booleans()))))[0]


@examples(120)
@given(raw=mat_bytes())
def test_a_damaged_mat_file_is_named_never_a_crash(raw):
    # a byte changed in an uncompressed file kills scipy's reader in about 2% of cases (scipy/scipy#25349),
    # too rarely to count on here: test_a_mat_file_that_kills_scipy_is_named makes one that always does
    with workdir() as tmp:
        path = tmp / "MVI_0001_VIS_OB_HorizonGT.mat"
        path.write_bytes(raw)
        try:
            truth = read_horizon_gt(path)
        except DataError as err:
            assert str(path) in str(err)
        else:
            assert truth.lines.shape == (len(truth), 4) and len(truth.problems) == len(truth)
            good = truth.good
            assert np.isfinite(truth.lines[good]).all() and (truth.lines[good, 3] != 0).all()
            assert np.isnan(truth.lines[~good]).all()
        assert path.read_bytes() == raw


def test_a_mat_file_that_kills_scipy_is_named(tmp_path):
    """Type code 8 in X's data element: scipy's reader takes its dtype from a NULL slot of a table
    indexed by that code, unchecked, and the interpreter dies (scipy/scipy#25349)."""
    raw = bytearray(good_mat_bytes(3, False))
    raw[raw.index(b"\x09\x00\x00\x00\x08\x00\x00\x00", 128)] = 8  # miDOUBLE, 8 bytes -> code 8
    path = tmp_path / "MVI_0001_VIS_OB_HorizonGT.mat"
    path.write_bytes(bytes(raw))
    with pytest.raises(BadSampleError, match="crashes scipy's MAT reader") as err:
        read_horizon_gt(path)
    assert str(path) in str(err.value)


def test_a_struct_claiming_more_entries_than_its_file_holds_is_named(tmp_path):
    raw = bytearray(good_mat_bytes(3, False))
    dims = raw.index(np.array([1, 3], "<i4").tobytes(), 128)  # structXML's dims, 1 x 3
    raw[dims : dims + 8] = np.array([1, 2**30], "<i4").tobytes()
    path = tmp_path / "MVI_0001_VIS_OB_HorizonGT.mat"
    path.write_bytes(bytes(raw))
    with pytest.raises(BadSampleError, match="claims 1 x 1073741824 entries") as err:
        read_horizon_gt(path)
    assert str(path) in str(err.value)


# ---------------------------------------------------------------------------------------------
# SMD videos in an SMD folder

SMD_NAMES = ["MVI_0001_VIS_OB", "MVI_0002_VIS_OB", "MVI_0003_VIS_OB"]
SMD_FRAMES, SMD_SIZE, SMD_INPUT = 4, (32, 18), dict(width=16, height=12)


def avi_bytes(n_frames: int, size: tuple[int, int] = SMD_SIZE, offset: int = 0) -> bytes:
    with workdir() as tmp:
        path = tmp / "video.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, size)
        for i in range(n_frames):
            writer.write(np.full((size[1], size[0], 3), 20 + 40 * i + offset, np.uint8))
        writer.release()
        return path.read_bytes()


GOOD_AVI = avi_bytes(SMD_FRAMES)


def write_smd(folder: Path) -> None:
    """Three videos of SMD_FRAMES frames with their horizon ground truth; splits.yaml puts the first alone in train."""
    for k, name in enumerate(SMD_NAMES):
        (folder / "Videos").mkdir(parents=True, exist_ok=True)
        (folder / "HorizonGT").mkdir(exist_ok=True)
        (folder / "Videos" / f"{name}.avi").write_bytes(avi_bytes(SMD_FRAMES, offset=k))
        (folder / "HorizonGT" / f"{name}_HorizonGT.mat").write_bytes(good_mat_bytes(SMD_FRAMES, k == 1))
    (folder / "splits.yaml").write_text(f"train: [{SMD_NAMES[0]}]\nval: [{SMD_NAMES[1]}]\ntest: [{SMD_NAMES[2]}]\n")


def opencv_frames(path: Path, n: int) -> list[np.ndarray]:
    """The first n frames OpenCV's capture loop gives, resized to the input and in RGB order."""
    capture = cv2.VideoCapture(str(path))
    frames = []
    while len(frames) < n:
        ok, bgr = capture.read()
        if not ok:
            break
        bgr = cv2.resize(bgr, (SMD_INPUT["width"], SMD_INPUT["height"]), interpolation=cv2.INTER_AREA)
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    capture.release()
    return frames


@st.composite
def video_bytes(draw) -> bytes:
    kind = draw(st.sampled_from(["damaged", "cut near the end", "another frame count", "another size", "random"]))
    if kind == "random":
        return draw(st.binary(max_size=2000))
    if kind == "cut near the end":  # the container still says how many frames; some are missing
        return GOOD_AVI[: draw(st.integers(len(GOOD_AVI) * 4 // 5, len(GOOD_AVI) - 1))]
    if kind == "another frame count":
        return avi_bytes(draw(st.sampled_from([SMD_FRAMES - 1, SMD_FRAMES + 1])))
    if kind == "another size":
        return avi_bytes(SMD_FRAMES, (draw(st.integers(8, 40)), draw(st.integers(8, 40))))
    return draw(damaged(GOOD_AVI))[0]


@examples(30)
@given(target=st.sampled_from(["video", "ground truth"]), data=st.data())
def test_a_bad_smd_file_is_named_or_skipped_and_nothing_is_written(target, data):
    raw = data.draw(video_bytes() if target == "video" else mat_bytes())
    with workdir() as tmp:
        folder, cache = tmp / "VIS_Onboard", tmp / "cache"
        write_smd(folder)
        name = SMD_NAMES[0]
        bad = folder / "Videos" / f"{name}.avi" if target == "video" else folder / "HorizonGT" / f"{name}_HorizonGT.mat"
        original = bad.read_bytes()
        bad.write_bytes(raw)
        before = tree_state(tmp / "VIS_Onboard")
        kwargs = dict(clip_len=1, max_frames=None, cache="disk", cache_dir=cache, **SMD_INPUT)
        try:
            strict = SMDVideos(tmp, on_bad_sample="error", **kwargs)
        except DataError as err:
            assert str(bad) in str(err)
            strict = None
        assert tree_state(folder) == before
        assert_no_partial_cache_entry(cache / "decoded")
        lenient = SMDVideos(tmp, on_bad_sample="skip", **kwargs)
        if strict is not None:
            assert strict.sequence_names == lenient.sequence_names == [name] and not lenient.bad_samples.skipped
            assert len(lenient) == SMD_FRAMES  # a clip per frame: as many frames as ground-truth entries
            if target == "video":  # what was read is what OpenCV decodes from the same bytes, all of it
                expected = opencv_frames(bad, SMD_FRAMES + 1)
                assert len(expected) == SMD_FRAMES
                for i, frame in enumerate(expected):
                    read = (lenient[i][0][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                    np.testing.assert_array_equal(read, frame)
        else:
            assert lenient.sequence_names != [name]
            assert all(n.startswith(name) for n in lenient.sequence_names)
            assert lenient.bad_samples.skipped and all(str(bad) in s for s in lenient.bad_samples.skipped)
        assert tree_state(folder) == before
        assert_no_partial_cache_entry(cache / "decoded")
        bad.write_bytes(original)
        assert SMDVideos(tmp, on_bad_sample="error", **kwargs).sequence_names == [name]  # a later good read works


# ---------------------------------------------------------------------------------------------
# The disk cache


def items(dataset) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(clip.numpy(), mask.numpy()) for clip, mask in (dataset[i] for i in range(len(dataset)))]


def assert_same_items(a, b) -> None:
    assert len(a) == len(b)
    for (clip_a, mask_a), (clip_b, mask_b) in zip(a, b, strict=True):
        np.testing.assert_array_equal(clip_a, clip_b)
        np.testing.assert_array_equal(mask_a, mask_b)


@examples(40)
@given(
    index=st.integers(0, 100),
    how=st.sampled_from(["truncated", "random bytes", "removed", "emptied", "another shape in its header"]),
    data=st.data(),
)
def test_a_damaged_cache_entry_is_decoded_again(index, how, data):
    with workdir() as tmp:
        root, cache = tmp / "spl", tmp / "cache"
        write_spl(root, ".png")
        kwargs = dict(split="train", clip_len=2, cache="disk", cache_dir=cache, **SPL_INPUT)
        SPLFolder(root, **kwargs)
        expected = items(SPLFolder(root, **{**kwargs, "cache": "memory"}))
        files = sorted((cache / "decoded").iterdir())
        victim = files[index % len(files)]
        if how == "truncated":
            victim.write_bytes(victim.read_bytes()[: data.draw(st.integers(0, victim.stat().st_size - 1))])
        elif how == "random bytes":
            victim.write_bytes(data.draw(st.binary(max_size=300)))
        elif how == "removed":
            victim.unlink()
        elif how == "another shape in its header" and victim.suffix == ".npy":  # one digit: still a valid .npy
            raw = victim.read_bytes()
            at = raw.index(b"'shape': (") + len(b"'shape': (")
            victim.write_bytes(raw[:at] + b"1" + raw[at + 1 :])
        else:
            victim.write_bytes(b"")
        assert_same_items(items(SPLFolder(root, **kwargs)), expected)
        assert_no_partial_cache_entry(cache / "decoded")
        with mock.patch("dflow.data.folder.read_rgb", side_effect=AssertionError("decoded again")):
            assert_same_items(items(SPLFolder(root, **kwargs)), expected)  # the entry was written anew


@examples(20)
@given(failing_write=st.integers(0, 3), interrupted=st.booleans())
def test_a_cache_write_that_fails_leaves_no_entry(failing_write, interrupted):
    """The n-th file written into the cache fails, the disk being full (a DataError names the
    cache) or the user pressing Ctrl-C: no partial entry is left, and a later read writes a whole one."""
    with workdir() as tmp:
        root, cache = tmp / "spl", tmp / "cache"
        write_spl(root, ".png")
        kwargs = dict(split="train", clip_len=2, cache="disk", cache_dir=cache, **SPL_INPUT)
        real, writes = clips._write_atomically, []

        def fails_at_one_write(path, write):
            writes.append(path)
            if len(writes) - 1 != failing_write:
                return real(path, write)

            def half_then_fail(handle):
                handle.write(b"\x93NUMPY half of it")
                raise KeyboardInterrupt if interrupted else OSError(errno.ENOSPC, "No space left on device")

            return real(path, half_then_fail)

        with mock.patch.object(clips, "_write_atomically", fails_at_one_write):
            with pytest.raises(KeyboardInterrupt if interrupted else DataError) as err:
                SPLFolder(root, **kwargs)
        if not interrupted:
            assert "cannot write the decode cache" in str(err.value) and str(cache / "decoded") in str(err.value)
        assert not list((cache / "decoded").glob("*.done"))
        assert_no_partial_cache_entry(cache / "decoded")
        expected = items(SPLFolder(root, **{**kwargs, "cache": "memory"}))
        assert_same_items(items(SPLFolder(root, **kwargs)), expected)
        assert len(list((cache / "decoded").glob("*.done"))) == 1
