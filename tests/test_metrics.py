"""Silhouette equals scikit-learn's; the quality callback's IoU, exact Dice and temporal agreement
equal scikit-learn's scores and values worked out by hand."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from sklearn.metrics import f1_score, jaccard_score, silhouette_score

from dflow.callbacks import SegmentationQuality
from dflow.evaluation.metrics import SilhouetteScore, mask_agreement, sample_pixels, silhouette_scores


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_silhouette_equals_sklearn(seed):
    g = torch.Generator().manual_seed(seed)
    features = torch.rand(4, 200, 3, generator=g, dtype=torch.float64)
    labels = torch.rand(4, 200, generator=g) > torch.tensor([[0.2], [0.5], [0.8], [0.97]])
    scores, valid = silhouette_scores(features, labels)
    assert valid.all()
    for i in range(4):
        assert scores[i].item() == pytest.approx(silhouette_score(features[i].numpy(), labels[i].numpy()), abs=1e-12)


def test_silhouette_with_a_lone_pixel_in_a_cluster_equals_sklearn():
    features = torch.rand(1, 50, 3, dtype=torch.float64)
    labels = torch.zeros(1, 50, dtype=torch.bool)
    labels[0, 7] = True  # s = 0 for the lone pixel, as scikit-learn defines it
    scores, valid = silhouette_scores(features, labels)
    assert valid.item()
    assert scores.item() == pytest.approx(silhouette_score(features[0].numpy(), labels[0].numpy()), abs=1e-12)


def test_silhouette_of_well_separated_clusters_by_hand():
    # two points at 0 and two at 1 (1-D): a = 0, b = 1 for all, so s = 1
    features = torch.tensor([[[0.0], [0.0], [1.0], [1.0]]], dtype=torch.float64)
    labels = torch.tensor([[True, True, False, False]])
    assert silhouette_scores(features, labels)[0].item() == pytest.approx(1.0)


def test_one_class_masks_are_counted_not_averaged():
    metric = SilhouetteScore(sample_size=64, seed=0)
    frames = torch.rand(3, 3, 16, 16)
    masks = torch.zeros(3, 16, 16, dtype=torch.bool)
    masks[0, :8] = True  # two classes
    masks[2] = True  # one class (all target); masks[1] is all background
    metric.update(frames, masks)
    result = metric.compute()
    assert result["silhouette_images"] == 1 and result["silhouette_one_class"] == 2
    index = sample_pixels(16, 16, 64, torch.Generator().manual_seed(0))
    features = frames[0].flatten(1).T[index].numpy()
    assert result["silhouette"] == pytest.approx(
        silhouette_score(features, masks[0].flatten()[index].numpy()), abs=1e-6
    )


def test_silhouette_on_every_pixel_when_the_sample_covers_the_image():
    frames = torch.rand(2, 3, 8, 8)
    masks = frames[:, 1] > 0.5  # a mask that follows the green channel
    metric = SilhouetteScore(sample_size=10_000)
    metric.update(frames, masks)
    expected = np.mean([silhouette_score(frames[i].flatten(1).T.numpy(), masks[i].flatten().numpy()) for i in range(2)])
    assert metric.compute()["silhouette"] == pytest.approx(expected, abs=1e-6)


def test_silhouette_sample_is_seeded():
    frames, masks = torch.rand(2, 3, 40, 40), torch.rand(2, 40, 40) > 0.5
    results = []
    for _ in range(2):
        metric = SilhouetteScore(sample_size=100, seed=3)
        metric.update(frames, masks)
        results.append(metric.compute()["silhouette"])
    assert results[0] == results[1]


def test_mask_agreement_by_hand():
    a = torch.tensor([[[1, 1], [0, 0]]], dtype=torch.bool)
    b = torch.tensor([[[1, 0], [0, 1]]], dtype=torch.bool)
    assert mask_agreement(a, b).item() == pytest.approx(0.5)


class FakeModule:
    logit_threshold = 0.0

    def __init__(self):
        self.logged: dict[str, float] = {}

    def log(self, name, value, **kwargs):
        self.logged[name] = value


def test_quality_callback_against_sklearn_and_by_hand():
    g = torch.Generator().manual_seed(0)
    callback = SegmentationQuality(sample_size=32, seed=0)
    trainer = SimpleNamespace(sanity_checking=False, testing=True, world_size=1)
    module = FakeModule()
    callback.on_test_epoch_start(trainer, module)
    preds, labels, exacts = [], [], []
    # two batches of clips: sequence 0 ends 3, 4 | 5; sequence 1 ends 3
    for sequences, ends in (([0, 0], [3, 4]), ([0, 1], [5, 3])):
        clip = torch.rand(2, 4, 3, 12, 16, generator=g)
        mask = (torch.rand(2, 1, 12, 16, generator=g) > 0.4).float()
        exact = (torch.rand(2, 1, 12, 16, generator=g) > 0.4).float()
        logits = torch.randn(2, 1, 12, 16, generator=g)
        info = {"sequence": torch.tensor(sequences), "end": torch.tensor(ends), "exact": exact}
        callback.on_test_batch_end(trainer, module, {"logits": logits}, (clip, mask, info), 0)
        preds.append(logits > 0)
        labels.append(mask.bool())
        exacts.append(exact.bool())
    callback.on_test_epoch_end(trainer, module)
    pred, label, exact = torch.cat(preds), torch.cat(labels), torch.cat(exacts)
    assert module.logged["test/iou"] == pytest.approx(jaccard_score(label.flatten(), pred.flatten()))
    assert module.logged["test/dice_exact"] == pytest.approx(f1_score(exact.flatten(), pred.flatten()))
    # consecutive clips of a sequence: (0: 3 -> 4) and (0: 4 -> 5); sequence 1 starts afresh
    expected = np.mean([(pred[0] == pred[1]).float().mean(), (pred[1] == pred[2]).float().mean()])
    assert module.logged["test/temporal_agreement"] == pytest.approx(float(expected))
    expected_labels = np.mean([(label[0] == label[1]).float().mean(), (label[1] == label[2]).float().mean()])
    assert module.logged["test/label_temporal_agreement"] == pytest.approx(float(expected_labels))
    assert module.logged["test/silhouette_images"] + module.logged["test/silhouette_one_class"] == 4


class ThreadStrategy:
    """Two 'processes' as two threads: all_gather and a summing reduce across them, as
    torch.distributed would do."""

    root_device = torch.device("cpu")

    def __init__(self, rank: int, shared: dict):
        self.rank, self.shared = rank, shared

    def _exchange(self, tensor):
        barrier, slots = self.shared["barrier"], self.shared["slots"]
        slots[self.rank] = tensor.clone()
        barrier.wait()
        gathered = torch.stack([slots[r] for r in sorted(slots)])
        barrier.wait()  # everyone has read before the next exchange writes
        return gathered

    def all_gather(self, tensor):
        return self._exchange(tensor)

    def reduce(self, tensor, reduce_op="sum"):
        assert reduce_op == "sum"
        return self._exchange(tensor).sum(0)


def test_quality_over_two_processes_equals_one_process():
    """The split's clips in two contiguous shares, scored by two callbacks that sync: the same
    IoU, Dice against exact labels, silhouette (each frame scored on its own pixels) and temporal
    agreement (the pair across the boundary included) as one callback over everything."""
    import threading

    g = torch.Generator().manual_seed(1)
    batches = []
    for sequences, ends in (([0, 0], [3, 4]), ([0, 0], [5, 6]), ([0, 1], [7, 3]), ([1, 1], [4, 5])):
        clip = torch.rand(2, 4, 3, 12, 16, generator=g)
        mask = (torch.rand(2, 1, 12, 16, generator=g) > 0.4).float()
        exact = (torch.rand(2, 1, 12, 16, generator=g) > 0.4).float()
        logits = torch.randn(2, 1, 12, 16, generator=g)
        info = {"sequence": torch.tensor(sequences), "end": torch.tensor(ends), "exact": exact}
        batches.append(({"logits": logits}, (clip, mask, info)))

    def score(callback, trainer, module, share):
        callback.on_test_epoch_start(trainer, module)
        for outputs, batch in share:
            callback.on_test_batch_end(trainer, module, outputs, batch, 0)
        callback.on_test_epoch_end(trainer, module)

    one = FakeModule()
    score(
        SegmentationQuality(sample_size=32, seed=0),
        SimpleNamespace(sanity_checking=False, testing=True, world_size=1),
        one,
        batches,
    )
    shared = {"barrier": threading.Barrier(2), "slots": {}}
    modules = [FakeModule(), FakeModule()]
    threads = [
        threading.Thread(
            target=score,
            args=(
                SegmentationQuality(sample_size=32, seed=0),
                SimpleNamespace(
                    sanity_checking=False, testing=True, world_size=2, strategy=ThreadStrategy(rank, shared)
                ),
                modules[rank],
                batches[2 * rank : 2 * rank + 2],  # the boundary falls inside sequence 0 (ends 6 | 7)
            ),
        )
        for rank in range(2)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    for rank in range(2):
        assert modules[rank].logged.keys() == one.logged.keys()
        for name, value in one.logged.items():
            assert modules[rank].logged[name] == pytest.approx(value, rel=1e-12, abs=1e-12), name
    assert one.logged["test/silhouette_images"] + one.logged["test/silhouette_one_class"] == 8
    # the pairs by hand: sequence 0 ends 3-4, 4-5, 5-6, 6-7 (across the shares), sequence 1 3-4, 4-5
    pred = torch.cat([outputs["logits"] > 0 for outputs, _ in batches])
    pairs = [(0, 1), (1, 2), (2, 3), (3, 4), (5, 6), (6, 7)]
    agreement = [float((pred[a] == pred[b]).float().mean()) for a, b in pairs]
    assert one.logged["test/temporal_agreement"] == pytest.approx(np.mean(agreement))
    assert np.mean(agreement) != pytest.approx(np.mean(agreement[:3] + agreement[4:]))  # the boundary counts
