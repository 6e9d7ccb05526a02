"""SegmentationQuality: IoU, silhouette, Dice against exact labels and temporal agreement at validation and test."""

from __future__ import annotations

from typing import Annotated

import torch
from lightning.pytorch.callbacks import Callback
from torch import Tensor
from torchmetrics import Metric

from dflow.config.schema import Range
from dflow.evaluation.metrics import SilhouetteScore, mask_agreement


def _pair(earlier: tuple, later: tuple) -> dict[str, float]:
    """Two clips' agreement sums, where the later one follows the earlier in its sequence."""
    if earlier[0] == later[0] and earlier[1] < later[1]:
        return {
            "agreement": float(mask_agreement(earlier[2][None], later[2][None])),
            "label_agreement": float(mask_agreement(earlier[3][None], later[3][None])),
            "pairs": 1,
        }
    return {}


class QualitySums(Metric):
    """The sums the quality figures are made of; torchmetrics adds them up over the processes."""

    full_state_update = False
    NAMES = ("tp", "fp", "fn", "exact_tp", "exact_fp", "exact_fn", "exact_clips", "agreement", "label_agreement")
    NAMES += ("pairs", "silhouette_total", "silhouette_images", "silhouette_one_class")

    def __init__(self):
        super().__init__()
        for name in self.NAMES:
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, **values: float) -> None:
        for name, value in values.items():
            setattr(self, name, getattr(self, name) + float(value))

    def compute(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in self.NAMES}


class SegmentationQuality(Callback):
    """At validation and test: IoU, silhouette, Dice against exact labels where the data set has them,
    and temporal agreement, logged as `<split>/<name>` (definitions: docs/evaluation.md#the-metrics).
    Under DDP the sums (`QualitySums`) are added over the processes and the pair of clips at each
    boundary between two shares is counted too, so the figures are those one process would give."""

    def __init__(
        self, sample_size: Annotated[int, Range(2)] = 1024, features: str = "rgb", seed: Annotated[int, Range(0)] = 0
    ):
        self.silhouette = SilhouetteScore(sample_size, features, seed)
        self.sums = QualitySums()
        self.reset()

    def reset(self) -> None:
        self.silhouette.reset()
        self.sums.reset()
        self.first: tuple[int, int, Tensor, Tensor] | None = None  # this process's first clip
        self.previous: tuple[int, int, Tensor, Tensor] | None = None
        self.totals: dict[str, float] = {}

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self.reset()

    on_test_epoch_start = on_validation_epoch_start

    @torch.no_grad()
    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if not isinstance(outputs, dict) or "logits" not in outputs:
            return
        clip, mask = batch[0], batch[1]
        info = batch[2] if len(batch) > 2 else {}
        pred = outputs["logits"].float() > pl_module.logit_threshold  # SegmentationTask's threshold, as a logit
        target = mask.bool()
        self._count(pred, target, "")
        if "exact" in info:
            self.sums.update(exact_clips=pred.shape[0])
            self._count(pred, info["exact"].bool(), "exact_")
        keys = None
        if "sequence" in info:  # the frame's place in the data set picks its silhouette pixels
            keys = [int(q) * 1_000_003 + int(e) for q, e in zip(info["sequence"], info["end"], strict=True)]
            self._agreement(info["sequence"].tolist(), info["end"].tolist(), pred, target)
        self.silhouette.update(clip[:, -1], pred, keys)

    on_test_batch_end = on_validation_batch_end

    def _count(self, pred: Tensor, target: Tensor, prefix: str) -> None:
        found = {"tp": (pred & target).sum(), "fp": (pred & ~target).sum(), "fn": (~pred & target).sum()}
        self.sums.update(**{f"{prefix}{k}": int(v) for k, v in found.items()})

    def _agreement(self, sequences: list[int], ends: list[int], pred: Tensor, target: Tensor) -> None:
        for item in zip(sequences, ends, pred, target, strict=True):  # (sequence, end, pred, target) of a clip
            if self.previous is not None:
                self.sums.update(**_pair(self.previous, item))
            self.previous = item
            if self.first is None:
                self.first = item

    def sync(self, trainer) -> None:
        """The split's sums over every process (torchmetrics), with the clip pairs that straddle
        two processes' shares."""
        self.sums.update(
            silhouette_total=self.silhouette.total,
            silhouette_images=self.silhouette.images,
            silhouette_one_class=self.silhouette.one_class,
        )
        if trainer is None or trainer.world_size <= 1:
            self.totals = self.sums.compute()
            return
        strategy = trainer.strategy
        boundary = self._boundary_pairs(strategy, trainer.world_size)
        self.sums.to(strategy.root_device)

        def gather(tensor, group=None):
            return list(strategy.all_gather(tensor).unbind(0))

        with self.sums.sync_context(dist_sync_fn=gather, distributed_available=lambda: True):
            self.totals = {name: float(getattr(self.sums, name)) for name in QualitySums.NAMES}
        for name, value in boundary.items():
            self.totals[name] += value

    def _boundary_pairs(self, strategy, world_size: int) -> dict[str, float]:
        """The agreement of the clip pairs that straddle two shares (the same in every process).
        Hand-written: such a pair needs the neighbours' masks, which no sum holds."""
        ends = (self.first, self.previous)  # both None in a process without clips
        own_shape = torch.tensor(list(self.first[2].shape) if self.first is not None else [0, 0, 0])
        shapes = strategy.all_gather(own_shape.to(strategy.root_device))
        mask_shape = tuple(int(v) for v in shapes.max(0).values.tolist())

        def packed(end):
            mask = torch.zeros((2, *mask_shape), dtype=torch.uint8)
            if end is not None:
                mask[0], mask[1] = end[2].cpu(), end[3].cpu()
            return mask

        # (-1, -1), the place of no clip, follows nothing in _pair
        own_places = torch.tensor([end[:2] if end is not None else (-1, -1) for end in ends], dtype=torch.float64)
        places = strategy.all_gather(own_places.to(strategy.root_device)).cpu()
        masks = strategy.all_gather(torch.stack([packed(end) for end in ends]).to(strategy.root_device)).cpu()
        found = {"agreement": 0.0, "label_agreement": 0.0, "pairs": 0.0}
        for rank in range(world_size - 1):
            last, first = places[rank, 1], places[rank + 1, 0]
            earlier = (int(last[0]), int(last[1]), masks[rank, 1, 0].bool(), masks[rank, 1, 1].bool())
            later = (int(first[0]), int(first[1]), masks[rank + 1, 0, 0].bool(), masks[rank + 1, 0, 1].bool())
            for name, value in _pair(earlier, later).items():
                found[name] += value
        return found

    def compute(self) -> dict[str, float]:
        c = self.totals or self.sums.compute()
        union = c["tp"] + c["fp"] + c["fn"]
        metrics = {"iou": c["tp"] / union if union else float("nan")}
        images = int(c["silhouette_images"])
        metrics["silhouette"] = c["silhouette_total"] / images if images else float("nan")
        metrics["silhouette_images"], metrics["silhouette_one_class"] = images, int(c["silhouette_one_class"])
        if c["exact_clips"] > 0:
            denominator = 2 * c["exact_tp"] + c["exact_fp"] + c["exact_fn"]
            metrics["dice_exact"] = 2 * c["exact_tp"] / denominator if denominator else float("nan")
        if c["pairs"]:
            metrics["temporal_agreement"] = c["agreement"] / c["pairs"]
            metrics["label_temporal_agreement"] = c["label_agreement"] / c["pairs"]
        return metrics

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        self.sync(trainer)
        split = "test" if trainer.testing else "val"
        for name, value in self.compute().items():
            # the same value in every process after sync(); sync_dist keeps Lightning's epoch-end
            # reduction (a mean of equal values) in step with the other processes
            pl_module.log(f"{split}/{name}", float(value), sync_dist=True)

    on_test_epoch_end = on_validation_epoch_end
