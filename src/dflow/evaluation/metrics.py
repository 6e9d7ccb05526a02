"""Segmentation measures beyond Dice: the silhouette score of a predicted mask, and temporal agreement.

The silhouette (Rousseeuw 1987) is the paper's model-free measure of segmentation consistency; on
the same pixel sample it equals scikit-learn's `silhouette_score`. Definitions:
docs/evaluation.md#the-metrics.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dflow.colour import build_colour


def sample_pixels(height: int, width: int, sample_size: int, generator: torch.Generator) -> Tensor:
    """`sample_size` distinct flat pixel indices (all pixels when the image has fewer)."""
    total = height * width
    if sample_size >= total:
        return torch.arange(total)
    return torch.randperm(total, generator=generator)[:sample_size]


def silhouette_scores(features: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
    """Silhouette per image of samples clustered by a binary label, with euclidean distances.

    features: (B, N, C) float, labels: (B, N) bool -> (scores: (B,) float64, valid: (B,) bool),
    valid where both clusters are present (the score is 0 elsewhere and must not be averaged)."""
    x = features.double()
    target = labels.bool()
    # the direct form: the matrix-product shortcut loses digits against scikit-learn
    distance = torch.cdist(x, x, compute_mode="donot_use_mm_for_euclid_dist")  # (B, N, N)
    ones = target.double()
    zeros = 1.0 - ones
    to_target = (distance @ ones.unsqueeze(-1)).squeeze(-1)  # (B, N): summed distance to target pixels
    to_background = (distance @ zeros.unsqueeze(-1)).squeeze(-1)
    n_target = ones.sum(1, keepdim=True)
    n_background = zeros.sum(1, keepdim=True)
    own_sum = torch.where(target, to_target, to_background)
    other_sum = torch.where(target, to_background, to_target)
    own_n = torch.where(target, n_target, n_background)
    other_n = torch.where(target, n_background, n_target)
    a = own_sum / (own_n - 1).clamp(min=1)
    b = other_sum / other_n.clamp(min=1)
    denominator = torch.maximum(a, b)
    s = torch.where(denominator > 0, (b - a) / denominator.clamp(min=torch.finfo(torch.float64).tiny), 0.0)
    s = torch.where(own_n > 1, s, 0.0)  # scikit-learn: a sample alone in its cluster scores 0
    valid = (n_target.squeeze(1) >= 1) & (n_background.squeeze(1) >= 1)
    return torch.where(valid, s.mean(1), 0.0), valid


class SilhouetteScore:
    """Silhouette of predicted masks over colour features, on a pixel sample seeded by each image's key
    (its place in its data set), so every model and process scores an image on the same pixels.
    update(frames, masks, keys); compute() -> {"silhouette" (nan if no image had two classes),
    "silhouette_images", "silhouette_one_class"}."""

    def __init__(self, sample_size: int = 1024, features: str = "rgb", seed: int = 0):
        if sample_size < 2:
            raise ValueError(f"silhouette sample_size must be >= 2; got {sample_size}")
        self.sample_size, self.seed = int(sample_size), int(seed)
        self.features = build_colour(features)
        self.reset()

    def reset(self) -> None:
        self.generator = torch.Generator().manual_seed(self.seed)
        self.total, self.images, self.one_class = 0.0, 0, 0

    def _generator_for(self, key: int | None) -> torch.Generator:
        if key is None:
            return self.generator
        return torch.Generator().manual_seed((self.seed * 1_000_003 + int(key)) % (2**63))

    @torch.no_grad()
    def update(self, frames: Tensor, masks: Tensor, keys: list[int] | None = None) -> None:
        batch, _, height, width = frames.shape
        features = self.features(frames.float()).flatten(2).transpose(1, 2)  # (B, H*W, C)
        flat_masks = masks.reshape(batch, height * width).bool()
        generators = [self._generator_for(None if keys is None else keys[i]) for i in range(batch)]
        index = torch.stack([sample_pixels(height, width, self.sample_size, g) for g in generators]).to(frames.device)
        sampled = torch.gather(features, 1, index.unsqueeze(-1).expand(-1, -1, features.shape[-1]))
        scores, valid = silhouette_scores(sampled, torch.gather(flat_masks, 1, index))
        self.total += float(scores[valid].sum())
        self.images += int(valid.sum())
        self.one_class += int((~valid).sum())

    def compute(self) -> dict[str, float]:
        mean = self.total / self.images if self.images else float("nan")
        return {"silhouette": mean, "silhouette_images": self.images, "silhouette_one_class": self.one_class}


def mask_agreement(previous: Tensor, current: Tensor) -> Tensor:
    """Fraction of pixels on which two binary masks agree, per image: (B, ...) -> (B,)."""
    return (previous.bool() == current.bool()).flatten(1).double().mean(1)
