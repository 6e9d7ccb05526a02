"""The SMD on-board videos: the horizon mask, the layout and its known faults, and the synthetic stand-in.

Fixtures are written in the real formats: MJPG AVIs through cv2.VideoWriter and HorizonGT files as
(1, N) MATLAB struct arrays through scipy.io.savemat, read back the way MATLAB files load in scipy.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io
import torch

from dflow.data import smd
from dflow.data.clips import BadSampleError
from dflow.data.datamodule import SegmentationDataModule
from dflow.data.smd import SMDVideos, find_smd_folder, find_videos, horizon_mask, read_horizon_gt
from dflow.data.synthetic import smd as synthetic_smd
from dflow.data.synthetic.smd import write as synthetic_smd_write

WIDTH, HEIGHT = 64, 36  # fixture videos
NAMES = ["MVI_0788_VIS_OB", "MVI_0789_VIS_OB", "MVI_0790_VIS_OB", "MVI_0792_VIS_OB", "MVI_0794_VIS_OB"]
FRAMES = 6
SMALL_SIZE = dict(width=32, height=24)  # the network's resolution in these tests: a different aspect ratio


# ---------------------------------------------------------------------------------------------
# Writing fixtures


def fixture_line(video: int, frame: int) -> tuple[float, float, float, float]:
    """Frame `frame` of video `video`: a slightly tilted horizon that moves down a row per frame.

    Odd videos give the normal pointing up: 'below' must not depend on its sign.
    """
    angle = 0.1 * (1 if video % 2 == 0 else -1)
    sign = 1 if video % 2 == 0 else -1
    return (WIDTH / 2 + 0.5, 14.0 + frame, -math.sin(angle) * sign, math.cos(angle) * sign)


def write_avi(path: Path, n_frames: int, offset: int = 0, width: int = WIDTH, height: int = HEIGHT) -> None:
    """Frame i is a flat colour: blue 200 (on disk, BGR) and grey 10 + 20 * i + offset in red and green."""
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (width, height))
    assert writer.isOpened()
    for i in range(n_frames):
        frame = np.full((height, width, 3), 10 + 20 * i + offset, np.uint8)
        frame[..., 0] = 200
        writer.write(frame)
    writer.release()


EMPTY = np.zeros((0, 0))


def struct_xml(lines: list[tuple]) -> np.ndarray:
    """A (1, N) struct array with fields X, Y, Nx, Ny as MATLAB saves one (each a 1x1 double, or empty)."""
    struct = np.zeros((1, len(lines)), dtype=[(f, object) for f in ("X", "Y", "Nx", "Ny")])
    for i, line in enumerate(lines):
        struct[0, i] = tuple(v if isinstance(v, np.ndarray) else np.array([[float(v)]]) for v in line)
    return struct


def write_mat(path: Path, lines: list[tuple]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(path, {"structXML": struct_xml(lines)})


def gt_path(folder: Path, name: str, index: int) -> Path:
    """Both naming variants of the distribution: with and without the underscore."""
    return folder / "HorizonGT" / f"{name}{'_' if index % 2 == 0 else ''}HorizonGT.mat"


def make_smd(base: Path, doubled: bool = False, n_frames: int = FRAMES) -> Path:
    """Five videos of n_frames in <base>/VIS_Onboard[/VIS_Onboard]; returns the folder with Videos/."""
    folder = base / "VIS_Onboard" / "VIS_Onboard" if doubled else base / "VIS_Onboard"
    for k, name in enumerate(NAMES):
        write_avi(folder / "Videos" / f"{name}.avi", n_frames, offset=k)
        write_mat(gt_path(folder, name, k), [fixture_line(k, i) for i in range(n_frames)])
    (folder / "ObjectGT").mkdir()  # present in the distribution, not used
    return folder


@pytest.fixture
def smd_folder(tmp_path) -> Path:
    return make_smd(tmp_path / "smd")


def only_train(folder: Path, train: list[str]) -> None:
    """A splits.yaml putting `train` in training and the rest in val and test."""
    rest = [n for n in NAMES if n not in train]
    (folder / "splits.yaml").write_text(f"train: {train}\nval: {rest[:1]}\ntest: {rest[1:]}\n".replace("'", ""))


def folder_digest(root: Path) -> str:
    digest = hashlib.sha1()
    for path in sorted(root.rglob("*")):
        digest.update(str(path.relative_to(root)).encode())
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()


# ---------------------------------------------------------------------------------------------
# horizon_mask


def _to_opencv(points_matlab: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """MATLAB 1-based source coordinates -> OpenCV coordinates (pixel centres at integers) of the resized grid."""
    continuous = (points_matlab - 0.5) * [sx, sy]
    return continuous - 0.5


def fillpoly_oracle(line, src_size, size) -> tuple[np.ndarray, np.ndarray]:
    """The part of the frame below the line, as a polygon rasterised with cv2.fillPoly on the resized grid.

    Points of the line (and one below it) are mapped to the resized grid one by one; the frame's
    rectangle is clipped by the line through them. Returns the mask and where it is trustworthy:
    pixels whose 3x3 neighbourhood is all one class.
    """
    X, Y, Nx, Ny = line
    sx, sy = size[0] / src_size[0], size[1] / src_size[1]
    point, normal = np.array([X, Y]), np.array([Nx, Ny]) / math.hypot(Nx, Ny)
    along = np.array([normal[1], -normal[0]])
    a, b, below = _to_opencv(
        np.array([point - 50 * along, point + 50 * along, point + 50 * normal * np.sign(Ny)]), sx, sy
    )
    edge = b - a

    def side(p: np.ndarray) -> float:  # the cross product: its sign tells the side of the line
        return edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0])

    keep = np.sign(side(below))
    rect = [np.array(c, float) for c in [(-2, -2), (size[0] + 2, -2), (size[0] + 2, size[1] + 2), (-2, size[1] + 2)]]
    polygon = []
    for p, q in zip(rect, rect[1:] + rect[:1], strict=True):  # Sutherland-Hodgman against one line
        dp, dq = keep * side(p), keep * side(q)
        if dp >= 0:
            polygon.append(p)
        if dp * dq < 0:
            polygon.append(p + (q - p) * dp / (dp - dq))
    mask = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillPoly(mask, [np.round(np.array(polygon) * 256).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=8)
    kernel = np.ones((3, 3), np.uint8)
    stable = cv2.erode(mask, kernel, borderType=cv2.BORDER_REPLICATE) == cv2.dilate(
        mask, kernel, borderType=cv2.BORDER_REPLICATE
    )
    return mask.astype(bool), stable


def back_projection_oracle(line, src_size, size) -> tuple[np.ndarray, np.ndarray]:
    """Each resized pixel centre mapped back to the source frame's MATLAB coordinates, the line
    equation evaluated there; trustworthy more than 1.5 source pixels from the line."""
    X, Y, Nx, Ny = line
    sx, sy = size[0] / src_size[0], size[1] / src_size[1]
    cols, rows = np.meshgrid(np.arange(size[0]), np.arange(size[1]))
    xm, ym = (cols + 0.5) / sx + 0.5, (rows + 0.5) / sy + 0.5
    value = (Nx * (xm - X) + Ny * (ym - Y)) / math.hypot(Nx, Ny)
    below = value * np.sign(Ny) > 0
    return below, np.abs(value) > 1.5 * max(1 / sx, 1 / sy)


LINES = {
    "horizontal": (960.5, 540.5, 0.0, 1.0),
    "tilted": (700.0, 620.0, -math.sin(math.radians(8)), math.cos(math.radians(8))),
    "tilted, normal up": (1300.0, 400.0, math.sin(math.radians(-5)), -math.cos(math.radians(-5))),
    "steep": (1000.0, 500.0, -math.sin(math.radians(70)), math.cos(math.radians(70))),
}
SIZES = {"320x240 (aspect changes)": (320, 240), "160x90": (160, 90), "97x61": (97, 61), "upscaled": (2400, 1400)}


@pytest.mark.parametrize("size", SIZES.values(), ids=SIZES.keys())
@pytest.mark.parametrize("line", LINES.values(), ids=LINES.keys())
def test_horizon_mask_matches_independent_rasterisations(line, size):
    mask = horizon_mask(*line, src_width=1920, src_height=1080, width=size[0], height=size[1])
    assert mask.shape == (size[1], size[0]) and mask.dtype == bool
    assert mask.any() and not mask.all()
    for oracle in (fillpoly_oracle, back_projection_oracle):
        expected, trusted = oracle(line, (1920, 1080), size)
        assert trusted.mean() > 0.8
        np.testing.assert_array_equal(mask[trusted], expected[trusted], err_msg=oracle.__name__)


def test_horizon_mask_pixel_convention():
    # MATLAB's Y = 540.5 is the edge between rows 540 and 541 (1-based), i.e. the middle of 1080 rows:
    # downscaled to 240 rows exactly the lower 120 are sea.
    mask = horizon_mask(960.5, 540.5, 0.0, 1.0, src_width=1920, src_height=1080, width=320, height=240)
    assert not mask[:120].any() and mask[120:].all()
    # Y = 1 is the centre of the first row: on the line counts as sea.
    assert horizon_mask(5, 1.0, 0.0, 1.0, src_width=10, src_height=4, width=10, height=4).all()
    assert not horizon_mask(5, 1.01, 0.0, 1.0, src_width=10, src_height=4, width=10, height=4)[0].any()
    # A 45-degree line through the centre of pixel (row 2, col 2) (MATLAB (3, 3)): diagonal on it, sea below.
    diagonal = horizon_mask(3, 3, -1.0, 1.0, src_width=6, src_height=6, width=6, height=6)
    np.testing.assert_array_equal(diagonal, np.tril(np.ones((6, 6), bool)))


@pytest.mark.parametrize(
    "args, message",
    [
        ((np.nan, 1.0, 0.0, 1.0), "not finite"),
        ((1.0, 1.0, 1.0, 0.0), "vertical"),
        ((1.0, 1.0, 0.0, 0.0), "vertical"),
    ],
)
def test_horizon_mask_rejects_degenerate_lines(args, message):
    with pytest.raises(ValueError, match=message):
        horizon_mask(*args, src_width=10, src_height=10, width=5, height=5)
    with pytest.raises(ValueError, match="width"):
        horizon_mask(1.0, 1.0, 0.0, 1.0, src_width=10, src_height=10, width=0, height=5)


# ---------------------------------------------------------------------------------------------
# Layout


def test_read_horizon_gt_as_scipy_loads_matlab_structs(smd_folder):
    path = gt_path(smd_folder, NAMES[1], 1)
    raw = scipy.io.loadmat(path)["structXML"]
    assert raw.shape == (1, FRAMES) and raw[0, 0]["X"].shape == (1, 1)  # what MATLAB files look like
    truth = read_horizon_gt(path)
    assert len(truth) == FRAMES and truth.good.all()
    np.testing.assert_allclose(truth.lines, [fixture_line(1, i) for i in range(FRAMES)])


LEVELS = ["holds VIS_Onboard", "is VIS_Onboard", "holds a doubled VIS_Onboard", "is the inner of a doubled one"]


@pytest.mark.parametrize("level", LEVELS)
def test_root_may_point_at_any_level_of_the_layout(tmp_path, level):
    doubled = "doubled" in level
    folder = make_smd(tmp_path / "smd", doubled=doubled)
    root = {
        LEVELS[0]: tmp_path / "smd",
        LEVELS[1]: tmp_path / "smd" / "VIS_Onboard",
        LEVELS[2]: tmp_path / "smd",
        LEVELS[3]: folder,
    }[level]
    assert find_smd_folder(root) == folder
    assert SMDVideos.holds_data(root) and SMDVideos.holds_data(str(root))
    names = []
    for split in ("train", "val", "test"):
        names += SMDVideos(root, split=split, clip_len=2, **SMALL_SIZE).sequence_names
    assert sorted(names) == NAMES  # both HorizonGT naming variants are matched


def test_holds_data_is_false_without_videos(tmp_path):
    assert not SMDVideos.holds_data(None) and not SMDVideos.holds_data("")
    assert not SMDVideos.holds_data(tmp_path / "nowhere")
    (tmp_path / "VIS_Onboard" / "Videos").mkdir(parents=True)
    (tmp_path / "VIS_Onboard" / "HorizonGT").mkdir()
    assert not SMDVideos.holds_data(tmp_path)
    with pytest.raises(FileNotFoundError, match="has a horizon ground truth"):
        SMDVideos(tmp_path)
    with pytest.raises(FileNotFoundError, match="no SMD on-board data"):
        SMDVideos(tmp_path / "VIS_Onboard" / "Videos")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        SMDVideos(tmp_path / "nowhere")


def test_videos_smaller_than_the_model_are_named_in_the_contracts_words(smd_folder, caplog):
    """A model larger than the videos trains on upsized frames the deployed model refuses (the
    preprocessing contract): one warning per split, as the folder data set gives."""
    from dflow.deploy.contract import ExportError, resize_area

    only_train(smd_folder, [NAMES[0], NAMES[1]])
    with pytest.raises(ExportError) as refused:
        resize_area(np.zeros((HEIGHT, WIDTH, 3), np.uint8), (WIDTH * 2, HEIGHT))
    with caplog.at_level("WARNING"):
        SMDVideos(smd_folder, split="train", clip_len=1, width=WIDTH * 2, height=HEIGHT)
    assert caplog.text.count(str(refused.value).split(";")[0]) == 1
    assert f"at most {WIDTH}x{HEIGHT}" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        SMDVideos(smd_folder, split="train", clip_len=1, **SMALL_SIZE)
    assert "smaller than the model" not in caplog.text


def test_items_are_clips_with_the_last_frames_horizon(smd_folder):
    only_train(smd_folder, [NAMES[0], NAMES[1]])
    ds = SMDVideos(smd_folder.parent, split="train", clip_len=3, **SMALL_SIZE)
    assert ds.sequence_names == NAMES[:2]
    assert len(ds) == 2 * (FRAMES - 3 + 1)
    for video, end in [(0, 2), (1, 2), (1, 5)]:
        clip, mask = ds[video * (FRAMES - 2) + (end - 2)]  # clips of a video end at frames 2, 3, ...
        assert clip.shape == (3, 3, 24, 32) and clip.dtype == torch.float32
        assert mask.shape == (1, 24, 32) and mask.dtype == torch.float32
        # RGB order (blue, written as 200, is last) and frame order (grey 10 + 20 * i + offset)
        assert torch.allclose(clip[:, 2], torch.full_like(clip[:, 2], 200 / 255), atol=4 / 255)
        greys = clip[:, 0].mean(dim=(1, 2)) * 255
        expected = torch.tensor([10.0 + 20 * f + video for f in range(end - 2, end + 1)])
        assert torch.allclose(greys, expected, atol=3)
        line = fixture_line(video, end)
        expected_mask = horizon_mask(*line, src_width=WIDTH, src_height=HEIGHT, **SMALL_SIZE)
        torch.testing.assert_close(mask[0], torch.from_numpy(expected_mask.astype(np.float32)))


def test_rectangle_labels_train_and_the_exact_sea_is_kept_for_scoring(smd_folder):
    only_train(smd_folder, [NAMES[0], NAMES[1]])
    ds = SMDVideos(smd_folder, split="train", clip_len=1, label="rectangle", **SMALL_SIZE)
    ds.return_info = True
    assert ds.has_exact
    sy = SMALL_SIZE["height"] / HEIGHT
    for video in (0, 1):
        for frame in range(FRAMES):
            _, mask, info = ds[video * FRAMES + frame]
            rectangle = mask[0].numpy().astype(bool)
            # full rows from one row down: a rectangle over the sea as wide as the frame
            top = int(np.argmax(rectangle.any(axis=1)))
            assert rectangle[top:].all() and not rectangle[:top].any()
            # by hand: the horizon passes the frame's centre at MATLAB y = 14 + frame, which is
            # (14 + frame - 0.5) * sy in our coordinates; the tilt averages out over the columns
            assert abs(top - (14 + frame - 0.5) * sy) <= 1.0
            line = fixture_line(video, frame)
            sea = horizon_mask(*line, src_width=WIDTH, src_height=HEIGHT, **SMALL_SIZE)
            np.testing.assert_array_equal(info["exact"][0].numpy().astype(bool), sea)
            assert not np.array_equal(rectangle, sea)  # the tilt makes the rectangle weak
    plain = SMDVideos(smd_folder, split="train", clip_len=1, **SMALL_SIZE)
    assert not plain.has_exact
    with pytest.raises(ValueError, match=r"^data\.label: 'box' is not allowed; it must be one of horizon, rectangle$"):
        SMDVideos(smd_folder, label="box")


def test_max_frames(smd_folder):
    only_train(smd_folder, [NAMES[0]])
    assert len(SMDVideos(smd_folder, clip_len=1, max_frames=3, **SMALL_SIZE)) == 3
    assert len(SMDVideos(smd_folder, clip_len=1, max_frames=None, **SMALL_SIZE)) == FRAMES
    assert len(SMDVideos(smd_folder, clip_len=1, max_frames=100, **SMALL_SIZE)) == FRAMES
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="max_frames"):
            SMDVideos(smd_folder, max_frames=bad)


def test_a_bad_frame_after_max_frames_is_not_used_nor_reported(smd_folder, caplog):
    only_train(smd_folder, [NAMES[0]])
    lines = [fixture_line(0, i) for i in range(FRAMES)]
    lines[4] = (EMPTY, *lines[4][1:])
    write_mat(gt_path(smd_folder, NAMES[0], 0), lines)
    ds = SMDVideos(smd_folder, clip_len=2, max_frames=4, on_bad_sample="error", **SMALL_SIZE)
    assert ds.sequence_names == [NAMES[0]] and len(ds) == 3


def test_split_is_by_video(smd_folder):
    splits = {
        s: SMDVideos(smd_folder, split=s, clip_len=2, val_fraction=0.2, test_fraction=0.2, **SMALL_SIZE)
        for s in ("train", "val", "test")
    }
    names = {s: set(ds.sequence_names) for s, ds in splits.items()}
    assert names["train"].isdisjoint(names["val"]) and names["train"].isdisjoint(names["test"])
    assert names["val"].isdisjoint(names["test"])
    assert sorted(set.union(*names.values())) == NAMES
    assert (len(names["train"]), len(names["val"]), len(names["test"])) == (3, 1, 1)
    again = SMDVideos(smd_folder, split="test", clip_len=2, val_fraction=0.2, test_fraction=0.2, **SMALL_SIZE)
    assert set(again.sequence_names) == names["test"]
    others = {tuple(SMDVideos(smd_folder, split="test", split_seed=s, **SMALL_SIZE).sequence_names) for s in range(6)}
    assert len(others) > 1  # the seed picks the held-out videos


def test_splits_yaml_is_honoured_in_the_doubled_folder(tmp_path):
    folder = make_smd(tmp_path, doubled=True)
    only_train(folder, [NAMES[3], NAMES[4]])
    assert SMDVideos(tmp_path, split="train", clip_len=2, **SMALL_SIZE).sequence_names == NAMES[3:]
    assert SMDVideos(tmp_path, split="val", clip_len=2, **SMALL_SIZE).sequence_names == [NAMES[0]]


# ---------------------------------------------------------------------------------------------
# Known faults


def make_count_mismatch(folder: Path) -> tuple[Path, str]:
    write_mat(gt_path(folder, NAMES[1], 1), [fixture_line(1, i) for i in range(FRAMES + 1)])
    return folder / "Videos" / f"{NAMES[1]}.avi", f"has {FRAMES} frames but its horizon ground truth"


def make_unreadable(folder: Path) -> tuple[Path, str]:
    video = folder / "Videos" / f"{NAMES[1]}.avi"
    video.write_bytes(b"RIFF\x00\x00\x00\x00AVI not really a video" * 10)
    return video, "cannot open video"


@pytest.mark.parametrize("make_fault", [make_count_mismatch, make_unreadable], ids=["count mismatch", "unreadable"])
def test_bad_videos_are_skipped_with_a_reason_or_raise(smd_folder, caplog, make_fault):
    only_train(smd_folder, [NAMES[0], NAMES[1], NAMES[2]])
    video, reason = make_fault(smd_folder)
    with caplog.at_level(logging.WARNING):
        ds = SMDVideos(smd_folder, clip_len=2, **SMALL_SIZE)
    assert ds.sequence_names == [NAMES[0], NAMES[2]]
    assert reason in caplog.text and str(video) in caplog.text
    assert len(ds.bad_samples.skipped) == 1 and "1 bad sample(s) skipped" in caplog.text
    with pytest.raises(BadSampleError, match=reason) as err:
        SMDVideos(smd_folder, clip_len=2, on_bad_sample="error", **SMALL_SIZE)
    assert str(video) in str(err.value)


BAD_ENTRIES = {
    "empty X": (lambda line: (EMPTY, *line[1:]), "field X is empty"),
    "empty Ny": (lambda line: (*line[:3], EMPTY), "field Ny is empty"),
    "two values": (lambda line: (np.array([[1.0, 2.0]]), *line[1:]), "field X holds 2 values"),
    "not finite": (lambda line: (line[0], np.array([[np.nan]]), *line[2:]), "field Y is nan"),
    "vertical": (lambda line: (*line[:2], 1.0, 0.0), "no side below the line"),
    "text": (lambda line: (np.array(["a"]), *line[1:]), "field X is not a number"),
}


@pytest.mark.parametrize("make_entry, reason", BAD_ENTRIES.values(), ids=BAD_ENTRIES.keys())
def test_a_bad_entry_splits_its_video_into_runs(smd_folder, caplog, make_entry, reason):
    only_train(smd_folder, [NAMES[2]])
    lines = [fixture_line(2, i) for i in range(FRAMES)]
    lines[2] = make_entry(lines[2])
    mat = gt_path(smd_folder, NAMES[2], 2)
    write_mat(mat, lines)
    with caplog.at_level(logging.WARNING):
        ds = SMDVideos(smd_folder, clip_len=2, **SMALL_SIZE)
    assert ds.sequence_names == [f"{NAMES[2]}[0:2]", f"{NAMES[2]}[3:6]"]
    assert len(ds) == 1 + 2  # no clip of 2 frames spans the left-out frame 3 (1-based)
    assert reason in caplog.text and "frame 3" in caplog.text and str(mat) in caplog.text
    with caplog.at_level(logging.WARNING):  # a one-frame run gives no clip of 3 and says so
        assert SMDVideos(smd_folder, clip_len=3, **SMALL_SIZE).sequence_names == [f"{NAMES[2]}[3:6]"]
    assert f"{NAMES[2]}[0:2] has 2 frames, fewer than data.clip_len=3" in caplog.text
    with pytest.raises(BadSampleError, match=reason) as err:
        SMDVideos(smd_folder, clip_len=2, on_bad_sample="error", **SMALL_SIZE)
    assert str(mat) in str(err.value) and "frame 3" in str(err.value)


def _struct_with(fields: tuple[str, ...], shape=(1, FRAMES)) -> np.ndarray:
    struct = np.zeros(shape, dtype=[(f, object) for f in fields])
    for index in np.ndindex(shape):
        struct[index] = tuple(np.array([[1.0]]) for _ in fields)
    return struct


MALFORMED = {
    "not a MAT file": (lambda p: p.write_bytes(b"MATLAB? no." * 20), "not a MAT file scipy can read"),
    "empty file": (lambda p: p.write_bytes(b""), "not a MAT file scipy can read"),
    "no structXML": (lambda p: scipy.io.savemat(p, {"horizon": np.zeros((1, 3))}), "no variable structXML"),
    "not a struct": (lambda p: scipy.io.savemat(p, {"structXML": np.zeros((1, FRAMES))}), "not a struct array"),
    "missing field": (
        lambda p: scipy.io.savemat(p, {"structXML": _struct_with(("X", "Y", "Nx"))}),
        "lacks field\\(s\\) Ny",
    ),
    "wrong shape": (
        lambda p: scipy.io.savemat(p, {"structXML": _struct_with(("X", "Y", "Nx", "Ny"), (2, 3))}),
        "2 x 3 struct array; expected 1 x N",
    ),
}


@pytest.mark.parametrize("corrupt, message", MALFORMED.values(), ids=MALFORMED.keys())
def test_a_malformed_mat_names_the_file(smd_folder, caplog, corrupt, message):
    only_train(smd_folder, [NAMES[0], NAMES[3]])
    mat = gt_path(smd_folder, NAMES[3], 3)
    corrupt(mat)
    with pytest.raises(BadSampleError, match=message) as err:
        SMDVideos(smd_folder, clip_len=2, on_bad_sample="error", **SMALL_SIZE)
    assert str(mat) in str(err.value)
    with caplog.at_level(logging.WARNING):
        ds = SMDVideos(smd_folder, clip_len=2, **SMALL_SIZE)
    assert ds.sequence_names == [NAMES[0]] and str(mat) in caplog.text


def test_a_horizon_ground_truth_is_matched_with_its_suffix_in_any_case(smd_folder):
    """X_HorizonGT.MAT is X's ground truth, as X.AVI is a video."""
    mat = gt_path(smd_folder, NAMES[0], 0)
    mat.rename(mat.with_suffix(".MAT"))
    pairs, problems = find_videos(smd_folder)
    assert problems == [] and sorted(pairs) == NAMES and pairs[NAMES[0]][1] == mat.with_suffix(".MAT")


def test_unmatched_files_are_named(smd_folder, caplog):
    lost = gt_path(smd_folder, NAMES[4], 4)
    lost.unlink()
    orphan = smd_folder / "HorizonGT" / "MVI_0999_VIS_OB_HorizonGT.mat"
    write_mat(orphan, [fixture_line(0, 0)])
    stray = smd_folder / "HorizonGT" / "notes.mat"
    write_mat(stray, [fixture_line(0, 0)])
    video = smd_folder / "Videos" / f"{NAMES[4]}.avi"
    with caplog.at_level(logging.WARNING):
        names = [
            SMDVideos(
                smd_folder, split=s, clip_len=2, val_fraction=0.25, test_fraction=0.25, **SMALL_SIZE
            ).sequence_names
            for s in ("train", "val", "test")
        ]
    assert sorted(sum(names, [])) == NAMES[:4]
    assert f"video {video} has no horizon ground truth" in caplog.text
    assert f"horizon ground truth {orphan} has no video" in caplog.text
    assert f"horizon ground truth {stray} is not named" in caplog.text
    # on_bad_sample="error" stops at each in turn
    for path, message, fix in [
        (stray, "is not named", stray.unlink),
        (video, "has no horizon ground truth", lambda: write_mat(lost, [fixture_line(4, i) for i in range(FRAMES)])),
        (orphan, "has no video", orphan.unlink),
    ]:
        with pytest.raises(BadSampleError, match=message) as err:
            SMDVideos(smd_folder, on_bad_sample="error")
        assert str(path) in str(err.value)
        fix()
    assert len(SMDVideos(smd_folder, on_bad_sample="error", **SMALL_SIZE)) > 0


def test_nothing_is_written_into_the_data_folder(smd_folder, tmp_path):
    lines = [fixture_line(0, i) for i in range(FRAMES)]
    lines[1] = (EMPTY, *lines[1][1:])
    write_mat(gt_path(smd_folder, NAMES[0], 0), lines)
    make_count_mismatch(smd_folder)
    before = folder_digest(smd_folder.parent)
    for split in ("train", "val", "test"):
        for cache in ("memory", "disk"):
            SMDVideos(
                smd_folder.parent, split=split, clip_len=2, cache=cache, cache_dir=tmp_path / "cache", **SMALL_SIZE
            )
    assert folder_digest(smd_folder.parent) == before


def test_disk_cache_decodes_once(smd_folder, tmp_path, monkeypatch):
    only_train(smd_folder, [NAMES[0], NAMES[1]])
    kwargs = dict(clip_len=2, cache="disk", cache_dir=tmp_path / "cache", **SMALL_SIZE)
    first = SMDVideos(smd_folder, **kwargs)
    assert len(list((tmp_path / "cache" / "decoded").glob("smd_*.done"))) == 2

    def no_decoding(*args, **kwargs):
        raise AssertionError("decoded again")

    monkeypatch.setattr(smd, "_read_video", no_decoding)
    second = SMDVideos(smd_folder, **kwargs)
    assert second.sequence_names == first.sequence_names and len(second) == len(first)
    for i in range(len(first)):
        torch.testing.assert_close(first[i][0], second[i][0])
        torch.testing.assert_close(first[i][1], second[i][1])
    with pytest.raises(AssertionError, match="decoded again"):  # another resolution is another key
        SMDVideos(smd_folder, **{**kwargs, "width": 16})
    with pytest.raises(AssertionError, match="decoded again"):  # and so is another max_frames
        SMDVideos(smd_folder, **{**kwargs, "max_frames": 4})
    # a changed ground truth changes the key: that video is decoded again
    write_mat(gt_path(smd_folder, NAMES[1], 1), [fixture_line(0, i) for i in range(FRAMES)])
    with pytest.raises(AssertionError, match="decoded again"):
        SMDVideos(smd_folder, **kwargs)


def test_argument_checks(smd_folder):
    with pytest.raises(ValueError, match="^split: .* is not allowed; it must be one of train, val, test$"):
        SMDVideos(smd_folder, split="training")
    with pytest.raises(ValueError, match="data.cache"):
        SMDVideos(smd_folder, cache="ram")
    with pytest.raises(ValueError, match="on_bad_sample"):
        SMDVideos(smd_folder, on_bad_sample="ignore")
    with pytest.raises(ValueError, match="data.width"):
        SMDVideos(smd_folder, width=0)


# ---------------------------------------------------------------------------------------------
# The synthetic stand-in

SMALL = {"num_videos": 3, "frames_per_video": 6, "width": 96, "height": 54, "seed": 1}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    return synthetic_smd.generate_synthetic_smd(tmp_path_factory.mktemp("smd") / "data", **SMALL)


def synthetic_videos(root: Path) -> list[tuple[Path, Path]]:
    """(video, ground truth) pairs as a user would find them, by name."""
    folder = root / "VIS_Onboard"
    pairs = []
    for video in sorted((folder / "Videos").glob("*.avi")):
        (mat,) = [
            p
            for p in (folder / "HorizonGT").iterdir()
            if p.name.startswith(video.stem + "_H") or p.name == f"{video.stem}HorizonGT.mat"
        ]
        pairs.append((video, mat))
    return pairs


def read_frames(video: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames


def test_synthetic_layout_and_metadata(synthetic):
    assert sorted(p.name for p in synthetic.iterdir()) == ["VIS_Onboard", "dflow_synthetic.json"]
    assert sorted(p.name for p in (synthetic / "VIS_Onboard").iterdir()) == ["HorizonGT", "Videos"]
    names = [f"MVI_{788 + k:04d}_VIS_OB" for k in range(3)]
    assert sorted(p.stem for p in (synthetic / "VIS_Onboard" / "Videos").iterdir()) == names
    gts = sorted(p.name for p in (synthetic / "VIS_Onboard" / "HorizonGT").iterdir())
    assert gts == [f"{names[0]}_HorizonGT.mat", f"{names[1]}HorizonGT.mat", f"{names[2]}_HorizonGT.mat"]
    metadata = json.loads((synthetic / "dflow_synthetic.json").read_text())
    assert metadata["version"] == synthetic_smd.SYNTHETIC_SMD_VERSION == SMDVideos.synthetic_version()
    assert metadata["params"] == SMALL
    assert [v["name"] for v in metadata["videos"]] == names
    assert {v["weather"] for v in metadata["videos"]} == {"bright", "overcast", "dusk"}
    for video, mat in synthetic_videos(synthetic):
        frames = read_frames(video)
        assert len(frames) == SMALL["frames_per_video"]
        assert all(f.shape == (SMALL["height"], SMALL["width"], 3) for f in frames)
        struct = scipy.io.loadmat(mat)["structXML"]
        assert struct.shape == (1, SMALL["frames_per_video"]) and set(struct.dtype.names) == {"X", "Y", "Nx", "Ny"}
        assert all(struct[0, i][f].shape == (1, 1) for i in range(struct.shape[1]) for f in struct.dtype.names)


def synthetic_lines(mat: Path) -> np.ndarray:
    """(N, 4) X, Y, Nx, Ny read straight from scipy's struct array."""
    struct = scipy.io.loadmat(mat)["structXML"]
    return np.array([[float(struct[0, i][f][0, 0]) for f in ("X", "Y", "Nx", "Ny")] for i in range(struct.shape[1])])


def test_synthetic_loads_and_its_masks_are_the_mat_lines(synthetic):
    pairs = {video.stem: mat for video, mat in synthetic_videos(synthetic)}
    seen = []
    for split in ("train", "val", "test"):
        ds = SMDVideos(synthetic, split=split, clip_len=2, width=40, height=30, on_bad_sample="error")
        assert len(ds.sequence_names) == 1 and len(ds) == SMALL["frames_per_video"] - 1
        (name,) = ds.sequence_names
        seen.append(name)
        lines = synthetic_lines(pairs[name])
        for i in range(len(ds)):
            _, mask = ds[i]
            X, Y, Nx, Ny = lines[i + 1]
            expected = horizon_mask(
                X, Y, Nx, Ny, src_width=SMALL["width"], src_height=SMALL["height"], width=40, height=30
            )
            torch.testing.assert_close(mask[0], torch.from_numpy(expected.astype(np.float32)))
    assert sorted(seen) == sorted(pairs)


def test_synthetic_horizon_moves_smoothly_and_tilts(synthetic):
    for _, mat in synthetic_videos(synthetic):
        lines = synthetic_lines(mat)
        assert np.allclose(np.hypot(lines[:, 2], lines[:, 3]), 1) and (lines[:, 3] > 0).all()  # unit, into the sea
        roll = np.degrees(np.arctan2(-lines[:, 2], lines[:, 3]))
        assert np.abs(roll).max() < 15 and np.abs(np.diff(roll)).max() < 1.5
        assert np.ptp(roll) > 0.01 and np.ptp(lines[:, 1]) > 0.01  # it moves
        assert (0.1 * SMALL["height"] < lines[:, 1]).all() and (lines[:, 1] < 0.9 * SMALL["height"]).all()


def test_synthetic_frames_look_like_sea_below_sky(synthetic):
    coolness = []
    for video, mat in synthetic_videos(synthetic):
        size = dict(src_width=SMALL["width"], src_height=SMALL["height"], width=SMALL["width"], height=SMALL["height"])
        sea_l, sky_l = [], []
        for frame, line in zip(read_frames(video), synthetic_lines(mat), strict=True):
            sea = horizon_mask(*line, **size)
            lightness = cv2.cvtColor(frame, cv2.COLOR_BGR2LAB)[..., 0].astype(np.float32)
            sea_l.append(lightness[sea].mean())
            sky_l.append(lightness[~sea].mean())
            blue_minus_red = frame[..., 0].astype(np.float32) - frame[..., 2]
            coolness.append(blue_minus_red[sea].mean())
            assert frame.std() > 5  # texture and noise, not flat colour
        assert np.mean(sea_l) < np.mean(sky_l) - 10, video.name  # the water is darker than the sky
        # the view moves (the horizon, the waves): compared without the sensor noise
        smooth = [cv2.GaussianBlur(f, (0, 0), 2).astype(np.float32) for f in read_frames(video)]
        assert all(np.abs(a - b).mean() > 0.5 for a, b in zip(smooth[:-1], smooth[1:], strict=False))
    assert np.mean(coolness) > 5  # and bluish on the whole (dusk water is nearly neutral)


def _all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_synthetic_is_deterministic(synthetic, tmp_path):
    again = synthetic_smd.generate_synthetic_smd(tmp_path / "again", **SMALL)
    assert _all_files(again) == _all_files(synthetic)
    other = synthetic_smd.generate_synthetic_smd(tmp_path / "other", **{**SMALL, "seed": 2})
    for (video, _), (other_video, _) in zip(synthetic_videos(synthetic), synthetic_videos(other), strict=True):
        assert not np.array_equal(read_frames(video)[0], read_frames(other_video)[0])
    # video k depends on (seed, k) only, not on how many are generated
    one = synthetic_smd.generate_synthetic_smd(tmp_path / "one", **{**SMALL, "num_videos": 1})
    (video, mat), *_ = synthetic_videos(synthetic)
    ((one_video, one_mat),) = synthetic_videos(one)
    assert video.read_bytes() == one_video.read_bytes() and np.array_equal(
        synthetic_lines(mat), synthetic_lines(one_mat)
    )


def test_synthetic_generation_is_atomic(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = synthetic_smd_write._render_frames

    def failing(*args, **kwargs):
        for item in real(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] > 3:
                raise RuntimeError("disk full")
            yield item

    monkeypatch.setattr(synthetic_smd_write, "_render_frames", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        synthetic_smd.generate_synthetic_smd(tmp_path / "data", **SMALL)
    assert list(tmp_path.iterdir()) == []  # no root, no staging folder
    monkeypatch.setattr(synthetic_smd_write, "_render_frames", real)
    root = synthetic_smd.generate_synthetic_smd(tmp_path / "data", **SMALL)
    stamp = (root / "dflow_synthetic.json").stat().st_mtime_ns

    def no_rendering(*args, **kwargs):
        raise AssertionError("rendered again")

    monkeypatch.setattr(synthetic_smd_write, "_write_video", no_rendering)
    assert synthetic_smd.generate_synthetic_smd(tmp_path / "data", **SMALL) == root  # cached
    assert (root / "dflow_synthetic.json").stat().st_mtime_ns == stamp
    with pytest.raises(AssertionError, match="rendered again"):  # other parameters: a new set
        synthetic_smd.generate_synthetic_smd(tmp_path / "data", **{**SMALL, "seed": 5})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("not a synthetic set")
    with pytest.raises(FileExistsError, match="refusing to replace"):
        synthetic_smd.generate_synthetic_smd(foreign, **SMALL)
    assert (foreign / "keep.txt").read_text() == "not a synthetic set"


def test_synthetic_replaces_an_outdated_version(tmp_path):
    root = synthetic_smd.generate_synthetic_smd(tmp_path / "data", **{**SMALL, "num_videos": 1})
    metadata = json.loads((root / "dflow_synthetic.json").read_text())
    (root / "dflow_synthetic.json").write_text(json.dumps({**metadata, "version": 0}))
    synthetic_smd.generate_synthetic_smd(root, **{**SMALL, "num_videos": 1})
    assert json.loads((root / "dflow_synthetic.json").read_text())["version"] == synthetic_smd.SYNTHETIC_SMD_VERSION
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


@pytest.mark.parametrize(
    "override, name",
    [
        ({"num_videos": 0}, "num_videos"),
        ({"num_videos": 2.5}, "num_videos"),
        ({"num_videos": 10**5}, "num_videos"),
        ({"frames_per_video": 0}, "frames_per_video"),
        ({"width": 8}, "width"),
        ({"height": True}, "height"),
        ({"seed": -1}, "seed"),
    ],
)
def test_synthetic_rejects_bad_arguments(tmp_path, override, name):
    with pytest.raises(ValueError, match=name):
        synthetic_smd.generate_synthetic_smd(tmp_path / "data", **{**SMALL, **override})
    assert not (tmp_path / "data").exists()


def test_datamodule_falls_back_to_the_synthetic_smd(tmp_path, caplog):
    dm = SegmentationDataModule(
        name="smd",
        root=None,
        clip_len=2,
        width=32,
        height=24,
        batch_size=2,
        synthetic=SMALL,
        cache_dir=str(tmp_path / "cache"),
        max_frames=5,
    )
    with caplog.at_level(logging.WARNING):
        dm.prepare_data()
    assert "SYNTHETIC smd" in caplog.text
    assert dm.data_root.name.startswith(f"synthetic_smd_v{synthetic_smd.SYNTHETIC_SMD_VERSION}_")
    assert SMDVideos.holds_data(dm.data_root)
    dm.setup("fit")
    clip, mask = next(iter(dm.train_dataloader()))
    assert clip.shape == (2, 2, 3, 24, 32) and mask.shape == (2, 1, 24, 32)
    assert len(dm.dataset("train")) == 5 - 1  # max_frames reached the data set
    assert [p.name for p in (tmp_path / "cache").iterdir()] == [dm.data_root.name]  # no staging folder left
