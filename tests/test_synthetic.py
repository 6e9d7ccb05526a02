"""The synthetic SPL generator: the paper's table, layout, both labels, lighting and motion, caching.

Where possible the checks use oracles independent of the renderer: OpenCV statistics of the
written PNGs, the pinhole geometry recomputed from the field of view, the convexity that the image
of the (convex) carpet rectangle must have, and the same frame re-rendered without its objects.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re

import cv2
import numpy as np
import pytest

from dflow.data.datamodule import SegmentationDataModule
from dflow.data.synthetic import spl as synthetic
from dflow.data.synthetic.spl import camera as spl_camera
from dflow.data.synthetic.spl import generate as spl_generate
from dflow.data.synthetic.spl import light as spl_light
from dflow.data.synthetic.spl import render as spl_render
from dflow.data.synthetic.spl import scene as spl_scene
from dflow.data.synthetic.spl import sensor as spl_sensor
from dflow.data.synthetic.spl import venue as spl_venue
from dflow.errors import DataError

SMALL = {"scale": 0.05, "width": 64, "height": 48, "seed": 3}
TABLE_COUNTS = [19, 19, 19, 5, 6, 19, 7, 259, 199, 121, 271, 113, 68, 119, 298, 251, 210, 181, 213, 188]


def _rows(predicate) -> list[int]:
    return [i for i, spec in enumerate(synthetic.DATASET_TABLE) if predicate(spec)]


def _read(path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def _masks(root, index: int, folder: str) -> list[np.ndarray]:
    """The masks of sequence `index` in `folder` (labels, carpet or exact) as bool (H, W) arrays, in frame order."""
    seq = root / synthetic.SEQUENCE_NAMES[index]
    return [_read(p) > 0 for p in sorted((seq / folder).glob("*.png"))]


def _greys(root, index: int) -> list[np.ndarray]:
    seq = root / synthetic.SEQUENCE_NAMES[index]
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).astype(np.float32) for p in sorted((seq / "frames").glob("*.png"))]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return synthetic.generate_synthetic_spl(tmp_path_factory.mktemp("spl") / "data", **SMALL)


def test_the_table_mirrors_the_paper():
    table = synthetic.DATASET_TABLE
    assert [spec.frames for spec in table] == TABLE_COUNTS
    assert sum(spec.frames for spec in table) == 2585
    assert table[0] == synthetic.SequenceSpec(19, "Indoor(Germany)", "Constant(low)", "Static", "Multi-testing")
    assert table[6] == synthetic.SequenceSpec(7, "Indoor(Germany)", "Constant(low)", "Dynamic", "Game")
    assert table[14] == synthetic.SequenceSpec(298, "Indoor(Sydney)", "Constant(low)", "Dynamic", "Multi-testing")
    assert table[15] == synthetic.SequenceSpec(251, "Outdoor(Sydney)", "Morning(uneven)", "Static", "Single-testing")
    assert table[19] == synthetic.SequenceSpec(188, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Multi-testing")
    assert [i for i, s in enumerate(table) if s.lighting == "Night"] == [8, 12, 13]
    assert [i for i, s in enumerate(table) if s.lighting == "Extremely uneven"] == [16, 17, 18, 19]
    names = synthetic.SEQUENCE_NAMES
    assert names[0] == "seq_00_indoor_germany_low_static"
    assert names[8] == "seq_08_outdoor_sydney_night_static"
    assert len(set(names)) == 20 and sorted(names) == list(names)
    for i, (name, spec) in enumerate(zip(names, table, strict=True)):
        assert re.fullmatch(rf"seq_{i:02d}_[a-z]+_[a-z]+_[a-z]+_{spec.motion.lower()}", name)


@pytest.mark.parametrize("scale", [0.01, 0.05, 0.25, 0.5, 2.0])
def test_frame_counts_follow_the_scale(scale):
    expected = tuple(max(min(8, count), round(count * scale)) for count in TABLE_COUNTS)
    assert synthetic.sequence_frame_counts(scale) == expected
    # scaled down, the table's shortest sequence (5 frames) keeps its own count, never more
    assert min(expected) == (5 if scale < 1 else round(5 * scale))


def test_scale_one_gives_the_table_counts():
    counts = synthetic.sequence_frame_counts(1.0)
    assert synthetic.sequence_frame_counts(1) == counts
    assert counts == tuple(TABLE_COUNTS)
    assert sum(counts) == 2585


def test_layout_and_file_formats(dataset):
    assert sorted(p.name for p in dataset.iterdir()) == sorted(
        [*synthetic.SEQUENCE_NAMES, "dflow_synthetic.json", "splits.yaml"]
    )
    for name, count in zip(synthetic.SEQUENCE_NAMES, synthetic.sequence_frame_counts(SMALL["scale"]), strict=True):
        seq = dataset / name
        stems = [f"{i:06d}" for i in range(count)]
        assert sorted(p.name for p in seq.iterdir()) == ["carpet", "exact", "frames", "labels"]
        for folder in ("frames", "labels", "carpet", "exact"):
            assert sorted(p.stem for p in (seq / folder).iterdir()) == stems, (name, folder)
        for stem in stems:
            frame = _read(seq / "frames" / f"{stem}.png")
            assert frame.dtype == np.uint8 and frame.shape == (SMALL["height"], SMALL["width"], 3)
            for folder in ("labels", "carpet", "exact"):
                mask = _read(seq / folder / f"{stem}.png")
                assert mask.dtype == np.uint8 and mask.shape == (SMALL["height"], SMALL["width"])
                assert set(np.unique(mask).tolist()) <= {0, 255}


def test_metadata(dataset):
    metadata = json.loads((dataset / "dflow_synthetic.json").read_text())
    assert metadata["version"] == synthetic.SYNTHETIC_VERSION
    assert metadata["params"] == SMALL
    sequences = metadata["sequences"]
    assert [s["name"] for s in sequences] == list(synthetic.SEQUENCE_NAMES)
    assert [s["num_frames"] for s in sequences] == list(synthetic.sequence_frame_counts(SMALL["scale"]))
    assert metadata["num_frames"] == sum(s["num_frames"] for s in sequences)
    for record, spec in zip(sequences, synthetic.DATASET_TABLE, strict=True):
        assert record["table_row"] == {
            "frames": spec.frames,
            "location": spec.location,
            "lighting": spec.lighting,
            "motion": spec.motion,
            "recording": spec.recording,
        }
        expected_robots = {"Single-testing": (0, 0), "Multi-testing": (2, 5), "Game": (9, 9)}[spec.recording]
        assert expected_robots[0] <= record["num_robots"] <= expected_robots[1]
    assert metadata["camera"]["hfov_deg"] == pytest.approx(56.3)
    assert metadata["camera"]["vfov_deg"] == pytest.approx(43.7)
    # The recorded fractions agree with the label files.
    for folder, key in (("labels", "target_fraction"), ("carpet", "carpet_fraction"), ("exact", "exact_fraction")):
        measured = [np.mean([m.mean() for m in _masks(dataset, i, folder)]) for i in range(20)]
        assert [s[key] for s in sequences] == pytest.approx(measured, abs=1e-3)
        if key != "carpet_fraction":
            assert metadata[f"mean_{key}"] == pytest.approx(np.mean(measured), abs=1e-3)


def test_exact_is_the_carpet_label_minus_objects(dataset):
    strict_frames, equal_frames = 0, 0
    for i in range(20):
        for weak, exact in zip(_masks(dataset, i, "carpet"), _masks(dataset, i, "exact"), strict=True):
            assert not (exact & ~weak).any()  # a subset
            strict_frames += bool((weak & ~exact).any())
            equal_frames += bool(np.array_equal(weak, exact))
    # Both kinds of frame are common: objects on the carpet in view, and none.
    assert strict_frames > 20 and equal_frames > 20


def _without_objects(scene):
    frames = len(scene.camera_position_m)
    return dataclasses.replace(scene, boxes=[], box_corners_m=np.zeros((frames, 0, 8, 3)), ball=None)


def test_exact_label_oracle_the_frame_rendered_without_objects():
    # Objects (robots, people, ball, goals, nets) are exactly what changes a pixel's appearance
    # when they are removed, so weak minus exact must be the carpet pixels that change; without
    # objects (shadows are kept: they are drawn on the carpet) the two labels coincide.
    camera = spl_camera._pinhole_camera(80, 60)
    strict = 0
    for index in (0, 6, 10, 18):  # multi-testing and game sequences
        scene = spl_scene._sample_scene(SMALL["seed"], index, 8)
        bare = _without_objects(scene)
        for frame in range(8):
            radiance, weak, exact = spl_render._render_radiance(scene, frame, camera)
            bare_radiance, bare_weak, bare_exact = spl_render._render_radiance(bare, frame, camera)
            assert np.array_equal(bare_weak, weak) and np.array_equal(bare_exact, bare_weak)
            changed = np.any(radiance != bare_radiance, axis=-1)
            assert np.array_equal(weak & ~exact, weak & changed)
            strict += bool((weak & ~exact).any())
    assert strict > 0


def test_a_robot_in_front_of_the_camera_is_cut_out_of_the_exact_label_only():
    scene = spl_scene._sample_scene(SMALL["seed"], 0, 8)
    forward = scene.camera_rotation[0][:2, 2] / np.linalg.norm(scene.camera_rotation[0][:2, 2])
    centre = np.tile(scene.camera_position_m[0, :2] + 1.0 * forward, (8, 1))
    robot = dataclasses.replace(scene.boxes[0], centre_xy_m=centre)
    assert robot.kind == "robot"
    alone = dataclasses.replace(scene, boxes=[robot], box_corners_m=robot.corners_m()[:, None], ball=None)
    _, weak, exact = spl_render._render_radiance(alone, 0, spl_camera._pinhole_camera(64, 48))
    hole = weak & ~exact
    assert 0.02 < hole.mean() < 0.5
    count, _ = cv2.connectedComponents(hole.astype(np.uint8))
    assert count == 2  # one blob: the robot


def _fixed_view(scene, position_m: np.ndarray, yaw_rad: float, pitch_rad: float):
    """The scene seen from one camera pose in every frame, without objects or their shadows."""
    frames = len(scene.camera_position_m)
    rotation = spl_camera._camera_rotation(yaw_rad, pitch_rad, 0.0)
    return dataclasses.replace(
        _without_objects(scene),
        camera_position_m=np.tile(position_m, (frames, 1)),
        camera_rotation=np.tile(rotation, (frames, 1, 1)),
        shadow_centre_xy_m=np.zeros((frames, 0, 2)),
        shadow_radius_m=np.zeros(0),
        shadow_strength=np.zeros(0),
        shadow_corners_m=np.zeros((frames, 0, 4, 3)),
    )


def _ground_points(camera, position_m: np.ndarray, rotation: np.ndarray):
    """Ground x, y (H, W) of every pixel's ray, and whether the ray descends at all."""
    ray_x, ray_y, ray_z = spl_camera._world_rays(camera, rotation)
    t = -position_m[2] / np.minimum(ray_z, -1e-6)
    return position_m[0] + t * ray_x, position_m[1] + t * ray_y, ray_z < 0


def test_mowing_stripes_are_bands_across_the_length_that_flip_with_the_view():
    scene = spl_scene._sample_scene(SMALL["seed"], 7, 8)  # constant light
    camera = spl_camera._pinhole_camera(160, 120)
    contrast = {}
    for name, position, yaw in (("along +x", (-4.0, 0.0, 0.5), 0.0), ("along -x", (0.4, 0.0, 0.5), math.pi)):
        position = np.array(position)
        view = _fixed_view(scene, position, yaw, math.radians(15))
        radiance, _, _ = spl_render._render_radiance(view, 0, camera)
        luma = radiance @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        ground_x, ground_y, down = _ground_points(camera, position, view.camera_rotation[0])
        # Line-free turf between the penalty area and the centre circle.
        region = down & (ground_x > -2.7) & (ground_x < -0.9) & (np.abs(ground_y) < 1.5)
        band = np.cos(ground_x * np.pi / scene.venue.stripe_width_m)
        contrast[name] = luma[region & (band > 0.7)].mean() / luma[region & (band < -0.7)].mean() - 1
    assert contrast["along +x"] > 0.05
    assert contrast["along -x"] < -0.02


def test_glare_is_white_light_peaking_where_the_ground_mirrors_a_lamp():
    scene = spl_scene._sample_scene(SMALL["seed"], 8, 8)  # night
    camera = spl_camera._pinhole_camera(160, 120)
    position, lamp = np.array([-2.0, 0.0, 0.5]), np.array([8.0, 0.0, 2.0])
    # The mirror point is where the ground sees camera and lamp under equal angles.
    distance = (lamp[0] - position[0]) * position[2] / (position[2] + lamp[2])
    view = _fixed_view(scene, position, 0.0, math.atan2(position[2], distance))
    lit = dataclasses.replace(
        view.light, lamp_position_m=lamp[None], lamp_glare=np.ones(1), sun_direction=None, sheen=0.0
    )
    unlit = dataclasses.replace(lit, lamp_glare=np.zeros(1))
    with_glare, weak, exact = spl_render._render_radiance(dataclasses.replace(view, light=lit), 0, camera)
    without, weak_without, exact_without = spl_render._render_radiance(
        dataclasses.replace(view, light=unlit), 0, camera
    )
    assert np.array_equal(weak, weak_without) and np.array_equal(exact, exact_without)
    added = with_glare - without
    assert added.min() >= -1e-6 and np.allclose(added, added[..., :1], atol=1e-5)  # white, never darkening
    row, col = np.unravel_index(np.argmax(added[..., 0]), added.shape[:2])
    assert abs(row + 0.5 - 60) <= 2 and abs(col + 0.5 - 80) <= 2
    assert added.max() > 0.8 and np.median(added) < 0.1 * added.max()


def test_auto_exposure_adapts_slowly_and_partly_to_the_view():
    sensor = spl_sensor._Sensor(np.random.default_rng(0), 8, 8)
    dark, bright = np.full((8, 8, 3), 0.1, np.float32), np.full((8, 8, 3), 0.8, np.float32)
    gains = [sensor._auto_exposure(dark) for _ in range(10)] + [sensor._auto_exposure(bright) for _ in range(20)]
    # The view brightens at frame 10: the gain falls over several frames, not at once.
    assert gains[9] > gains[10] > gains[11] > gains[13] > gains[-1]
    assert gains[10] > 1.5 * gains[-1]
    assert gains[-2] == pytest.approx(gains[-1], rel=0.01)
    # Settled, it compensates only partly: the dark view stays darker.
    assert 0.1 * gains[9] < 0.8 * gains[-1]
    assert gains[9] > gains[-1]


def test_white_balance_wanders_slowly():
    exposure = spl_light._plan_exposure(np.random.default_rng(1), synthetic.DATASET_TABLE[7], 200, np.zeros(200))
    temperature = np.log(exposure.white_balance_rgb[:, 0] / exposure.white_balance_rgb[:, 2])
    assert np.ptp(temperature) > 0.03
    assert np.abs(np.diff(temperature)).max() < 0.25 * np.ptp(temperature)


def test_motion_blur_smears_along_the_image_motion():
    image = np.zeros((31, 31, 3), np.float32)
    image[15, 15] = 1.0
    horizontal = spl_sensor._motion_blur(image, (8.0, 0.0))[..., 0]
    assert horizontal.sum() == pytest.approx(1.0, abs=1e-4)
    rows, cols = np.nonzero(horizontal > 1e-4)
    assert set(rows.tolist()) == {15} and np.ptp(cols) >= 7
    rows, cols = np.nonzero(spl_sensor._motion_blur(image, (5.0, 5.0))[..., 0] > 1e-3)
    assert np.corrcoef(rows, cols)[0, 1] > 0.9
    assert spl_sensor._motion_blur(image, (0.3, 0.2)) is image
    # A head panning at 0.05 rad per frame moves the view about tan(0.05) sideways per frame.
    yaw = 0.05 * np.arange(10)
    motion = spl_camera._image_motion(np.stack([spl_camera._camera_rotation(y, 0.2, 0.0) for y in yaw]))
    assert np.abs(motion[:, 0]) == pytest.approx(math.tan(0.05), rel=0.1)
    assert np.all(np.abs(motion[:, 1]) < 0.2 * np.abs(motion[:, 0]))


def _carpet_spread(grey: np.ndarray, exact: np.ndarray) -> float | None:
    """Robust spread of the carpet's brightness: (90th - 10th percentile) / median over the exact label."""
    if exact.sum() < 50:
        return None
    low, median, high = np.percentile(grey[exact], [10, 50, 90])
    return (high - low) / max(median, 1.0)


def test_lighting_rows_differ(dataset):
    night = _rows(lambda s: s.lighting == "Night")
    high = _rows(lambda s: s.lighting == "Constant(high)")
    low = _rows(lambda s: s.lighting == "Constant(low)")
    brightness = {i: np.mean([grey.mean() for grey in _greys(dataset, i)]) for i in range(20)}
    assert max(brightness[i] for i in night) < min(brightness[i] for i in high)
    assert np.mean([brightness[i] for i in night]) < 0.75 * np.mean([brightness[i] for i in high])
    assert np.mean([brightness[i] for i in low]) < np.mean([brightness[i] for i in high])

    def spread(rows: list[int]) -> float:
        values = [
            _carpet_spread(grey, exact)
            for i in rows
            for grey, exact in zip(_greys(dataset, i), _masks(dataset, i, "exact"), strict=True)
        ]
        return float(np.mean([v for v in values if v is not None]))

    constant = spread(_rows(lambda s: s.lighting.startswith("Constant")))
    assert spread(_rows(lambda s: s.lighting == "Extremely uneven")) > 1.5 * constant
    assert spread(night) > constant


def test_static_sequences_move_the_camera_less_than_dynamic_ones(dataset):
    def label_change(rows: list[int]) -> float:
        changes = []
        for i in rows:
            masks = _masks(dataset, i, "carpet")
            changes += [np.mean(a != b) for a, b in zip(masks[:-1], masks[1:], strict=True)]
        return float(np.mean(changes))

    static, dynamic = _rows(lambda s: s.motion == "Static"), _rows(lambda s: s.motion == "Dynamic")
    assert label_change(static) < 0.5 * label_change(dynamic)
    # Also in the scene itself: a standing robot's camera hardly translates.
    for i in static:
        positions = spl_scene._sample_scene(SMALL["seed"], i, 8).camera_position_m
        assert np.ptp(positions[:, :2], axis=0).max() < 1e-9
        assert np.ptp(positions[:, 2]) < 0.005


def _all_arrays(root) -> dict[str, np.ndarray]:
    return {str(p.relative_to(root)): _read(p) for p in sorted(root.glob("seq_*/*/*.png"))}


def test_same_seed_same_bytes_other_seed_other_data(dataset, tmp_path):
    again = synthetic.generate_synthetic_spl(tmp_path / "again", **SMALL)
    first = _all_arrays(dataset)
    assert first.keys() == _all_arrays(again).keys()
    for name in first:
        assert (dataset / name).read_bytes() == (again / name).read_bytes(), name
    # Another seed: rendered for a few sequences only, through the same private path.
    params = {**SMALL, "seed": SMALL["seed"] + 1}
    camera = spl_camera._pinhole_camera(SMALL["width"], SMALL["height"])
    (tmp_path / "other").mkdir()
    spl_generate._render_all(params, camera, tmp_path / "other", [0, 8, 16])
    third = _all_arrays(tmp_path / "other")
    assert third and third.keys() <= first.keys()
    frames = [name for name in third if "/frames/" in name.replace(os.sep, "/")]
    assert all(not np.array_equal(first[name], third[name]) for name in frames)
    assert any(not np.array_equal(first[n], third[n]) for n in third if n not in frames)


def test_a_sequence_depends_only_on_seed_and_index(dataset, tmp_path):
    camera = spl_camera._pinhole_camera(SMALL["width"], SMALL["height"])
    spl_venue._venue.cache_clear()  # the venue is rebuilt from its own stream, not reused
    descriptions = spl_generate._render_all(SMALL, camera, tmp_path, [15, 6])
    assert [d["name"] for d in descriptions] == [synthetic.SEQUENCE_NAMES[15], synthetic.SEQUENCE_NAMES[6]]
    arrays = _all_arrays(tmp_path)
    assert len(arrays) == 4 * (13 + 7)  # row 6 has 7 frames in the table, so it keeps 7
    for name, array in arrays.items():
        assert np.array_equal(array, _read(dataset / name)), name


def test_labels_are_plausible(dataset):
    fractions = [np.array([m.mean() for m in _masks(dataset, i, "carpet")]) for i in range(20)]
    assert 0.2 < np.mean(np.concatenate(fractions)) < 0.8
    for seq in fractions:
        assert not np.all(seq == 1.0) and not np.all(seq == 0.0)
    dynamic = _rows(lambda s: s.motion == "Dynamic")
    assert all(np.ptp(fractions[i]) > 0.0 for i in dynamic)  # the view changes over a sequence


def _is_one_run(line: np.ndarray) -> bool:
    """Whether the True entries of a 1-D bool array are contiguous (or absent)."""
    return np.count_nonzero(np.diff(line.astype(np.int8)) != 0) <= 2 - int(line[0]) - int(line[-1])


def test_labels_are_images_of_a_convex_carpet(dataset):
    # The carpet is a convex polygon on a plane, and so is its perspective image clipped by the
    # image: every row and column of the carpet label meets it in one run, whatever the resolution,
    # and the outline stays within a staircase of its convex hull.
    for i in range(20):
        for mask in _masks(dataset, i, "carpet"):
            assert all(_is_one_run(row) for row in mask) and all(_is_one_run(col) for col in mask.T)
            if mask.sum() < 50 or mask.all():
                continue
            contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            assert len(contours) == 1
            hull = cv2.convexHull(contours[0])
            assert cv2.contourArea(hull) - cv2.contourArea(contours[0]) <= 0.5 * cv2.arcLength(hull, True)


def test_the_field_is_green(dataset):
    inside, outside = [], []
    for name in synthetic.SEQUENCE_NAMES:
        seq = dataset / name
        for frame_path in sorted((seq / "frames").glob("*.png")):
            hsv = cv2.cvtColor(cv2.imread(str(frame_path)), cv2.COLOR_BGR2HSV)
            field = _read(seq / "exact" / frame_path.name) > 0
            background = _read(seq / "carpet" / frame_path.name) == 0
            green = (hsv[..., 0] >= 30) & (hsv[..., 0] <= 90) & (hsv[..., 1] >= 40)
            if field.any():
                inside.append(green[field].mean())
            if background.any():
                outside.append(green[background].mean())
    assert np.mean(inside) > 0.7
    assert np.mean(inside) > np.mean(outside) + 0.4


def test_frames_are_not_trivial(dataset):
    # Sensor noise, texture and lighting: no flat images, and frames change from one to the next.
    for i in range(20):
        frames = _greys(dataset, i)
        assert all(frame.std() > 5 for frame in frames)
        assert all(np.abs(a - b).mean() > 0.5 for a, b in zip(frames[:-1], frames[1:], strict=True))


def test_temporal_coherence(dataset):
    consecutive, first_last = [], []
    for i in range(20):
        seq = _masks(dataset, i, "carpet")
        consecutive += [_iou(a, b) for a, b in zip(seq[:-1], seq[1:], strict=True)]
        first_last.append(_iou(seq[0], seq[-1]))
    assert np.mean(consecutive) > 0.8
    assert np.mean(first_last) < np.mean(consecutive)


def _thumbnail(grey: np.ndarray) -> np.ndarray:
    """A 16 x 12 grey thumbnail normalised to mean 1: the view's layout without noise and exposure."""
    small = cv2.resize(grey, (16, 12), interpolation=cv2.INTER_AREA)
    return small / max(float(small.mean()), 1.0)


def test_frames_change_smoothly(dataset):
    # The head turns and the robot walks: neighbours look alike, the ends of a sequence less so.
    consecutive, first_last = [], []
    for i in _rows(lambda s: s.motion == "Dynamic"):
        thumbs = [_thumbnail(grey) for grey in _greys(dataset, i)]
        consecutive.append(np.mean([np.abs(a - b).mean() for a, b in zip(thumbs[:-1], thumbs[1:], strict=True)]))
        first_last.append(np.abs(thumbs[0] - thumbs[-1]).mean())
    assert np.mean(consecutive) < 0.6 * np.mean(first_last)


def test_label_geometry_matches_the_pinhole_oracle():
    # Camera 0.5 m above the field centre looking along +x: the carpet edge at x = 5.2 m must appear
    # in the centre column at row cy + fy * tan(atan(0.5 / 5.2)), fy from the 43.7 deg vertical FOV.
    width, height = 320, 240
    camera = spl_camera._pinhole_camera(width, height)
    position = np.array([0.0, 0.0, 0.5])
    level = spl_camera._carpet_mask(
        position, spl_camera._world_rays(camera, spl_camera._camera_rotation(0.0, 0.0, 0.0))
    )
    fy = (height / 2) / math.tan(math.radians(43.7) / 2)
    expected_row = height / 2 + fy * (0.5 / 5.2)
    column = level[:, width // 2]
    first_row = int(np.argmax(column))
    assert abs(first_row + 0.5 - expected_row) <= 1.0
    assert column[first_row:].all() and not column[:first_row].any()
    # Horizontal: at the bottom row, rays at +-28.15 deg hit the ground well inside the carpet.
    assert level[-1].all()
    # Looking 30 deg down, every ray lands within 3.5 m: the whole image is carpet.
    down = spl_camera._world_rays(camera, spl_camera._camera_rotation(0.0, math.radians(30), 0.0))
    assert spl_camera._carpet_mask(position, down).all()
    # Looking out over the side line from its edge, straight ahead is all background.
    edge = np.array([0.0, 3.69, 0.5])
    outward = spl_camera._world_rays(camera, spl_camera._camera_rotation(math.pi / 2, math.radians(5), 0.0))
    assert not spl_camera._carpet_mask(edge, outward)[: height // 2].any()


def test_the_rendered_weak_label_is_the_geometric_carpet_mask():
    camera = spl_camera._pinhole_camera(64, 48)
    scene = spl_scene._sample_scene(SMALL["seed"], 15, 8)
    for frame in (0, 7):
        _, weak, _ = spl_render._render_radiance(scene, frame, camera)
        rays = spl_camera._world_rays(camera, scene.camera_rotation[frame])
        assert np.array_equal(weak, spl_camera._carpet_mask(scene.camera_position_m[frame], rays))


def test_second_call_returns_the_cache_without_rendering(dataset, monkeypatch):
    metadata = dataset / "dflow_synthetic.json"
    frame = dataset / synthetic.SEQUENCE_NAMES[0] / "frames" / "000000.png"
    before = (metadata.stat().st_mtime_ns, frame.stat().st_mtime_ns)

    def must_not_render(*args, **kwargs):
        raise AssertionError("a matching data set was rendered again")

    monkeypatch.setattr(spl_generate, "_render_sequence", must_not_render)
    assert synthetic.generate_synthetic_spl(dataset, **SMALL) == dataset
    assert synthetic.generate_synthetic_spl(dataset, **{**SMALL, "scale": 0.05}) == dataset
    assert (metadata.stat().st_mtime_ns, frame.stat().st_mtime_ns) == before


@pytest.mark.parametrize("failing", ["_render_frame", "_write_png"])
def test_a_failure_leaves_nothing_behind(tmp_path, monkeypatch, failing):
    original = getattr(spl_generate, failing)
    calls = []

    def fail_later(*args, **kwargs):
        calls.append(1)
        if len(calls) > 3:
            raise RuntimeError("injected failure")
        return original(*args, **kwargs)

    monkeypatch.setattr(spl_generate, failing, fail_later)
    with pytest.raises(RuntimeError, match="injected failure"):
        synthetic.generate_synthetic_spl(tmp_path / "data", **SMALL)
    assert len(calls) > 3
    assert list(tmp_path.iterdir()) == []


TINY = {"scale": 0.01, "width": 16, "height": 16, "seed": 0}


def test_an_outdated_data_set_is_replaced(tmp_path):
    root = synthetic.generate_synthetic_spl(tmp_path / "data", **TINY)
    metadata = json.loads((root / "dflow_synthetic.json").read_text())
    metadata["version"] = synthetic.SYNTHETIC_VERSION - 1
    (root / "dflow_synthetic.json").write_text(json.dumps(metadata))
    (root / "stale.txt").write_text("left by an older version")
    assert synthetic.generate_synthetic_spl(root, **TINY) == root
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
        ("scale", 0),
        ("scale", -0.5),
        ("scale", True),
        ("scale", float("nan")),
        ("scale", float("inf")),
        ("scale", "0.25"),
        ("scale", None),
        ("width", 15),
        ("height", 8),
        ("width", "320"),
        ("height", 48.0),
        ("seed", -1),
        ("seed", False),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(tmp_path, argument, value):
    with pytest.raises(ValueError, match=rf"{argument}.*{re.escape(repr(value))}"):
        synthetic.generate_synthetic_spl(tmp_path / "data", **{**SMALL, argument: value})
    assert list(tmp_path.iterdir()) == []
    if argument == "scale":
        with pytest.raises(ValueError, match="scale"):
            synthetic.sequence_frame_counts(value)


def test_the_old_arguments_are_gone(tmp_path):
    with pytest.raises(TypeError):
        synthetic.generate_synthetic_spl(tmp_path / "data", num_sequences=3)
    with pytest.raises(TypeError):
        synthetic.generate_synthetic_spl(tmp_path / "data", frames_per_sequence=3)
    assert list(tmp_path.iterdir()) == []


def test_an_integer_scale_is_the_same_data_set_as_a_float_one():
    assert spl_generate._parameters(1, 64, 48, 0) == spl_generate._parameters(1.0, 64, 48, 0)
    assert isinstance(spl_generate._parameters(1, 64, 48, 0)["scale"], float)
    assert spl_generate._parameters(np.float64(0.25), 64, 48, 0)["scale"] == 0.25


def test_minimum_sizes_work(tmp_path):
    root = synthetic.generate_synthetic_spl(tmp_path / "tiny", scale=1e-6, width=17, height=16)
    for name, count in zip(synthetic.SEQUENCE_NAMES, TABLE_COUNTS, strict=True):
        assert len(list((root / name / "frames").glob("*.png"))) == min(synthetic.MIN_FRAMES, count)
    frame = _read(root / synthetic.SEQUENCE_NAMES[0] / "frames" / "000000.png")
    assert frame.shape == (16, 17, 3)


def test_splits_hold_out_known_conditions(dataset):
    import yaml

    splits = yaml.safe_load((dataset / "splits.yaml").read_text())
    assert sorted(sum(splits.values(), [])) == sorted(synthetic.SEQUENCE_NAMES)
    table = dict(zip(synthetic.SEQUENCE_NAMES, synthetic.DATASET_TABLE, strict=True))
    train_conditions = {(table[n].location, table[n].lighting) for n in splits["train"]}
    for split in ("val", "test"):
        assert len(splits[split]) == 4
        for name in splits[split]:
            assert (table[name].location, table[name].lighting) in train_conditions, name


def test_the_shifted_look_is_a_test_only_data_set_of_its_own_rendered_otherwise(dataset, tmp_path):
    shifted = synthetic.generate_synthetic_spl(tmp_path / "shifted", **SMALL, look="shifted")
    metadata = json.loads((shifted / "dflow_synthetic.json").read_text())
    default = json.loads((dataset / "dflow_synthetic.json").read_text())
    assert metadata["params"] == {**SMALL, "look": "shifted"} and default["params"] == SMALL
    assert (metadata["look"], metadata["test_only"], default["test_only"]) == ("shifted", True, False)
    # the wider lens, by the pinhole model: fx = (W / 2) / tan(hfov / 2), and a 4:3 frame's vfov
    assert metadata["camera"]["hfov_deg"] == 65.0 and metadata["camera"]["height_m"] == 0.62
    assert metadata["camera"]["fx_px"] == pytest.approx(32 / math.tan(math.radians(32.5)))
    assert metadata["camera"]["vfov_deg"] == pytest.approx(
        math.degrees(2 * math.atan(math.tan(math.radians(32.5)) * 0.75)), abs=0.05
    )
    splits = (shifted / "splits.yaml").read_text()
    assert splits.startswith("train: []\nval: []\ntest: [") and all(name in splits for name in synthetic.SEQUENCE_NAMES)

    def colours(root):
        """OpenCV's median hue and saturation of the field's pixels, and the frames' mean R / B."""
        hues, sats, red, blue = [], [], 0.0, 0.0
        for name in synthetic.SEQUENCE_NAMES:
            for frame_path in sorted((root / name / "frames").glob("*.png")):
                bgr = cv2.imread(str(frame_path))
                hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
                field = _read(root / name / "exact" / frame_path.name) > 0
                hues.append(hsv[..., 0][field])
                sats.append(hsv[..., 1][field])
                red, blue = red + bgr[..., 2].mean(), blue + bgr[..., 0].mean()
        return np.median(np.concatenate(hues)), np.median(np.concatenate(sats)), red / blue

    (hue, sat, warmth), (hue0, sat0, warmth0) = colours(shifted), colours(dataset)
    print(f"field hue {hue0:.0f} -> {hue:.0f} (OpenCV, 0-180), saturation {sat0:.0f} -> {sat:.0f}")
    print(f"frames' mean R / B {warmth0:.2f} -> {warmth:.2f}")
    assert hue < hue0 - 5  # yellower grass (and warm light)
    assert sat < sat0  # paler grass
    assert warmth > 1.2 * warmth0  # warm light


def test_a_test_only_data_set_refuses_to_train_or_validate(tmp_path):
    synthetic_args = {"scale": 0.01, "width": 32, "height": 24, "seed": 1, "look": "shifted"}
    dm = SegmentationDataModule(
        root=None, clip_len=2, width=32, height=24, synthetic=synthetic_args,
        cache_dir=str(tmp_path / "cache"),
    )  # fmt: skip
    dm.setup("test")
    assert len(dm.dataset("test").sequences) == 20  # every sequence is a test sequence
    for stage in ("fit", "validate"):
        with pytest.raises(DataError, match="test-only data set .*shifted look.*data=spl_shifted"):
            dm.setup(stage)
    with pytest.raises(ValueError, match="look must be one of default, shifted; got 'dark'"):
        synthetic.generate_synthetic_spl(tmp_path / "x", **{**SMALL, "look": "dark"})
