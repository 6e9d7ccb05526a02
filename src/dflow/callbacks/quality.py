"""SegmentationQuality: IoU, silhouette, Dice against exact labels and temporal agreement at validation and test."""

from __future__ import annotations

from typing import Annotated

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback
from torch import Tensor

from dflow.config.schema import Range
from dflow.evaluation.metrics import SilhouetteScore, mask_agreement


def _stage(trainer: L.Trainer) -> str:
    return "test" if trainer.testing else "val"


class SegmentationQuality(Callback):
    """At validation and test: IoU, the silhouette score, Dice against exact labels where the data
    set has them, and temporal agreement, logged as `<split>/<name>`.

    - iou: |P & T| / |P | T| pooled over the split's pixels, like Dice.
    - silhouette: mean over images of the predicted mask's silhouette in `features` colour
      space, on `sample_size` seeded pixels per image (`dflow.evaluation.metrics`); images whose mask has
      one class are counted in silhouette_one_class instead.
    - dice_exact: Dice against the exact labels (the synthetic sets write them).
    - temporal_agreement: mean fraction of pixels on which the predictions for two consecutive
      clips of a sequence agree (clips `data.eval_clip_stride` frames apart), next to
      label_temporal_agreement, the same figure for the labels.

    Under DDP each process sees one contiguous share of the split; the sums are added up over the
    processes, and the pair of clips at each boundary between two shares is counted too, so the
    figures are those one process would give.
    """

    def __init__(
        self, sample_size: Annotated[int, Range(2)] = 1024, features: str = "rgb", seed: Annotated[int, Range(0)] = 0
    ):
        self.silhouette = SilhouetteScore(sample_size, features, seed)
        self.reset()

    def reset(self) -> None:
        self.silhouette.reset()
        self.counts = {"tp": 0, "fp": 0, "fn": 0, "exact_tp": 0, "exact_fp": 0, "exact_fn": 0}
        self.has_exact = False
        self.agreement = {"pred": 0.0, "label": 0.0, "pairs": 0}
        self.first: tuple[int, int, Tensor, Tensor] | None = None  # this process's first clip
        self.previous: tuple[int, int, Tensor, Tensor] | None = None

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
            self.has_exact = True
            self._count(pred, info["exact"].bool(), "exact_")
        keys = None
        if "sequence" in info:  # the frame's place in the data set picks its silhouette pixels
            keys = [int(q) * 1_000_003 + int(e) for q, e in zip(info["sequence"], info["end"], strict=True)]
        self.silhouette.update(clip[:, -1], pred, keys)
        if "sequence" in info:
            self._agreement(info["sequence"].tolist(), info["end"].tolist(), pred, target)

    on_test_batch_end = on_validation_batch_end

    def _count(self, pred: Tensor, target: Tensor, prefix: str) -> None:
        self.counts[f"{prefix}tp"] += int((pred & target).sum())
        self.counts[f"{prefix}fp"] += int((pred & ~target).sum())
        self.counts[f"{prefix}fn"] += int((~pred & target).sum())

    def _agreement(self, sequences: list[int], ends: list[int], pred: Tensor, target: Tensor) -> None:
        for i, (sequence, end) in enumerate(zip(sequences, ends, strict=True)):
            if self.previous is not None and self.previous[0] == sequence and self.previous[1] < end:
                self.agreement["pred"] += float(mask_agreement(self.previous[2][None], pred[i][None]))
                self.agreement["label"] += float(mask_agreement(self.previous[3][None], target[i][None]))
                self.agreement["pairs"] += 1
            self.previous = (sequence, end, pred[i], target[i])
            if self.first is None:
                self.first = self.previous

    def _pair(self, earlier: tuple, later: tuple) -> tuple[float, float, int]:
        if earlier[0] == later[0] and earlier[1] < later[1]:
            pred = float(mask_agreement(earlier[2][None], later[2][None]))
            return pred, float(mask_agreement(earlier[3][None], later[3][None])), 1
        return 0.0, 0.0, 0

    def sync(self, trainer) -> None:
        """Add up the other processes' sums, and count the clip pairs that straddle two shares."""
        if trainer is None or trainer.world_size <= 1:
            return
        strategy = trainer.strategy
        names = list(self.counts)
        sums = torch.tensor(
            [float(self.counts[k]) for k in names]
            + [self.agreement["pred"], self.agreement["label"], float(self.agreement["pairs"])]
            + [self.silhouette.total, float(self.silhouette.images), float(self.silhouette.one_class)]
            + [float(self.has_exact)],
            dtype=torch.float64,
            device=strategy.root_device,
        )
        # the first and last clip of each share, gathered in rank order, give the boundary pairs
        ends = []
        for item in (self.first, self.previous):
            if item is None:
                ends.append((torch.tensor([-1.0, -1.0], dtype=torch.float64), None, None))
            else:
                ends.append((torch.tensor([float(item[0]), float(item[1])], dtype=torch.float64), item[2], item[3]))
        shape = next((e[1].shape for e in ends if e[1] is not None), None)
        own_shape = torch.tensor(list(shape) if shape is not None else [0, 0, 0])
        shapes = strategy.all_gather(own_shape.to(strategy.root_device))
        mask_shape = tuple(int(v) for v in shapes.max(0).values.tolist())

        def packed(end):
            mask = torch.zeros((2, *mask_shape), dtype=torch.uint8)
            if end[1] is not None:
                mask[0], mask[1] = end[1].cpu(), end[2].cpu()
            return mask

        places = strategy.all_gather(torch.stack([e[0] for e in ends]).to(strategy.root_device)).cpu()
        masks = strategy.all_gather(torch.stack([packed(e) for e in ends]).to(strategy.root_device)).cpu()
        total = strategy.reduce(sums, reduce_op="sum").cpu()
        extra = [0.0, 0.0, 0]
        for rank in range(trainer.world_size - 1):
            last, first = places[rank, 1], places[rank + 1, 0]
            if last[0] < 0 or first[0] < 0:
                continue
            earlier = (int(last[0]), int(last[1]), masks[rank, 1, 0].bool(), masks[rank, 1, 1].bool())
            later = (int(first[0]), int(first[1]), masks[rank + 1, 0, 0].bool(), masks[rank + 1, 0, 1].bool())
            for j, value in enumerate(self._pair(earlier, later)):
                extra[j] += value
        values = total.tolist()
        self.counts = {k: int(round(v)) for k, v in zip(names, values[: len(names)], strict=True)}
        rest = values[len(names) :]
        self.agreement = {
            "pred": rest[0] + extra[0],
            "label": rest[1] + extra[1],
            "pairs": int(round(rest[2])) + extra[2],
        }
        self.silhouette.total, self.silhouette.images, self.silhouette.one_class = rest[3], int(rest[4]), int(rest[5])
        self.has_exact = rest[6] > 0

    def compute(self) -> dict[str, float]:
        c = self.counts
        union = c["tp"] + c["fp"] + c["fn"]
        metrics = {"iou": c["tp"] / union if union else float("nan")}
        metrics.update(self.silhouette.compute())
        if self.has_exact:
            denominator = 2 * c["exact_tp"] + c["exact_fp"] + c["exact_fn"]
            metrics["dice_exact"] = 2 * c["exact_tp"] / denominator if denominator else float("nan")
        pairs = self.agreement["pairs"]
        if pairs:
            metrics["temporal_agreement"] = self.agreement["pred"] / pairs
            metrics["label_temporal_agreement"] = self.agreement["label"] / pairs
        return metrics

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        self.sync(trainer)
        for name, value in self.compute().items():
            # the same value in every process after sync(); sync_dist keeps Lightning's epoch-end
            # reduction (a mean of equal values) in step with the other processes
            pl_module.log(f"{_stage(trainer)}/{name}", float(value), sync_dist=True)

    on_test_epoch_end = on_validation_epoch_end
