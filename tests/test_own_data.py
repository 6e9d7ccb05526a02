"""One's own recordings: `dflow data import` into the SPL layout, `dflow data check` before a run,
draft labels from `dflow predict --as-labels`, and a root without a data set stopping a run."""

from __future__ import annotations

import json
import shutil
import zipfile

import cv2
import numpy as np
import pytest

from dflow.data.__main__ import data_config
from dflow.data.__main__ import main as data_main
from dflow.data.clips import BadSampleError
from dflow.data.datamodule import SegmentationDataModule
from dflow.deploy.contract import ExportError, resize_area
from dflow.errors import ConfigError, DataError
from tests.conftest import run_module

# an untrained model given by overrides: predict needs no training run to write its masks
_UNTRAINED = "model=dflow cell=convmgu"


def write_video(path, frames: int = 10, size=(64, 48)) -> list[np.ndarray]:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    assert writer.isOpened()
    images = []
    for t in range(frames):
        image = np.full((size[1], size[0], 3), 40, np.uint8)
        image[size[1] // 2 :, :, 1] = 160 + 5 * t
        writer.write(image)
        images.append(image)
    writer.release()
    return images


# the fixtures' frames are 16x12 or larger: a check is for a model of that size unless a test sets one
CHECKED_SIZE = ("data.width=16", "data.height=12")


def data(capsys, *argv: str) -> tuple[int, dict, str]:
    sized = argv[0] != "check" or any(a.startswith("data.width=") for a in argv)
    code = data_main(list(argv) if sized else [*argv, *CHECKED_SIZE])
    out = capsys.readouterr().out
    return code, json.loads(out.strip().splitlines()[-1]), out


def test_import_writes_every_nth_frame_of_a_video_in_the_spl_layout(tmp_path, capsys):
    write_video(tmp_path / "match.avi")
    code, result, _ = data(
        capsys,
        "import",
        str(tmp_path / "match.avi"),
        "--out",
        str(tmp_path / "root" / "m1"),
        "--every",
        "3",
        "--size",
        "32x24",
    )
    frames = sorted(p.name for p in (tmp_path / "root" / "m1" / "frames").iterdir())
    assert code == 0 and result["frames"] == 4 and frames == ["000000.png", "000003.png", "000006.png", "000009.png"]
    assert cv2.imread(str(tmp_path / "root" / "m1" / "frames" / "000003.png")).shape == (24, 32, 3)
    assert (tmp_path / "root" / "m1" / "labels").is_dir() and not (tmp_path / "root" / "m1" / "frames.partial").exists()


def test_import_overwrites_nothing_and_names_a_source_it_cannot_read(tmp_path, capsys):
    write_video(tmp_path / "match.avi", frames=3)
    out = tmp_path / "root" / "m1"
    assert data(capsys, "import", str(tmp_path / "match.avi"), "--out", str(out))[0] == 0
    before = {p.name: p.read_bytes() for p in (out / "frames").iterdir()}
    for source, says in (
        (tmp_path / "match.avi", "already holds frames"),
        (tmp_path / "broken.avi", "could not be opened"),
        (tmp_path / "empty", "holds no images"),
    ):
        (tmp_path / "broken.avi").write_bytes(b"not a video")
        (tmp_path / "empty").mkdir(exist_ok=True)
        target = out if "already" in says else tmp_path / "root" / source.stem
        with pytest.raises(SystemExit) as stopped:
            data_main(["import", str(source), "--out", str(target)])
        err = capsys.readouterr().err
        named = out / "frames" if "already" in says else source
        assert stopped.value.code == 2 and says in err and str(named) in err and "\n" not in err.strip(), err
    assert {p.name: p.read_bytes() for p in (out / "frames").iterdir()} == before
    assert not (tmp_path / "root" / "broken").exists() or not any((tmp_path / "root" / "broken").rglob("*.png"))


def test_a_size_without_a_pixel_is_refused_in_one_line(tmp_path, capsys):
    write_video(tmp_path / "match.avi", frames=2)
    # OpenCV's resize reads a zero side as "scale by a factor", none given; a side past an int the C++ runtime refuses
    for size in ("0x24", "32x0", "2147483648x24"):
        with pytest.raises(SystemExit) as stopped:
            data_main(["import", str(tmp_path / "match.avi"), "--out", str(tmp_path / "m1"), "--size", size])
        err = capsys.readouterr().err.strip()
        said = f"at least 1x1 and at most 2147483647 a side, e.g. 320x240; got '{size}'"
        assert stopped.value.code == 2 and said in err and "\n" not in err
    assert not (tmp_path / "m1").exists()


def write_shots(folder, images=None) -> dict[str, int]:
    """A folder a camera tool writes: shot.png, shot (2).png, shot (3).png, a stray extra.bmp and a
    folder named like a frame; each image flat in its own grey (or one of `images`, in that order).
    Returns {file name: grey}."""
    folder.mkdir(parents=True)
    greys = {"shot.png": 10, "shot (2).png": 60, "shot (3).png": 110, "extra.bmp": 160}
    for index, (name, grey) in enumerate(greys.items()):
        image = np.full((24, 32, 3), grey, np.uint8) if images is None else cv2.imread(str(images[index]))
        assert cv2.imwrite(str(folder / name), image)
    (folder / "more.png").mkdir()  # not a frame: the loader lists files only
    return greys


def test_import_and_the_loader_read_an_image_folder_in_one_order(tmp_path, capsys):
    """Natural order by stem, as the loader lists frames: shot before shot (2), shot (3) (by name,
    "shot (" sorts before "shot."); the .bmp the loader leaves out is imported, in its place."""
    from dflow.data.folder import list_frames

    greys = write_shots(tmp_path / "camera")
    code, result, _ = data(capsys, "import", str(tmp_path / "camera"), "--out", str(tmp_path / "root" / "m1"))
    frames = sorted((tmp_path / "root" / "m1" / "frames").iterdir())
    imported = [int(cv2.imread(str(p))[0, 0, 0]) for p in frames]
    assert code == 0 and result["frames"] == 4
    assert imported == [greys[n] for n in ("extra.bmp", "shot.png", "shot (2).png", "shot (3).png")]
    loader = [greys[p.name] for p in list_frames(tmp_path / "camera")]
    assert [g for g in imported if g != greys["extra.bmp"]] == loader


def test_import_refuses_a_cut_off_jpeg_as_the_loader_refuses_it(tmp_path, capsys):
    """OpenCV decodes a JPEG cut in half with grey rows and a warning; the loader refuses it as
    truncated. Import took it as a whole frame; now it stops with the loader's line and writes nothing."""
    from dflow.data.folder import read_rgb

    (tmp_path / "camera").mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        assert cv2.imwrite(str(tmp_path / "camera" / f"{i}.jpg"), rng.integers(0, 255, (48, 64, 3), np.uint8))
    cut = tmp_path / "camera" / "1.jpg"
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    assert cv2.imread(str(cut)) is not None  # what import read it with
    with pytest.raises(BadSampleError) as refused:
        read_rgb(cut)
    with pytest.raises(SystemExit) as stopped:
        data_main(["import", str(tmp_path / "camera"), "--out", str(tmp_path / "root" / "m1")])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and line.endswith(str(refused.value)) and str(cut) in line
    assert not (tmp_path / "root" / "m1").exists() or not any((tmp_path / "root" / "m1").rglob("*.png"))


def test_draft_labels_are_for_the_frames_the_loader_reads(trained, tmp_path, capsys, monkeypatch):
    """predict --as-labels over a frames/ folder that also holds a .bmp: labels for the loader's
    frames only (a label without a frame would stop training), the .bmp named on stderr, and each
    label the mask of the model streamed over the loader's frames in the loader's order; the folder
    is listed once."""
    from pathlib import Path

    from dflow import Segmenter
    from dflow.data.folder import find_sequences, list_frames
    from dflow.predict import main as predict_main

    base, ckpt, frame_paths = trained
    frames_dir = tmp_path / "root" / "seq" / "frames"
    write_shots(frames_dir, frame_paths)
    listings, iterdir = [], Path.iterdir
    monkeypatch.setattr(Path, "iterdir", lambda self: (listings.append(self), iterdir(self))[1])
    assert predict_main([str(ckpt), str(frames_dir), "--as-labels", "--device", "cpu"]) == 0
    monkeypatch.undo()
    assert listings.count(frames_dir) == 1, listings
    err = capsys.readouterr().err
    assert (
        "skips 1 image(s)" in err and "extra.bmp" in err and not (frames_dir.parent / "labels" / "extra.png").exists()
    )
    (sequence,) = find_sequences(tmp_path / "root").values()  # the loader refuses a label without a frame
    loader = list_frames(frames_dir)
    assert [p.stem for p in sequence.frames] == [p.stem for p in loader] and all(sequence.labels)
    segmenter = Segmenter.from_checkpoint(ckpt, colour_order="bgr", device="cpu")
    for frame, label in zip(loader, sequence.labels, strict=True):
        expected = segmenter.segment(cv2.imread(str(frame)))[0]
        np.testing.assert_array_equal(cv2.imread(str(label), cv2.IMREAD_GRAYSCALE) > 127, expected)


def test_draft_labels_stopped_part_way_leave_the_labels_as_they_were(tmp_path, capsys):
    """predict --as-labels stopped by an unreadable frame in the middle: one line naming the frame,
    and labels/ as it was, as `data import` leaves frames/ (half the labels written stopped the run
    that the error's fix asks for as "already holds masks"); with --overwrite, the user's labels kept."""
    from dflow.predict import main as predict_main

    frames_dir = tmp_path / "seq" / "frames"
    frames_dir.mkdir(parents=True)
    for i in range(5):
        assert cv2.imwrite(str(frames_dir / f"{i:06d}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
    (frames_dir / "000002.png").write_bytes(b"not a png")
    labels = tmp_path / "seq" / "labels"
    args = [_UNTRAINED, str(frames_dir), "--as-labels", "--device", "cpu", "--size", "64x48"]
    for kept in ({}, {"000000.png": b"corrected by hand"}):
        for name, data in kept.items():
            labels.mkdir(exist_ok=True)
            (labels / name).write_bytes(data)
        with pytest.raises(SystemExit) as stopped:
            predict_main(args + (["--overwrite"] if kept else []))
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert stopped.value.code == 2 and last.startswith(
            f"dflow.predict: cannot read frame {frames_dir / '000002.png'}"
        )
        held = {p.name: p.read_bytes() for p in labels.iterdir()} if labels.exists() else {}
        assert held == kept and sorted(p.name for p in tmp_path.glob("seq/*")) == ["frames", "labels"][: 1 + bool(kept)]
    (frames_dir / "000002.png").unlink()  # the fix the error names; the next run takes it
    assert predict_main(args + ["--overwrite"]) == 0
    assert sorted(p.name for p in labels.iterdir()) == [f"{i:06d}.png" for i in (0, 1, 3, 4)]


def make_sequence(folder, n: int, size=(32, 24), label_size=None, value: int = 255, unlabelled: int = 0):
    (folder / "frames").mkdir(parents=True)
    (folder / "labels").mkdir()
    for i in range(n):
        cv2.imwrite(str(folder / "frames" / f"{i:04d}.png"), np.full((size[1], size[0], 3), 90, np.uint8))
        if i >= n - unlabelled:
            continue
        w, h = label_size or size
        label = np.zeros((h, w), np.uint8)
        label[h // 2 :] = value
        cv2.imwrite(str(folder / "labels" / f"{i:04d}.png"), label)


def test_check_reports_each_sequence_and_every_problem_with_its_fix(tmp_path, capsys):
    root = tmp_path / "root"
    make_sequence(root / "good", 6)
    make_sequence(root / "resized", 5, label_size=(16, 12))
    make_sequence(root / "soft", 5, value=128)
    make_sequence(root / "sparse", 6, unlabelled=2)
    make_sequence(root / "unlabelled", 5, unlabelled=5)
    (root / "images_instead" / "images").mkdir(parents=True)
    (root / "splits.yaml").write_text("train: [good, resized, soft, unlabelled]\nval: [sparse]\ntest: []\n")
    code, result, printed = data(capsys, "check", str(root), "data.train_clip_len=null")  # train on 4-frame clips
    seqs = {s["name"]: s for s in result["sequences"]}
    assert code == 1 and result["problems"] == 5  # four sequences and the empty test split
    assert seqs["good"] == {
        **seqs["good"],
        "frames": 6,
        "labelled": 6,
        "split": "train",
        "values": [0, 255],
        "problems": [],
    }
    assert seqs["resized"]["problems"] == [
        f"5 label(s) of another size than their frames (first: {root / 'resized' / 'labels' / '0000.png'} is 16x12, "
        "its frame 32x24): save each label at its frame's size"
    ]
    assert "values 0, 128" in seqs["soft"]["problems"][0] and "0 and 255" in seqs["soft"]["problems"][0]
    assert seqs["sparse"]["labelled"] == 4 and seqs["sparse"]["problems"] == []  # streamed through, not a problem
    assert seqs["unlabelled"]["labelled"] == 0
    assert "none of its 5 frames has a label" in seqs["unlabelled"]["problems"][0]
    assert seqs["sparse"]["split"] == "val"
    assert "no frames/ folder (it holds images)" in seqs["images_instead"]["problems"][0]
    assert "| good | 6 | 6 | 32x24 | 0 255 | train | 0 |" in printed
    shutil.rmtree(root / "resized"), shutil.rmtree(root / "soft"), shutil.rmtree(root / "sparse")
    shutil.rmtree(root / "unlabelled")
    shutil.rmtree(root / "images_instead")
    (root / "splits.yaml").unlink()
    code, result, printed = data(capsys, "check", str(root), "data.train_clip_len=null")  # one sequence: no split
    assert code == 1 and "the root: " in printed and "needs at least 3" in printed
    make_sequence(root / "second", 4)
    make_sequence(root / "third", 4)
    code, result, printed = data(capsys, "check", str(root), "data.train_clip_len=null")
    assert code == 0 and result["problems"] == 0 and "No problems found." in printed


def one_per_split(tmp_path, frames: int, splits: str = "train: [a]\nval: [b]\ntest: [c]\n"):
    """A root of three 16x12 sequences a, b and c of `frames` frames, split as `splits` says."""
    root = tmp_path / "root"
    for name in ("a", "b", "c"):
        make_sequence(root / name, frames, size=(16, 12))
    (root / "splits.yaml").write_text(splits)
    return root


def loader_error(root, split: str = "train", *overrides: str) -> str | None:
    """What the training loader says of `root`'s `split`: its error, or None when it builds."""
    cfg = data_config(["data=spl", f"data.root={root}", "data.width=16", "data.height=12", *overrides])
    try:
        SegmentationDataModule(**{**cfg, "cache": "memory"}).dataset(split)
    except (DataError, BadSampleError) as err:
        return str(err)
    return None


@pytest.mark.parametrize("case", ["stem_twice", "jpeg_label", "grey_label_in_rgb"])
def test_check_refuses_what_the_loader_refuses_and_accepts_what_it_accepts(tmp_path, capsys, case):
    root = one_per_split(tmp_path, 3)
    mask = np.zeros((12, 16), np.uint8)
    mask[6:] = 255
    frames, labels = root / "a" / "frames", root / "a" / "labels"
    if case == "stem_twice":  # two frames would take labels/0001.png
        cv2.imwrite(str(frames / "0001.jpg"), np.full((12, 16, 3), 90, np.uint8))
        named = frames / "0001.jpg"
    elif case == "jpeg_label":  # a JPEG under a .png name: its compression noise would turn background into target
        (labels / "0001.png").write_bytes(cv2.imencode(".jpg", mask)[1].tobytes())
        named = labels / "0001.png"
    else:  # the same grey in all three channels: the loader reads one of them
        cv2.imwrite(str(labels / "0001.png"), np.dstack([mask] * 3))
        named = None
    overrides = ("data.clip_len=2", "data.train_clip_len=null")
    refused = loader_error(root, "train", *overrides)
    code, result, printed = data(capsys, "check", str(root), *overrides)
    (problems,) = [s["problems"] for s in result["sequences"] if s["name"] == "a"]
    if named is None:
        assert refused is None and code == 0 and problems == [] and "No problems found." in printed
    else:
        assert refused is not None and str(named) in refused
        assert code == 1 and problems == [refused] and f"- a: {refused}" in printed


def test_check_reports_training_sequences_shorter_than_train_clip_len(tmp_path, capsys):
    root = tmp_path / "root"
    for name, frames in (("long", 6), ("short", 3), ("v", 2), ("t", 2)):
        make_sequence(root / name, frames, size=(16, 12))
    (root / "splits.yaml").write_text("train: [long, short]\nval: [v]\ntest: [t]\n")
    code, result, _ = data(capsys, "check", str(root), "data.clip_len=2", "data.train_clip_len=4")
    seqs = {s["name"]: s["problems"] for s in result["sequences"]}
    assert code == 1 and result["problems"] == 1 and seqs["long"] == []  # "long" still trains
    assert seqs["short"] == [
        "3 frames, fewer than data.train_clip_len=4: it gives no training clip; lower data.train_clip_len or add frames"
    ]
    assert loader_error(root, "train", "data.clip_len=2", "data.train_clip_len=4") is None
    # no training sequence of 8 frames: the loader stops, and the check says so in the loader's words
    refused = loader_error(root, "train", "data.clip_len=2", "data.train_clip_len=8")
    assert refused == f"the train split of {root} has no clip of data.train_clip_len=8 frames; " + (
        "lower data.train_clip_len or add longer sequences"
    )
    code, result, printed = data(capsys, "check", str(root), "data.clip_len=2", "data.train_clip_len=8")
    assert code == 1 and f"- the root: {refused}" in printed and result["problems"] == 3
    # val and test sequences shorter than data.clip_len: left out, their splits give no clip; the check says so
    refused = loader_error(root, "val", "data.clip_len=3", "data.train_clip_len=null", "data.on_bad_sample=skip")
    assert refused == f"the val split of {root} has no clip of data.clip_len=3 frames; " + (
        "lower data.clip_len or add longer sequences"
    )
    code, result, printed = data(capsys, "check", str(root), "data.clip_len=3", "data.train_clip_len=null")
    assert code == 1 and f"- the root: {refused}\n" in printed
    # data.train_clip_len=null trains on data.clip_len's clips, as the data module does
    code, result, printed = data(capsys, "check", str(root), "data.clip_len=2", "data.train_clip_len=null")
    assert code == 0 and "No problems found." in printed
    (root / "splits.yaml").write_text("train: [long, short]\nval: [v]\ntest: []\n")  # an empty test split
    refused = loader_error(root, "test", "data.clip_len=2", "data.train_clip_len=null")
    assert refused == f"the test split of {root} has no clip of data.clip_len=2 frames; " + (
        "lower data.clip_len or add longer sequences"
    )
    code, result, printed = data(capsys, "check", str(root), "data.clip_len=2", "data.train_clip_len=null")
    assert code == 1 and result["problems"] == 1 and f"- the root: {refused} (a run with test=false" in printed


def test_check_judges_each_label_by_itself_as_the_loader_does(tmp_path, capsys, caplog):
    root = one_per_split(tmp_path, 4)
    mask = np.zeros((12, 16), np.uint8)
    mask[6:] = 1
    cv2.imwrite(str(root / "a" / "labels" / "0000.png"), mask)  # 0 and 1 here, 0 and 255 in the others: both masks
    overrides = ("data.clip_len=2", "data.train_clip_len=null")
    with caplog.at_level("WARNING"):
        assert loader_error(root, "train", *overrides) is None
    assert "values beside" not in caplog.text
    code, result, printed = data(capsys, "check", str(root), *overrides)
    assert code == 0 and "No problems found." in printed and result["sequences"][0]["values"] == [0, 1, 255]
    cv2.imwrite(str(root / "a" / "labels" / "0002.png"), mask * 128)  # soft: the loader warns, naming it
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert loader_error(root, "train", *overrides) is None
    soft = root / "a" / "labels" / "0002.png"
    assert f"1 label(s) hold values beside 0 and 255 (or 0 and 1), the first {soft}" in caplog.text
    code, result, _ = data(capsys, "check", str(root), *overrides)
    assert code == 1 and result["sequences"][0]["problems"] == [
        f"1 label(s) hold values beside 0 and 255 (or 0 and 1), the first {soft} (the values 0, 128); any nonzero "
        "value is read as target, so save the masks without anti-aliasing"
    ]


def sparse_error(root, split: str, masks: str = "last", *overrides: str) -> str | None:
    """`loader_error`, the training clips set up as dflow.train does for task.supervise=`masks`."""
    cfg = data_config(["data=spl", f"data.root={root}", "data.width=16", "data.height=12", *overrides])
    module = SegmentationDataModule(**{**cfg, "cache": "memory"})
    module.train_masks = masks
    try:
        module.dataset(split)
    except (DataError, BadSampleError) as err:
        return str(err)
    return None


@pytest.mark.parametrize("split", ["val", "train"])
def test_check_and_the_loader_agree_on_the_clips_sparse_labels_give(tmp_path, capsys, split):
    root = one_per_split(
        tmp_path, 6, f"{split}: [a]\n" + ("train: [b]\ntest: [c]\n" if split == "val" else "val: [b]\ntest: [c]\n")
    )
    for i in range(2, 6):  # a is labelled on its first two frames only
        (root / "a" / "labels" / f"{i:04d}.png").unlink()
    # a window ends on a labelled frame (docs/data.md, sparse labels): a 4-frame one on frame 3 at the earliest
    refused = (
        f"the {split} split of {root} has no clip of data.clip_len=4 frames that ends on a labelled frame; "
        "lower data.clip_len, or label a frame at least 4 frames into a sequence"
    )
    overrides = ("data.clip_len=4", "data.train_clip_len=null")
    assert sparse_error(root, split, "last", *overrides) == refused
    code, result, printed = data(capsys, "check", str(root), *overrides, "task.supervise=last")
    assert code == 1 and result["problems"] == 1 and f"- the root: {refused}" in printed
    assert "labelled_mask" not in result["sequences"][0]
    # a 2-frame window ends on frame 1, labelled
    assert sparse_error(root, split, "last", "data.clip_len=2", "data.train_clip_len=null") is None
    code, _, printed = data(
        capsys, "check", str(root), "data.clip_len=2", "data.train_clip_len=null", "task.supervise=last"
    )
    assert code == 0 and "No problems found." in printed
    if split == "train":  # a window that holds frame 0 or 1 trains with supervise=every, and streams keep every clip
        for masks, more in (
            ("every", ("task.supervise=every",)),
            ("last", ("task.supervise=last", "data.train_batches=streams")),
        ):
            assert sparse_error(root, split, masks, *overrides, *more[1:]) is None
            code, _, printed = data(capsys, "check", str(root), *overrides, *more)
            assert code == 0 and "No problems found." in printed, printed


def test_a_root_labelled_in_data_label_dir_only_checks_and_trains_alike(tmp_path, capsys):
    """data.label_dir names the label folder for the check and for training, which finds the root by its frames."""
    root = one_per_split(tmp_path, 3)
    for name in ("a", "b", "c"):
        (root / name / "labels").rename(root / name / "masks")
    overrides = ("data.label_dir=masks", "data.clip_len=2", "data.train_clip_len=null")
    code, _, printed = data(capsys, "check", str(root), *overrides)
    assert code == 0 and "No problems found." in printed
    assert loader_error(root, "train", *overrides) is None
    # without the override both look in labels/, and say so
    code, result, _ = data(capsys, "check", str(root), *overrides[1:])
    assert code == 1 and str(root / "a" / "labels") in result["sequences"][0]["problems"][0]
    assert f"expected {root / 'a' / 'labels'}/<frame stem>.png" in loader_error(root, "train", *overrides[1:])


def test_check_takes_the_declared_default_of_a_key_the_data_config_leaves_out(tmp_path, capsys):
    """A data set plugin's config (an SPLFolder subclass) may leave out keys that training takes from
    the classes' defaults: the check takes the same ones (it stopped with a KeyError traceback)."""
    root = one_per_split(tmp_path, 3)
    overrides = ("data.clip_len=2", "data.train_clip_len=null", "~data.label_dir", "~data.train_batches")
    assert loader_error(root, "train", *overrides) is None
    code, _, printed = data(capsys, "check", str(root), *overrides)
    assert code == 0 and "No problems found." in printed, printed


def test_stats_counts_the_training_clips_task_supervise_keeps(tmp_path, capsys):
    """With sparse labels, `dflow data stats` counts the training clips as dflow.train keeps them."""
    root = one_per_split(tmp_path, 10)
    for i in set(range(10)) - {0, 5}:  # a is labelled on frames 0 and 5
        (root / "a" / "labels" / f"{i:04d}.png").unlink()
    # 4-frame windows end on frames 3, 5, 7 and 9 (clip_stride 2): those on 3, 5 and 7 hold a labelled
    # frame (task.supervise=every, the default), the one on 5 alone ends on one (task.supervise=last)
    overrides = ("data.clip_len=2", "data.train_clip_len=4", "data.clip_stride=2", *CHECKED_SIZE)
    for supervise, clips in (("every", 3), ("last", 1)):
        code, stats, _ = data(
            capsys, "stats", "data=spl", f"data.root={root}", *overrides, f"task.supervise={supervise}"
        )
        assert code == 0 and stats["splits"]["train"]["clips"] == clips, supervise


def test_draft_labels_from_a_model_are_a_sequence_that_checks_clean(trained, tmp_path, capsys):
    base, ckpt, frame_paths = trained
    sequence = tmp_path / "root" / "seq1"
    (sequence / "frames").mkdir(parents=True)
    for path in frame_paths[:4]:
        shutil.copy(path, sequence / "frames" / path.name)
    result = run_module("dflow.predict", str(ckpt), str(sequence / "frames"), "--as-labels", cwd=base)
    assert result.returncode == 0, result.stderr[-2000:]
    labels = sorted((sequence / "labels").glob("*.png"))
    assert [p.stem for p in labels] == [p.stem for p in frame_paths[:4]]
    assert set(np.unique(cv2.imread(str(labels[0]), cv2.IMREAD_UNCHANGED))) <= {0, 255}
    with zipfile.ZipFile(sequence / "cvat_segmentation_mask.zip") as archive:
        names = set(archive.namelist())
        assert {"labelmap.txt", "ImageSets/Segmentation/default.txt"} <= names
        assert {f"SegmentationClass/{p.stem}.png" for p in frame_paths[:4]} <= names
        assert "target:250,50,83" in archive.read("labelmap.txt").decode()
    _, checked, _ = data(capsys, "check", str(tmp_path / "root"), "data.clip_len=2")
    (drafted,) = checked["sequences"]  # the root's one problem: one sequence cannot be split three ways
    assert drafted["labelled"] == 4 and drafted["problems"] == [] and checked["problems"] == 1


def test_a_run_on_a_root_without_the_data_set_stops_in_one_line(tmp_path):
    (tmp_path / "mine" / "seq" / "images").mkdir(parents=True)
    result = run_module(
        "dflow.train",
        "debug=smoke",
        f"data.root={tmp_path / 'mine'}",
        "logger=csv",
        f"paths.log_dir={tmp_path / 'logs'}",
        f"paths.cache_dir={tmp_path / 'cache'}",
        cwd=tmp_path,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    line = result.stderr.strip().splitlines()[-1]
    assert f"data.root={tmp_path / 'mine'} holds no spl data set" in line and "seq/ (images/)" in line, line
    assert not (tmp_path / "cache").exists()


def test_too_few_stream_clips_name_the_key_that_sets_their_length(tmp_path):
    root = tmp_path / "root"
    for name in ("a", "b", "c", "v", "t"):
        make_sequence(root / name, 6, size=(16, 12))
    (root / "splits.yaml").write_text("train: [a, b, c]\nval: [v]\ntest: [t]\n")

    def train_loader(train_clip_len: int):
        cfg = data_config(["data=spl", f"data.root={root}", "data.width=16", "data.height=12", "data.clip_len=2"])
        overrides = {"train_clip_len": train_clip_len, "train_batches": "streams", "batch_size": 4, "num_workers": 0}
        return SegmentationDataModule(**{**cfg, **overrides, "cache": "memory"}).train_dataloader()

    # stream clips are data.train_clip_len long: 3 of 4 frames, fewer than 4 slots; lowering it gives 9
    with pytest.raises(ConfigError, match=r"lower data.batch_size or data.train_clip_len$"):
        train_loader(4)
    assert len(train_loader(2).batch_sampler) == 2


def test_check_thins_the_training_labels_as_data_train_label_every_does(tmp_path, capsys):
    root = one_per_split(tmp_path, 6)
    # every 6th label: frame 0's only, which no 4-frame window ends on
    overrides = ("data.clip_len=4", "data.train_clip_len=null", "task.supervise=last")
    refused = sparse_error(root, "train", "last", *overrides[:2], "data.train_label_every=6")
    assert refused == (
        f"the train split of {root} has no clip of data.clip_len=4 frames that ends on a labelled frame; "
        "lower data.clip_len, or label a frame at least 4 frames into a sequence"
    )
    code, _, printed = data(capsys, "check", str(root), *overrides, "data.train_label_every=6")
    assert code == 1 and f"- the root: {refused}" in printed
    # every 3rd: frame 3 keeps its label, and a window ends on it
    assert sparse_error(root, "train", "last", *overrides[:2], "data.train_label_every=3") is None
    code, _, printed = data(capsys, "check", str(root), *overrides, "data.train_label_every=3")
    assert code == 0 and "No problems found." in printed


def test_check_names_a_sequence_shorter_than_a_clip_with_the_loaders_fix(tmp_path, capsys):
    """A sequence of fewer frames than data.clip_len: the check reports it as the loader refuses it,
    with the fix (the check's line named none)."""
    root = tmp_path / "root"
    for name, frames in (("a", 4), ("b", 4), ("c", 2)):
        make_sequence(root / name, frames, size=(16, 12))
    (root / "splits.yaml").write_text("train: [a]\nval: [b]\ntest: [c]\n")
    overrides = ("data.clip_len=3", "data.train_clip_len=null")
    refused = loader_error(root, "test", *overrides)
    assert refused.endswith("lower data.clip_len, or set data.on_bad_sample=skip to leave it out")
    code, result, printed = data(capsys, "check", str(root), *overrides)
    (problems,) = [s["problems"] for s in result["sequences"] if s["name"] == "c"]
    assert code == 1 and problems == [refused] and f"- c: {refused}" in printed


def test_check_and_the_loader_name_frames_smaller_than_the_model_the_contract_refuses(tmp_path, capsys, caplog):
    """Frames below data.width x data.height train upsized, then the deployed model refuses every
    camera frame of that size: the check names each sequence in the contract's words, with the fix,
    and the loader warns (existing roots keep training)."""
    root = one_per_split(tmp_path, 4)  # 16x12 frames
    with pytest.raises(ExportError) as refused:  # the preprocessing contract, as Segmenter and lite apply it
        resize_area(np.zeros((12, 16, 3), np.uint8), (32, 24))
    contract = str(refused.value).split(";")[0]
    assert contract == "the frame (16x12) is smaller than the model's 32x24"
    overrides = ("data.width=32", "data.height=24", "data.clip_len=2", "data.train_clip_len=null")
    code, result, printed = data(capsys, "check", str(root), *overrides)
    fix = "set data.width/data.height to at most 16x12, or record at a larger size"
    assert code == 1 and all(len(s["problems"]) == 1 for s in result["sequences"])
    assert all(s["problems"][0].startswith(contract) and s["problems"][0].endswith(fix) for s in result["sequences"])
    with caplog.at_level("WARNING"):
        cfg = data_config(["data=spl", f"data.root={root}", *overrides])
        assert len(SegmentationDataModule(**{**cfg, "cache": "memory"}).dataset("train")) > 0  # warned, not refused
    assert caplog.text.count(contract) == 1 and fix in caplog.text
    assert resize_area(np.zeros((12, 16, 3), np.uint8), (16, 12)).shape == (12, 16, 3)  # the contract takes it
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert loader_error(root, "train", "data.clip_len=2", "data.train_clip_len=null") is None
    assert "smaller than the model" not in caplog.text
    code, result, _ = data(capsys, "check", str(root), "data.width=16", "data.height=12", *overrides[2:])
    assert code == 0 and result["problems"] == 0


def test_check_refuses_a_data_set_it_cannot_read_as_training_reads_it(tmp_path, capsys):
    """`dflow data check` reads the SPL layout: a root of another data set (data=smd, or a data set
    plugin's own layout) is refused in one line naming the command that loads it as training does."""
    from dflow.data.smd import SMDVideos

    root = tmp_path / "smd"
    (root / "Videos").mkdir(parents=True)
    (root / "HorizonGT").mkdir()
    write_video(root / "Videos" / "MVI_0001_VIS_OB.avi", frames=2)
    assert SMDVideos.holds_data(root)  # the root training would read with data=smd
    with pytest.raises(SystemExit) as stopped:
        data_main(["check", str(root), "data=smd", *CHECKED_SIZE])
    err = capsys.readouterr().err.strip()
    assert stopped.value.code == 2 and "\n" not in err, err
    assert f"not data=smd's ({SMDVideos.layout})" in err and f"dflow data stats data=smd data.root={root}" in err
