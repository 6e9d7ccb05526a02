"""Sparse labels: a frame without a label is streamed through with the state carried and never
scored; training takes its loss on the labelled frames only."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dflow.data.clips import ClipDataset, DecodedSequence
from dflow.data.folder import SPLFolder
from dflow.errors import ConfigError
from dflow.evaluation.streaming import FrameCurves, count_sequences, stream_masks
from dflow.models import build_model
from dflow.output.figures import plot_drift
from dflow.training.task import SegmentationTask
from tests.test_data import write_sequence
from tests.test_streaming import AllTarget, Alternating

MODEL = {"name": "dflow", "colours": ["rgb"], "hidden_channels": [3]}
LOSS = {"name": "bce"}
OPTIM = {"name": "adam", "lr": 0.01}


class Frames(ClipDataset):
    def __init__(self, sequences, clip_len, clip_stride=1):
        super().__init__(clip_len, clip_stride)
        for s in sequences:
            self.add_sequence(s)


def sequence(n: int, labelled: list[int] | None, seed: int = 0, size=(6, 8)) -> DecodedSequence:
    rng = np.random.default_rng(seed)
    flags = None if labelled is None else np.isin(np.arange(n), labelled)
    frames = rng.integers(0, 255, (n, *size, 3), dtype=np.uint8)
    return DecodedSequence("s", frames, rng.random((n, *size)) < 0.5, labelled=flags)


def test_clips_end_where_they_can_be_scored_and_streams_keep_every_clip():
    data = Frames([sequence(12, [0, 5, 10])], clip_len=3)
    assert data.sparse
    assert [end for _, end in data.clips] == [5, 10]  # a window is scored by its last frame
    data.clip_stride = 3
    data.clip_masks = "every"  # rebuilt: those of the ends 2, 5, 8, 11 whose clip holds a labelled frame
    assert [end for _, end in data.clips] == [2, 5, 11]
    data.lengthen_clips(3, 1)
    assert [end for _, end in data.clips] == [2, 5, 6, 7, 10, 11]
    clip, mask, info = data[1]  # frames 3..5: only the last carries a label
    assert mask.shape == (3, 1, 6, 8) and info["labelled"].tolist() == [False, False, True]
    data.streamed = True  # stream batches run through every frame, labelled or not
    assert [end for _, end in data.clips] == list(range(2, 12))
    _, _, info = data[(0, 7, True)]
    assert info == {"start": True, "first": 0, "labelled": info["labelled"]}
    assert info["labelled"].tolist() == [True, False, False]
    full = Frames([sequence(12, None)], clip_len=3)
    assert not full.sparse and len(full[0]) == 2  # fully labelled items keep their shape


def test_keeping_every_nth_label_thins_each_sequence_from_its_first_frame():
    data = Frames([sequence(12, None), sequence(7, None, seed=1)], clip_len=2)
    data.keep_labels_every(5)
    assert np.flatnonzero(data.sequences[0].is_labelled).tolist() == [0, 5, 10]
    assert np.flatnonzero(data.sequences[1].is_labelled).tolist() == [0, 5]
    assert [(s, end) for s, end in data.clips] == [(0, 5), (0, 10), (1, 5)]
    with pytest.raises(ConfigError, match="data.train_label_every.*>= 1"):
        data.keep_labels_every(0)


def test_the_loss_is_taken_on_the_labelled_frames_only():
    torch.manual_seed(0)
    task = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every")
    task.log = lambda *a, **k: None  # no trainer to log to
    clip, masks = torch.rand(2, 4, 3, 5, 7), (torch.rand(2, 4, 1, 5, 7) > 0.5).float()
    labelled = torch.tensor([[False, True, False, True], [True, False, False, False]])
    loss = task.training_step((clip, masks, {"labelled": labelled}), 0)
    logits, _ = task.net.forward_clip(clip)
    torch.testing.assert_close(loss, F.binary_cross_entropy_with_logits(logits[labelled], masks[labelled]))
    other = torch.where(labelled[..., None, None, None], masks, 1 - masks)  # what an unlabelled frame holds
    torch.testing.assert_close(task.training_step((clip, other, {"labelled": labelled}), 0), loss)
    nothing = task.training_step((clip, masks, {"labelled": torch.zeros_like(labelled)}), 0)
    nothing.backward()
    grads = [p.grad for p in task.net.parameters()]
    assert nothing.item() == 0.0 and all(g is not None and not g.any() for g in grads)
    # a stream batch: the warm-up and the labels both rule a frame out
    warm = SegmentationTask(MODEL, LOSS, OPTIM, supervise="every", warmup=2)
    info = {"start": torch.tensor([True, False]), "first": torch.tensor([0, 4]), "labelled": labelled}
    with torch.no_grad():
        _, _, supervised = warm._train_logits((clip, masks, info))
    assert supervised.tolist() == [[False, False, False, True], [True, False, False, False]]


def test_streaming_scores_the_labelled_frames_with_the_state_run_through_the_others():
    """Oracle: the masks streamed over the whole sequence, scored by hand on its labelled frames.
    The same frames scored as a sequence of their own (the unlabelled ones cut out) differ: the
    state did run through the frames in between."""
    torch.manual_seed(0)
    net = build_model(**MODEL)
    with torch.no_grad():
        net.decoder.bias.fill_(0.3)  # a mask neither empty nor full, so the Dice is not degenerate
    full = sequence(16, None, size=(12, 16))
    keep = [2, 7, 11, 15]
    sparse = DecodedSequence("s", full.frames, full.masks, labelled=np.isin(np.arange(16), keep))
    counts = count_sequences(net, [sparse])
    preds = torch.stack(list(stream_masks(net, full.frames))).numpy()
    target = np.asarray(full.masks)[keep]
    tp = float((preds[keep] & target).sum())
    expected = 2 * tp / (preds[keep].sum() + target.sum())
    assert counts.metrics()["dice_stream"] == pytest.approx(expected)
    assert counts.pairs == 15  # agreement needs no label: every consecutive pair
    assert counts.pixels == len(keep) * 12 * 16
    cut = DecodedSequence("s", full.frames[keep], full.masks[keep])
    assert count_sequences(net, [cut]).metrics()["dice_stream"] != pytest.approx(expected)


def test_the_drift_curves_count_every_streamed_frame_and_score_the_labelled_ones(tmp_path, monkeypatch):
    """stream_drift.csv and .png on a sequence labelled every 5th frame. Oracle, worked out by hand:
    Alternating's state after frame t is t + 1 (its RMS) and it predicts the target on even frames
    only; AllTarget scores 1.0 on every fully labelled frame, so its running mean is 1.0 throughout
    (an index without a label has no Dice: it is not a 0)."""
    import matplotlib.pyplot as plt

    n = 12
    labelled = np.arange(n) % 5 == 0
    full = DecodedSequence("s", np.zeros((n, 4, 6, 3), np.uint8), np.ones((n, 4, 6), bool), labelled=labelled)
    curves = FrameCurves()
    count_sequences(Alternating(), [full], curves=curves)
    rows = curves.rows()
    assert [r["sequences"] for r in rows] == [1] * n  # the sequence reaches every frame index
    assert [r["state_rms"] for r in rows] == pytest.approx([t + 1 for t in range(n)])
    dice = np.array([r["dice"] for r in rows])
    assert np.isnan(dice[~labelled]).all() and dice[labelled].tolist() == [1.0, 0.0, 1.0]  # frames 0, 5, 10

    curves = FrameCurves()
    count_sequences(AllTarget(), [full], curves=curves)
    drawn = []
    monkeypatch.setattr(plt, "close", drawn.append)  # keep the figure to read its curve
    plot_drift({"all": curves.rows()}, tmp_path / "stream_drift.png")
    top = drawn[0].axes[0]
    assert top.lines[0].get_ydata().tolist() == pytest.approx([1.0] * (n - 4))  # 5-frame windows
    monkeypatch.undo()
    plt.close(drawn[0])


def test_each_sequences_row_counts_every_frame_streamed_as_metrics_json_does_and_its_labelled_ones():
    """stream_sequences.csv's frames is the sequence's length, as stream_frames counts it in
    metrics.json; labelled_frames and the Dice are its labelled frames'. Oracle, by hand:
    Alternating predicts the all-target label on frames 0 and 10 of the labelled 0, 5, 10:
    2 TP / (2 TP + FN) = 2 * 48 / (96 + 24), predicted on 2/3 of their pixels."""
    n = 12
    masks = np.ones((n, 4, 6), bool)
    full = DecodedSequence("s", np.zeros((n, 4, 6, 3), np.uint8), masks, exact=masks, labelled=np.arange(n) % 5 == 0)
    curves = FrameCurves()
    counts = count_sequences(Alternating(), [full], curves=curves)
    (row,) = curves.sequence_rows()
    assert row["frames"] == counts.metrics()["stream_frames"] == n
    assert row["labelled_frames"] == 3
    assert row["dice"] == row["dice_exact"] == pytest.approx(0.8)  # every labelled frame has its exact label
    assert (row["field_predicted"], row["field_labelled"]) == pytest.approx((2 / 3, 1.0))


def test_an_spl_folder_with_unlabelled_frames_decodes_them_and_scores_the_labelled(tmp_path):
    root = tmp_path / "spl"
    for k in range(5):
        write_sequence(root, f"seq_{k}", n_frames=8)
    for k in range(5):
        for i in (1, 2, 3, 5, 6):
            (root / f"seq_{k}" / "labels" / f"{i:05d}.png").unlink()
    for cache in ("memory", "disk"):
        val = SPLFolder(root, split="val", clip_len=2, width=64, height=48, cache=cache, cache_dir=tmp_path / "c")
        seq = val.sequences[0]
        assert np.flatnonzero(seq.is_labelled).tolist() == [0, 4, 7]
        assert [end for _, end in val.clips] == [4, 7]
        assert not seq.masks[1].any() and seq.masks[4][:, : 4 * 5].all()  # frame 4's label: columns < 20
        assert (seq.frames[2] != 0).all()  # an unlabelled frame is decoded all the same
