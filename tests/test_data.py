"""The SPL folder layout: discovery, splits by sequence, clips labelled by their last frame."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dflow.data.clips import BadSampleError
from dflow.data.datamodule import SegmentationDataModule
from dflow.data.folder import SPLFolder, find_sequences, split_sequences
from dflow.errors import DataError


def write_sequence(root: Path, name: str, n_frames: int, width: int = 64, height: int = 48, ext: str = ".png"):
    """Frame i is a flat grey of value 10 * i (+ sequence offset); its label marks columns < 4 * (i + 1).

    Labels use different nonzero values (1, 7, 255) to check 'nonzero = target'.
    """
    (root / name / "frames").mkdir(parents=True)
    (root / name / "labels").mkdir(parents=True)
    offset = int(name.split("_")[-1]) if name.split("_")[-1].isdigit() else 0
    for i in range(n_frames):
        frame = np.full((height, width, 3), 10 * i + offset, np.uint8)
        frame[..., 0] = 200  # blue on disk (BGR): the loader must turn it into RGB
        cv2.imwrite(str(root / name / "frames" / f"{i:05d}{ext}"), frame)
        label = np.zeros((height, width), np.uint8)
        label[:, : 4 * (i + 1)] = (1, 7, 255)[i % 3]
        cv2.imwrite(str(root / name / "labels" / f"{i:05d}.png"), label)


@pytest.fixture
def spl_root(tmp_path):
    root = tmp_path / "spl"
    for k in range(5):
        write_sequence(root, f"seq_{k}", n_frames=6)
    return root


def test_find_sequences_in_natural_order(tmp_path):
    root = tmp_path / "spl"
    write_sequence(root, "b", 3)
    write_sequence(root, "a", 12, ext=".jpg")
    sequences = find_sequences(root)
    assert list(sequences) == ["a", "b"]
    stems = [p.stem for p in sequences["a"].frames]
    assert stems == [f"{i:05d}" for i in range(12)]
    (root / "notes").mkdir()  # a folder without frames/ is not a sequence
    assert list(find_sequences(root)) == ["a", "b"]


def test_clip_is_consecutive_frames_labelled_by_the_last(spl_root):
    ds = SPLFolder(spl_root, split="train", clip_len=3, width=32, height=24, val_fraction=0.2, test_fraction=0.2)
    assert len(ds) == len(ds.sequence_names) * (6 - 3 + 1)
    clip, mask = ds[0]  # first clip of the first training sequence: frames 0, 1, 2
    assert clip.shape == (3, 3, 24, 32) and clip.dtype == torch.float32
    assert mask.shape == (1, 24, 32)
    offset = int(ds.sequence_names[0].split("_")[-1])
    # RGB order: the blue channel written as 200 is the last channel
    assert torch.allclose(clip[:, 2], torch.full_like(clip[:, 2], 200 / 255))
    greys = clip[:, 0, 0, 0] * 255
    assert torch.allclose(greys, torch.tensor([10.0 * i + offset for i in range(3)]), atol=0.5)
    # the label of frame 2 marks columns < 12 of 64, i.e. < 6 of 32 after resizing; its value is 255
    expected = torch.zeros(1, 24, 32)
    expected[..., :6] = 1
    torch.testing.assert_close(mask, expected)
    # frame 0's label has value 1 (still target): a clip_len=1 data set sees it as 2 columns
    ds1 = SPLFolder(spl_root, split="train", clip_len=1, width=32, height=24)
    assert ds1[0][1].sum() == 2 * 24


def test_deterministic_split_by_sequence(spl_root):
    names = list(find_sequences(spl_root))
    a = split_sequences(spl_root, names, 0.2, 0.2, seed=0)
    b = split_sequences(spl_root, names, 0.2, 0.2, seed=0)
    assert a == b
    assert sorted(sum(a.values(), [])) == sorted(names)
    assert len(a["val"]) == 1 and len(a["test"]) == 1 and len(a["train"]) == 3
    seeds = {tuple(split_sequences(spl_root, names, 0.2, 0.2, seed=s)["test"]) for s in range(10)}
    assert len(seeds) > 1  # the seed picks which sequences are held out
    # every clip of a sequence falls in that sequence's split
    for split in ("train", "val", "test"):
        ds = SPLFolder(spl_root, split=split, clip_len=2, width=16, height=12)
        assert ds.sequence_names == a[split]


def test_splits_yaml_is_honoured_and_checked(spl_root):
    (spl_root / "splits.yaml").write_text("train: [seq_0, seq_1]\nval: [seq_2]\ntest: [seq_3, seq_4]\n")
    assert SPLFolder(spl_root, split="test", clip_len=2, width=16, height=12).sequence_names == ["seq_3", "seq_4"]
    (spl_root / "splits.yaml").write_text("train: [seq_0, seq_9]\nval: [seq_2]\ntest: [seq_3]\n")
    with pytest.raises(ValueError, match=r"splits.yaml.*'train' lists sequence 'seq_9'"):
        SPLFolder(spl_root, split="train")
    (spl_root / "splits.yaml").write_text("train: [seq_0]\nvalid: [seq_2]\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['valid'\]"):
        SPLFolder(spl_root, split="train")
    (spl_root / "splits.yaml").write_text("train: [seq_0]\nval: [seq_0]\n")
    with pytest.raises(ValueError, match="both 'train' and 'val'"):
        SPLFolder(spl_root, split="train")


def test_a_frame_without_a_label_is_unlabelled_and_a_sequence_without_any_names_its_folder(spl_root):
    (spl_root / "seq_1" / "labels" / "00003.png").unlink()
    labels = find_sequences(spl_root)["seq_1"].labels
    assert [label is None for label in labels] == [False, False, False, True, False, False]
    for label in (spl_root / "seq_2" / "labels").glob("*.png"):
        label.unlink()
    with pytest.raises(FileNotFoundError, match=r"sequence .*seq_2 has no labelled frame: expected .*seq_2/labels/"):
        find_sequences(spl_root)


def test_a_label_suffix_in_upper_case_is_read_as_a_frames_is(spl_root):
    labels = spl_root / "seq_0" / "labels"
    (labels / "00002.png").rename(labels / "00002.PNG")
    (labels / "00009.png").write_bytes((labels / "00001.png").read_bytes())
    (labels / "00009.png").rename(labels / "00009.PNG")
    with pytest.raises(DataError, match=r"label .*seq_0/labels/00009.PNG has no frame"):
        find_sequences(spl_root)
    (labels / "00009.PNG").unlink()
    assert find_sequences(spl_root)["seq_0"].labels[2] == labels / "00002.PNG"
    (labels / "00002.png").write_bytes((labels / "00002.PNG").read_bytes())  # on a case-sensitive file system
    with pytest.raises(DataError, match=r"labels .*seq_0/labels/00002.(png|PNG) and .*00002.(png|PNG) share the stem"):
        find_sequences(spl_root)


def test_label_without_frame_names_the_file(spl_root):
    (spl_root / "seq_2" / "frames" / "00005.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"label .*seq_2/labels/00005.png has no frame"):
        find_sequences(spl_root)


def test_unreadable_frame_names_the_file(spl_root):
    bad = spl_root / "seq_0" / "frames" / "00002.png"
    bad.write_bytes(b"not a png")
    (spl_root / "splits.yaml").write_text("train: [seq_0]\nval: [seq_1]\ntest: [seq_2]\n")
    with pytest.raises(BadSampleError, match=r"cannot read frame .*seq_0/frames/00002.png"):
        SPLFolder(spl_root, split="train", clip_len=2, width=16, height=12)


def folder_digest(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def corrupt(path: Path, how: str) -> None:
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "colour label":
        image = np.zeros((48, 64, 3), np.uint8)
        image[..., 2] = 255
        image[:10, :, 1] = 80
        cv2.imwrite(str(path), image)
    elif how == "16-bit label":
        cv2.imwrite(str(path), np.full((48, 64), 1000, np.uint16))
    elif how == "size mismatch":
        cv2.imwrite(str(path), np.zeros((24, 32), np.uint8))


def test_truncated_jpeg_frame(tmp_path):
    for k in range(3):
        write_sequence(tmp_path, f"seq_{k}", 4, ext=".jpg")
    bad = tmp_path / "seq_1" / "frames" / "00001.jpg"
    noise = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    cv2.imwrite(str(bad), noise)
    bad.write_bytes(bad.read_bytes()[: len(bad.read_bytes()) * 2 // 3])
    assert cv2.imread(str(bad)) is not None  # OpenCV still returns an image (rows filled in)
    (tmp_path / "splits.yaml").write_text("train: [seq_1]\nval: [seq_0]\ntest: [seq_2]\n")
    with pytest.raises(BadSampleError, match=r"seq_1/frames/00001.jpg.*truncated"):
        SPLFolder(tmp_path, split="train", clip_len=2, width=16, height=12)


BAD_CASES = [
    ("frames", "truncated", r"truncated"),
    ("frames", "empty", r"cannot read frame"),
    ("labels", "truncated", r"truncated"),
    ("labels", "colour label", r"colour image, not a mask"),
    ("labels", "16-bit label", r"uint16.*8-bit mask"),
    ("labels", "size mismatch", r"is 32x24 but its frame .* is 64x48"),
]


@pytest.mark.parametrize("folder, how, message", BAD_CASES, ids=[c[1] + " " + c[0] for c in BAD_CASES])
def test_bad_files_are_named_or_skipped(spl_root, caplog, folder, how, message):
    (spl_root / "splits.yaml").write_text("train: [seq_0]\nval: [seq_1]\ntest: [seq_2]\n")
    bad = spl_root / "seq_0" / folder / "00002.png"
    corrupt(bad, how)
    before = folder_digest(spl_root)
    with pytest.raises(BadSampleError, match=message) as err:
        SPLFolder(spl_root, split="train", clip_len=2, width=16, height=12)
    assert str(bad) in str(err.value)
    # skip: the bad pair is left out, the sequence split around it, and the log counts it
    with caplog.at_level(logging.WARNING):
        ds = SPLFolder(spl_root, split="train", clip_len=2, width=16, height=12, on_bad_sample="skip")
    assert ds.sequence_names == ["seq_0[0:2]", "seq_0[3:6]"]
    assert len(ds) == 1 + 2  # clips of 2 frames never span the missing frame
    assert ds.bad_samples.skipped and "1 bad sample(s) skipped" in caplog.text
    assert folder_digest(spl_root) == before  # nothing in the data folder was touched


def test_missing_or_empty_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        SPLFolder(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="no sequences under"):
        SPLFolder(tmp_path)


def test_short_sequence_is_a_bad_sample(spl_root, caplog):
    write_sequence(spl_root, "seq_5", 2)
    (spl_root / "splits.yaml").write_text("train: [seq_0, seq_5]\nval: [seq_1]\ntest: [seq_2]\n")
    with pytest.raises(BadSampleError, match="seq_5 has 2 frames, fewer than data.clip_len=3"):
        SPLFolder(spl_root, split="train", clip_len=3, width=16, height=12)
    with caplog.at_level(logging.WARNING):
        ds = SPLFolder(spl_root, split="train", clip_len=3, width=16, height=12, on_bad_sample="skip")
    assert ds.sequence_names == ["seq_0"] and len(ds.bad_samples.skipped) == 1
    assert "seq_5 has 2 frames" in caplog.text and "1 bad sample(s) skipped" in caplog.text


def test_exact_labels_folder(spl_root):
    for k in range(5):
        (spl_root / f"seq_{k}" / "labels").rename(spl_root / f"seq_{k}" / "exact")
    with pytest.raises(FileNotFoundError, match="has no label"):
        SPLFolder(spl_root, split="train")
    assert len(SPLFolder(spl_root, split="train", clip_len=2, width=16, height=12, label_dir="exact")) > 0


def test_exact_labels_are_found_by_stem_as_labels_are(spl_root):
    """labels/00000.PNG with exact/00000.png: the frame's exact label is found, so the split keeps its exact labels."""
    for k in range(5):
        shutil.copytree(spl_root / f"seq_{k}" / "labels", spl_root / f"seq_{k}" / "exact")
        (spl_root / f"seq_{k}" / "labels" / "00000.png").rename(spl_root / f"seq_{k}" / "labels" / "00000.PNG")
    assert SPLFolder(spl_root, split="train", clip_len=2, width=16, height=12).has_exact


def test_disk_cache_decodes_once(spl_root, tmp_path, monkeypatch, capsys):
    kwargs = dict(split="train", clip_len=2, width=16, height=12, cache="disk", cache_dir=tmp_path / "cache")
    first = SPLFolder(spl_root, **kwargs)
    assert list((tmp_path / "cache" / "decoded").glob("*.done"))
    n = len(first.sequence_names)  # the first decode shows its progress; a cached one shows none
    assert f"decoding {spl_root.name} (train): {n}/{n} sequences" in capsys.readouterr().err

    def no_decoding(*args, **kwargs):
        raise AssertionError("decoded again")

    monkeypatch.setattr("dflow.data.folder.read_rgb", no_decoding)
    second = SPLFolder(spl_root, **kwargs)
    assert "decoding" not in capsys.readouterr().err
    for i in range(len(first)):
        torch.testing.assert_close(first[i][0], second[i][0])
        torch.testing.assert_close(first[i][1], second[i][1])
    # a changed file changes the key: that sequence is decoded again
    frame = spl_root / second.sequence_names[0] / "frames" / "00000.png"
    cv2.imwrite(str(frame), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(AssertionError, match="decoded again"):
        SPLFolder(spl_root, **kwargs)


def test_too_few_sequences_for_a_split(tmp_path):
    write_sequence(tmp_path, "only", 4)
    with pytest.raises(ValueError, match="at least 3"):
        SPLFolder(tmp_path, split="train")


def test_datamodule_uses_the_real_root(spl_root):
    dm = SegmentationDataModule(root=str(spl_root), clip_len=2, width=32, height=24, batch_size=2)
    dm.prepare_data()
    dm.setup("fit")
    assert dm.data_root == spl_root
    clip, mask = next(iter(dm.train_dataloader()))
    assert clip.shape == (2, 2, 3, 24, 32) and mask.shape == (2, 1, 24, 32)


def test_training_clips_can_be_longer_than_the_eval_window(spl_root, caplog):
    write_sequence(spl_root, "seq_5", 3)  # long enough for a 2-frame window, not for a 4-frame training clip
    (spl_root / "splits.yaml").write_text("train: [seq_0, seq_5]\nval: [seq_1]\ntest: [seq_2]\n")
    dm = SegmentationDataModule(
        root=str(spl_root), clip_len=2, train_clip_len=4, clip_stride=2, width=32, height=24, augment=False
    )
    dm.train_masks = "every"
    with caplog.at_level(logging.WARNING):
        dm.setup("fit")
    assert "seq_5" in caplog.text and "data.train_clip_len=4" in caplog.text
    train = dm.dataset("train")
    assert train.clips == [(0, 3), (0, 5)]  # seq_0's 6 frames: clips ending at frames 3 and 5
    clip, mask = train[1]
    assert clip.shape == (4, 3, 24, 32) and mask.shape == (4, 1, 24, 32)
    torch.testing.assert_close(clip[:, 0, 0, 0] * 255, torch.tensor([20.0, 30.0, 40.0, 50.0]), atol=0.5, rtol=0)
    # frame i's label marks columns < 4 (i + 1) of 64, so 2 (i + 1) of 32
    assert mask[:, 0].sum(dim=(1, 2)).tolist() == [2 * (i + 1) * 24 for i in range(2, 6)]
    val_clip, *_ = dm.dataset("val")[0]
    assert val_clip.shape[0] == 2  # validation windows keep data.clip_len
    too_long = SegmentationDataModule(root=str(spl_root), clip_len=2, train_clip_len=7, width=32, height=24)
    with pytest.raises(DataError, match="data.train_clip_len=7"):
        too_long.setup("fit")


def test_a_root_without_the_data_set_stops_naming_the_path_the_layout_and_what_is_there(tmp_path):
    root = tmp_path / "recording"
    (root / "seq_a" / "images").mkdir(parents=True)  # frames in images/ instead of frames/
    (root / "seq_a" / "labels").mkdir()
    for given, found in ((root, "seq_a/ (images/, labels/)"), (tmp_path / "typo", "no such folder")):
        dm = SegmentationDataModule(root=str(given), clip_len=2, width=32, height=24, cache_dir=str(tmp_path / "c"))
        with pytest.raises(DataError) as stopped:
            dm.prepare_data()
        said = str(stopped.value)
        assert f"data.root={given} holds no spl data set" in said and "<sequence>/frames/" in said, said
        assert "<sequence>/labels/" in said and f"found {found}" in said and "\n" not in said
    assert not (tmp_path / "c").exists()  # nothing synthesized in its place


def test_without_a_root_the_synthetic_set_is_used_and_says_so(tmp_path, caplog):
    synthetic = {"scale": 0.01, "width": 32, "height": 24, "seed": 0}
    dm = SegmentationDataModule(
        root=None,
        clip_len=2,
        width=32,
        height=24,
        synthetic=synthetic,
        cache_dir=str(tmp_path / "cache"),
    )
    with caplog.at_level(logging.WARNING):
        dm.prepare_data()
    assert "SYNTHETIC" in caplog.text and str(tmp_path / "cache") in caplog.text
    assert dm.data_root.parent == tmp_path / "cache" and dm.data_root.name.startswith("synthetic_spl_v")
    assert len(find_sequences(dm.data_root)) == 20  # the paper's table
    dm.setup("test")
    assert len(dm.test_dataloader().dataset) > 0


def test_train_loader_drops_a_last_batch_of_one_clip(compose_config, tmp_path):
    from dflow.config import plain

    cfg = compose_config(["debug=smoke", f"paths.cache_dir={tmp_path}"], return_hydra_config=False)
    dm = SegmentationDataModule(**plain(cfg.data))
    clips = len(dm.dataset("train"))
    dm.batch_size = next(b for b in range(2, clips) if clips % b == 1)  # full batches and one clip over
    full = clips // dm.batch_size
    assert [len(c) for c, *_ in dm.train_dataloader()] == [dm.batch_size] * full
    dm.eval_batch_size = dm.batch_size
    assert sum(len(c) for c, *_ in dm.val_dataloader()) == len(dm.dataset("val"))  # eval keeps every clip


def test_a_transparent_label_pixel_is_background(spl_root):
    """A target painted white on a transparent background: its RGB is white everywhere, its alpha the mask."""
    (spl_root / "splits.yaml").write_text("train: [seq_0]\nval: [seq_1]\ntest: [seq_2]\n")
    label = spl_root / "seq_0" / "labels" / "00002.png"
    painted = np.full((48, 64, 4), 255, np.uint8)
    painted[..., 3] = cv2.imread(str(label), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(label), painted)
    masks = SPLFolder(spl_root, split="train", clip_len=2, width=64, height=48).sequences[0].masks
    assert masks[2].sum() == 48 * 12 and masks[2][:, :12].all()  # columns < 4 * (2 + 1), as the alpha shows
    faint = np.zeros((48, 64, 4), np.uint8)
    faint[:, :12] = (1, 1, 1, 128)  # a 0/1 mask on a half-transparent layer keeps its value
    cv2.imwrite(str(label), faint)
    masks = SPLFolder(spl_root, split="train", clip_len=2, width=64, height=48).sequences[0].masks
    assert masks[2].sum() == 48 * 12 and masks[2][:, :12].all()


def test_a_label_with_values_beside_0_and_255_is_named_when_training_reads_it(spl_root, caplog):
    """write_sequence's labels hold 1, 7 or 255: 0 and 1 or 0 and 255 are masks, 0 and 7 is not."""
    with caplog.at_level(logging.WARNING, logger="dflow.data.folder"):
        data = SPLFolder(spl_root, split="train", clip_len=2, width=64, height=48)
    first = data.sequence_names[0]
    (line,) = [r.getMessage() for r in caplog.records if "values beside 0 and 255" in r.getMessage()]
    assert f"{len(data.sequences) * 2} label(s)" in line  # frames 1 and 4 of each 6-frame sequence
    assert f"{first}/labels/00001.png" in line and "anti-aliasing" in line
    assert data.sequences[0].masks[1].any()  # still read as target: nonzero = target
