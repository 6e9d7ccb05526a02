"""The synthetic SPL's weak labels, drawn the way a person labels video with a polygon tool.

Oracles: scipy's Euclidean distance transform for boundary distances (the generator uses OpenCV's),
scikit-learn's F1 score for Dice, and shapes whose outline is known by hand.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy import ndimage
from sklearn.metrics import f1_score

from dflow.data.synthetic import spl as synthetic
from dflow.data.synthetic.spl.annotator import ANNOTATOR, _Labeller

W, H = 320, 240
SMALL = {"scale": 0.05, "width": 160, "height": 120, "seed": 5}


def _outline(mask: np.ndarray) -> np.ndarray:
    return mask & ~ndimage.binary_erosion(mask, np.ones((3, 3), bool), border_value=1)


def _boundary_px(mask: np.ndarray, truth: np.ndarray) -> tuple[float, int]:
    a, b = _outline(mask), _outline(truth)
    to_b, to_a = ndimage.distance_transform_edt(~b), ndimage.distance_transform_edt(~a)
    return float(to_b[a].sum() + to_a[b].sum()), int(a.sum() + b.sum())


def _quad(shift_x: float = 0.0) -> np.ndarray:
    """A field seen in perspective: a trapezoid, (H, W) bool."""
    corners = np.array([[60, 90], [250, 90], [300, 200], [20, 200]], float) + [shift_x, 0]
    mask = np.zeros((H, W), np.uint8)
    cv2.fillPoly(mask, [np.round(corners).astype(np.int32)], 1)
    return mask.astype(bool)


def _runs(labels: list[np.ndarray]) -> list[int]:
    """Lengths of the runs of identical consecutive labels."""
    runs = [1]
    for before, after in zip(labels[:-1], labels[1:], strict=True):
        if np.array_equal(before, after):
            runs[-1] += 1
        else:
            runs.append(1)
    return runs


def test_a_still_field_is_redrawn_every_fifth_frame_within_a_few_pixels():
    labeller = _Labeller(np.random.default_rng(0), H, W)
    carpet = _quad()
    labels = [labeller.label(carpet) for _ in range(20)]
    assert _runs(labels) == [ANNOTATOR.keyframe_every] * 4  # drawn on frames 0, 5, 10, 15, carried between
    for drawn in labels[:: ANNOTATOR.keyframe_every]:
        distance, count = _boundary_px(drawn, carpet)
        assert 0.3 < distance / count < 3.0  # clicks land a pixel or two off, never on the exact outline
        assert 0.9 < f1_score(carpet.ravel(), drawn.ravel()) < 0.999


def test_a_panning_camera_makes_the_carried_polygon_lag_until_it_is_redrawn():
    labeller = _Labeller(np.random.default_rng(1), H, W)
    carpets = [_quad(shift_x=-3.0 * t) for t in range(30)]  # the head pans: the field slides 3 px a frame
    labels = [labeller.label(c) for c in carpets]
    runs = _runs(labels)
    assert max(runs) <= ANNOTATOR.keyframe_every and min(runs) >= 2
    # within a run the label stays put while the field moves on: the error grows with the lag
    start = 0
    for run in runs:
        lag_errors = [np.count_nonzero(labels[start + k] != carpets[start + k]) for k in range(run)]
        assert lag_errors[-1] > lag_errors[0] if run > 2 else True
        assert all(e <= ANNOTATOR.redraw_fraction * H * W for e in lag_errors[1:])  # redrawn once visibly off
        start += run


def test_vertices_on_the_image_edge_stay_on_it():
    carpet = np.zeros((H, W), bool)
    carpet[120:] = True  # the field fills the lower half: its outline runs along three image edges
    for seed in range(5):
        weak = _Labeller(np.random.default_rng(seed), H, W).label(carpet)
        assert weak[130:].all()  # no strip left unlabelled along the left, right or bottom edge
        assert not weak[:110].any()  # the top edge is jittered by a few pixels only
        top = [int(np.argmax(col)) for col in weak.T]
        assert max(top) - min(top) <= 12


def test_objects_on_the_field_are_labelled_field():
    carpet = _quad()
    exact = carpet.copy()
    exact[150:190, 140:160] = False  # a robot standing on the field
    weak = _Labeller(np.random.default_rng(2), H, W).label(carpet)
    assert weak[150:190, 140:160].all()
    assert f1_score(exact.ravel(), weak.ravel()) < f1_score(carpet.ravel(), weak.ravel())


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return synthetic.generate_synthetic_spl(tmp_path_factory.mktemp("annotated") / "data", **SMALL)


def _masks(root, name: str, folder: str) -> list[np.ndarray]:
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0 for p in sorted((root / name / folder).glob("*.png"))]


def test_the_written_weak_labels_and_their_reported_distance_from_the_truth(dataset):
    metadata = json.loads((dataset / "dflow_synthetic.json").read_text())
    records = {s["name"]: s for s in metadata["sequences"]}
    splits = {}
    for line in (dataset / "splits.yaml").read_text().splitlines():
        split, names = line.split(": ")
        splits[split] = names.strip("[]").split(", ")
    carried, objects, objects_in = 0, 0, 0
    for split, names in splits.items():
        weak_all, exact_all, distance, count = [], [], 0.0, 0
        for name in names:
            weak, carpet, exact = (_masks(dataset, name, f) for f in ("labels", "carpet", "exact"))
            runs = _runs(weak)
            assert records[name]["labelled_keyframes"] == len(runs)
            assert max(runs) <= ANNOTATOR.keyframe_every
            carried += sum(run - 1 for run in runs)
            for w, c, e in zip(weak, carpet, exact, strict=True):
                objects, objects_in = objects + (c & ~e).sum(), objects_in + (c & ~e & w).sum()
                d, n = _boundary_px(w, c)
                distance, count = distance + d, count + n
            weak_all += [w.ravel() for w in weak]
            exact_all += [e.ravel() for e in exact]
        reported = metadata["label_agreement"][split]
        dice = f1_score(np.concatenate(exact_all), np.concatenate(weak_all))
        assert reported["dice_weak_vs_exact"] == pytest.approx(dice, abs=1e-4)
        assert reported["boundary_px"] == pytest.approx(distance / count, abs=2e-3)
        assert 0.8 < dice < 0.995  # weak, but a label of the field
        assert 0.2 < reported["boundary_px"] < 6.0
    assert carried > 0  # some labels were carried to frames they were not drawn on
    assert objects > 0 and objects_in > 0.8 * objects  # what stands on the field is labelled field
