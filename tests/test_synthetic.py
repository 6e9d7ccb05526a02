"""The synthetic SPL generator: layout, determinism, plausible labels and images, atomic caching.

Where possible the checks use oracles independent of the renderer: HSV colour statistics of the
written PNGs, the pinhole geometry recomputed from the field of view, and the convexity that the
image of the (convex) carpet rectangle must have.
"""

from __future__ import annotations

import json
import math
import os

import cv2
import numpy as np
import pytest

from dflow.data import synthetic

SMALL = {"num_sequences": 3, "frames_per_sequence": 10, "width": 128, "height": 96, "seed": 3}


def _sequence_dirs(root):
    return sorted(p for p in root.iterdir() if p.is_dir())


def _read_label(path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def _labels(root) -> list[list[np.ndarray]]:
    """Per sequence, its label masks as bool (H, W) arrays in frame order."""
    return [[_read_label(p) > 0 for p in sorted((seq / "labels").glob("*.png"))] for seq in _sequence_dirs(root)]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return synthetic.generate_synthetic_spl(tmp_path_factory.mktemp("spl") / "data", **SMALL)


def test_layout_and_file_formats(dataset):
    assert sorted(p.name for p in dataset.iterdir()) == ["dflow_synthetic.json", "seq_000", "seq_001", "seq_002"]
    stems = [f"{i:06d}" for i in range(SMALL["frames_per_sequence"])]
    for seq in _sequence_dirs(dataset):
        assert sorted(p.name for p in seq.iterdir()) == ["frames", "labels"]
        assert sorted(p.stem for p in (seq / "frames").iterdir()) == stems
        assert sorted(p.stem for p in (seq / "labels").iterdir()) == stems
        for stem in stems:
            frame = cv2.imread(str(seq / "frames" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
            label = _read_label(seq / "labels" / f"{stem}.png")
            assert frame.dtype == np.uint8 and frame.shape == (SMALL["height"], SMALL["width"], 3)
            assert label.dtype == np.uint8 and label.shape == (SMALL["height"], SMALL["width"])
            assert set(np.unique(label).tolist()) <= {0, 255}
    assert not (dataset / "splits.yaml").exists()


def test_metadata(dataset):
    metadata = json.loads((dataset / "dflow_synthetic.json").read_text())
    assert metadata["version"] == synthetic.SYNTHETIC_VERSION
    assert metadata["params"] == SMALL
    assert [s["name"] for s in metadata["sequences"]] == ["seq_000", "seq_001", "seq_002"]
    assert all(s["num_frames"] == SMALL["frames_per_sequence"] for s in metadata["sequences"])
    assert metadata["camera"]["hfov_deg"] == pytest.approx(56.3)
    assert metadata["camera"]["vfov_deg"] == pytest.approx(43.7)
    # The recorded fractions agree with the label files.
    measured = [np.mean([m.mean() for m in seq]) for seq in _labels(dataset)]
    recorded = [s["target_fraction"] for s in metadata["sequences"]]
    assert recorded == pytest.approx(measured, abs=1e-3)


def _all_arrays(root) -> dict[str, np.ndarray]:
    return {
        str(p.relative_to(root)): cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(root.glob("seq_*/*/*.png"))
    }


def test_same_seed_same_bytes_other_seed_other_data(dataset, tmp_path):
    again = synthetic.generate_synthetic_spl(tmp_path / "again", **SMALL)
    first, second = _all_arrays(dataset), _all_arrays(again)
    assert first.keys() == second.keys()
    for name in first:
        assert (dataset / name).read_bytes() == (again / name).read_bytes(), name
    other = synthetic.generate_synthetic_spl(tmp_path / "other", **{**SMALL, "seed": SMALL["seed"] + 1})
    third = _all_arrays(other)
    assert third.keys() == first.keys()
    frames = [name for name in first if "/frames/" in name.replace(os.sep, "/")]
    assert all(not np.array_equal(first[name], third[name]) for name in frames)
    assert any(not np.array_equal(first[n], third[n]) for n in first if n not in frames)


def test_a_sequence_does_not_depend_on_how_many_are_generated(dataset, tmp_path):
    one = synthetic.generate_synthetic_spl(tmp_path / "one", **{**SMALL, "num_sequences": 1})
    for name, array in _all_arrays(one).items():
        assert np.array_equal(array, cv2.imread(str(dataset / name), cv2.IMREAD_UNCHANGED)), name


def test_labels_are_plausible(dataset):
    labels = _labels(dataset)
    fractions = np.array([[m.mean() for m in seq] for seq in labels])
    assert 0.2 < fractions.mean() < 0.8
    for seq in fractions:
        assert not np.all(seq == 1.0) and not np.all(seq == 0.0)
        assert np.ptp(seq) > 0.0  # the view changes over a sequence


def test_labels_are_images_of_a_convex_carpet(dataset):
    # The carpet is a convex polygon on a plane, and so is its perspective image clipped by the image.
    for seq in _labels(dataset):
        for mask in seq:
            if mask.sum() < 50 or mask.all():
                continue
            contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            assert len(contours) == 1
            hull_area = cv2.contourArea(cv2.convexHull(contours[0]))
            assert cv2.contourArea(contours[0]) >= 0.97 * hull_area


def test_the_field_is_green(dataset):
    inside, outside = [], []
    for seq in _sequence_dirs(dataset):
        for frame_path in sorted((seq / "frames").glob("*.png")):
            hsv = cv2.cvtColor(cv2.imread(str(frame_path)), cv2.COLOR_BGR2HSV)
            label = _read_label(seq / "labels" / frame_path.name) > 0
            green = (hsv[..., 0] >= 35) & (hsv[..., 0] <= 85) & (hsv[..., 1] >= 50)
            if label.any():
                inside.append(green[label].mean())
            if (~label).any():
                outside.append(green[~label].mean())
    assert np.mean(inside) > 0.7
    assert np.mean(inside) > np.mean(outside) + 0.4


def test_frames_are_not_trivial(dataset):
    # Sensor noise, texture and lighting: no flat images, and frames change from one to the next.
    for seq in _sequence_dirs(dataset):
        frames = [cv2.imread(str(p)).astype(np.float32) for p in sorted((seq / "frames").glob("*.png"))]
        assert all(frame.std() > 5 for frame in frames)
        assert all(np.abs(a - b).mean() > 0.5 for a, b in zip(frames[:-1], frames[1:], strict=True))


def test_temporal_coherence(dataset):
    consecutive, first_last = [], []
    for seq in _labels(dataset):
        consecutive += [_iou(a, b) for a, b in zip(seq[:-1], seq[1:], strict=True)]
        first_last.append(_iou(seq[0], seq[-1]))
    assert np.mean(consecutive) > 0.8
    assert np.mean(first_last) < np.mean(consecutive)


def _thumbnail(path) -> np.ndarray:
    """A 16 x 12 grey thumbnail normalised to mean 1: the view's layout without noise and exposure."""
    grey = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2GRAY).astype(np.float32)
    small = cv2.resize(grey, (16, 12), interpolation=cv2.INTER_AREA)
    return small / max(float(small.mean()), 1.0)


def test_frames_change_smoothly(dataset):
    # The head turns and the robot walks: neighbours look alike, the ends of a sequence less so.
    consecutive, first_last = [], []
    for seq in _sequence_dirs(dataset):
        thumbs = [_thumbnail(p) for p in sorted((seq / "frames").glob("*.png"))]
        consecutive.append(np.mean([np.abs(a - b).mean() for a, b in zip(thumbs[:-1], thumbs[1:], strict=True)]))
        first_last.append(np.abs(thumbs[0] - thumbs[-1]).mean())
    assert np.mean(consecutive) < 0.6 * np.mean(first_last)


def test_label_geometry_matches_the_pinhole_oracle():
    # Camera 0.5 m above the field centre looking along +x: the carpet edge at x = 5.2 m must appear
    # in the centre column at row cy + fy * tan(atan(0.5 / 5.2)), fy from the 43.7 deg vertical FOV.
    width, height = 320, 240
    camera = synthetic._pinhole_camera(width, height)
    position = np.array([0.0, 0.0, 0.5])
    level = synthetic._carpet_mask(position, synthetic._world_rays(camera, synthetic._camera_rotation(0.0, 0.0, 0.0)))
    fy = (height / 2) / math.tan(math.radians(43.7) / 2)
    expected_row = height / 2 + fy * (0.5 / 5.2)
    column = level[:, width // 2]
    first_row = int(np.argmax(column))
    assert abs(first_row + 0.5 - expected_row) <= 1.0
    assert column[first_row:].all() and not column[:first_row].any()
    # Horizontal: at the bottom row, rays at +-28.15 deg hit the ground well inside the carpet.
    assert level[-1].all()
    # Looking 30 deg down, every ray lands within 3.5 m: the whole image is carpet.
    down = synthetic._world_rays(camera, synthetic._camera_rotation(0.0, math.radians(30), 0.0))
    assert synthetic._carpet_mask(position, down).all()
    # Looking out over the side line from its edge, straight ahead is all background.
    edge = np.array([0.0, 3.69, 0.5])
    outward = synthetic._world_rays(camera, synthetic._camera_rotation(math.pi / 2, math.radians(5), 0.0))
    assert not synthetic._carpet_mask(edge, outward)[: height // 2].any()


def test_second_call_returns_the_cache_without_rendering(dataset, monkeypatch):
    metadata = dataset / "dflow_synthetic.json"
    frame = dataset / "seq_000" / "frames" / "000000.png"
    before = (metadata.stat().st_mtime_ns, frame.stat().st_mtime_ns)

    def must_not_render(*args, **kwargs):
        raise AssertionError("a matching data set was rendered again")

    monkeypatch.setattr(synthetic, "_render_sequence", must_not_render)
    assert synthetic.generate_synthetic_spl(dataset, **SMALL) == dataset
    assert (metadata.stat().st_mtime_ns, frame.stat().st_mtime_ns) == before


@pytest.mark.parametrize("failing", ["_render_frame", "_write_png"])
def test_a_failure_leaves_nothing_behind(tmp_path, monkeypatch, failing):
    original = getattr(synthetic, failing)
    calls = []

    def fail_later(*args, **kwargs):
        calls.append(1)
        if len(calls) > 3:
            raise RuntimeError("injected failure")
        return original(*args, **kwargs)

    monkeypatch.setattr(synthetic, failing, fail_later)
    with pytest.raises(RuntimeError, match="injected failure"):
        synthetic.generate_synthetic_spl(tmp_path / "data", **SMALL)
    assert len(calls) > 3
    assert list(tmp_path.iterdir()) == []


def test_an_outdated_data_set_is_replaced(tmp_path):
    small = {**SMALL, "num_sequences": 1, "frames_per_sequence": 2}
    root = synthetic.generate_synthetic_spl(tmp_path / "data", **small)
    metadata = json.loads((root / "dflow_synthetic.json").read_text())
    metadata["version"] = synthetic.SYNTHETIC_VERSION - 1
    (root / "dflow_synthetic.json").write_text(json.dumps(metadata))
    (root / "stale.txt").write_text("left by an older version")
    assert synthetic.generate_synthetic_spl(root, **small) == root
    assert json.loads((root / "dflow_synthetic.json").read_text())["version"] == synthetic.SYNTHETIC_VERSION
    assert not (root / "stale.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_a_foreign_folder_is_not_replaced(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    (root / "mine.txt").write_text("not a synthetic data set")
    with pytest.raises(FileExistsError):
        synthetic.generate_synthetic_spl(root, **SMALL)
    assert sorted(p.name for p in root.iterdir()) == ["mine.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


@pytest.mark.parametrize(
    ("argument", "value"),
    [
        ("num_sequences", 0),
        ("num_sequences", True),
        ("frames_per_sequence", -2),
        ("frames_per_sequence", 2.0),
        ("width", 15),
        ("height", 8),
        ("width", "320"),
        ("seed", -1),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(tmp_path, argument, value):
    with pytest.raises(ValueError, match=rf"{argument}.*{value!r}".replace("(", r"\(").replace(")", r"\)")):
        synthetic.generate_synthetic_spl(tmp_path / "data", **{**SMALL, argument: value})
    assert list(tmp_path.iterdir()) == []


def test_minimum_sizes_work(tmp_path):
    root = synthetic.generate_synthetic_spl(
        tmp_path / "tiny", num_sequences=1, frames_per_sequence=1, width=17, height=16
    )
    frame = cv2.imread(str(root / "seq_000" / "frames" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert frame.shape == (16, 17, 3)
