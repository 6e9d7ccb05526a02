"""Losses against values worked out by hand."""

from __future__ import annotations

import math

import pytest
import torch

from dflow.losses import build_loss
from dflow.registry import LOSSES

# two pixels: p = 0.8 on a target pixel, p = 0.4 on a background pixel
PROBS = torch.tensor([0.8, 0.4]).view(1, 1, 1, 2)
LOGITS = torch.logit(PROBS)
TARGET = torch.tensor([1.0, 0.0]).view(1, 1, 1, 2)


def test_registered_losses():
    assert {"bce", "focal", "dice"} <= set(LOSSES.names())


def test_bce_by_hand():
    expected = -(math.log(0.8) + math.log(0.6)) / 2
    assert build_loss("bce")(LOGITS, TARGET).item() == pytest.approx(expected, rel=1e-6)
    assert build_loss("bce", from_logits=False)(PROBS, TARGET).item() == pytest.approx(expected, rel=1e-6)
    weighted = -(3 * math.log(0.8) + math.log(0.6)) / 2
    assert build_loss("bce", pos_weight=3.0)(LOGITS, TARGET).item() == pytest.approx(weighted, rel=1e-6)
    assert build_loss("bce", from_logits=False, pos_weight=3.0)(PROBS, TARGET).item() == pytest.approx(
        weighted, rel=1e-6
    )


def test_focal_by_hand():
    # target pixel: p_t = 0.8, alpha_t = 0.25; background pixel: p_t = 0.6, alpha_t = 0.75; gamma = 2
    pos = -0.25 * (1 - 0.8) ** 2 * math.log(0.8)
    neg = -0.75 * (1 - 0.6) ** 2 * math.log(0.6)
    loss = build_loss("focal", alpha=0.25, gamma=2.0)
    assert loss(LOGITS, TARGET).item() == pytest.approx((pos + neg) / 2, rel=1e-6)
    assert build_loss("focal", reduction="sum")(LOGITS, TARGET).item() == pytest.approx(pos + neg, rel=1e-6)
    per_pixel = build_loss("focal", reduction="none")(LOGITS, TARGET).flatten()
    torch.testing.assert_close(per_pixel, torch.tensor([pos, neg]), rtol=1e-6, atol=0)
    assert build_loss("focal", from_logits=False)(PROBS, TARGET).item() == pytest.approx((pos + neg) / 2, rel=1e-6)
    # a gamma that is not a whole number: (1 - p_t) ** 1.5
    half = (-0.25 * 0.2**1.5 * math.log(0.8) - 0.75 * 0.4**1.5 * math.log(0.6)) / 2
    assert build_loss("focal", alpha=0.25, gamma=1.5)(LOGITS, TARGET).item() == pytest.approx(half, rel=1e-6)


def test_focal_reduces_to_bce():
    bce = build_loss("bce")(LOGITS, TARGET)
    assert build_loss("focal", alpha=None, gamma=0.0)(LOGITS, TARGET).item() == pytest.approx(bce.item(), rel=1e-6)
    assert build_loss("focal", alpha=0.5, gamma=0.0)(LOGITS, TARGET).item() == pytest.approx(bce.item() / 2, rel=1e-6)


def test_focal_is_stable_for_confident_logits():
    logits = torch.tensor([60.0, -60.0]).view(1, 1, 1, 2)
    value = build_loss("focal")(logits, TARGET)
    assert torch.isfinite(value) and value.item() == pytest.approx(0.0, abs=1e-12)


def test_dice_by_hand():
    # soft Dice: (2 * 0.8 + 1) / (1.2 + 1 + 1) with smooth = 1
    expected = 1 - (2 * 0.8 + 1) / (0.8 + 0.4 + 1 + 1)
    assert build_loss("dice")(LOGITS, TARGET).item() == pytest.approx(expected, rel=1e-6)
    assert build_loss("dice", smooth=0.0)(LOGITS, TARGET).item() == pytest.approx(1 - 1.6 / 2.2, rel=1e-6)
    per_image = build_loss("dice", reduction="none")(LOGITS.repeat(3, 1, 1, 1), TARGET.repeat(3, 1, 1, 1))
    assert per_image.shape == (3,)


def test_dice_is_one_value_per_image_by_hand():
    # image 0: the two pixels above; image 1: p = 0.3 on background, p = 0.9 on target. smooth = 1
    probs = torch.tensor([[0.8, 0.4], [0.3, 0.9]]).view(2, 1, 1, 2)
    target = torch.tensor([[1.0, 0.0], [0.0, 1.0]]).view(2, 1, 1, 2)
    per_image = [1 - (2 * 0.8 + 1) / (0.8 + 0.4 + 1 + 1), 1 - (2 * 0.9 + 1) / (0.3 + 0.9 + 1 + 1)]
    loss = build_loss("dice", from_logits=False, reduction="none")(probs, target)
    torch.testing.assert_close(loss, torch.tensor(per_image), rtol=1e-6, atol=0)
    mean = build_loss("dice", from_logits=False)(probs, target).item()
    assert mean == pytest.approx(sum(per_image) / 2, rel=1e-6)


def test_losses_backpropagate():
    for name in ("bce", "focal", "dice"):
        logits = LOGITS.clone().requires_grad_()
        build_loss(name)(logits, TARGET).backward()
        assert logits.grad[0, 0, 0, 0] < 0 < logits.grad[0, 0, 0, 1]  # raise the target, lower the background


@pytest.mark.parametrize(
    "name, kwargs, match",
    [
        ("bce", {"reduction": "avg"}, "reduction"),
        ("focal", {"alpha": 2.0}, "alpha"),
        ("focal", {"gamma": -1.0}, "gamma"),
        ("dice", {"smooth": -1.0}, "smooth"),
    ],
)
def test_bad_loss_arguments(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_loss(name, **kwargs)


def test_combined_losses_are_the_weighted_sums_of_their_parts_by_hand(compose_config):
    """loss=dice_focal and loss=dice_bce: Dice + focal and Dice + BCE on the two pixels above,
    each part worked out by hand; other weights scale the parts."""
    from dflow.config import plain

    dice = 1 - (2 * 0.8 + 1) / (0.8 + 0.4 + 1 + 1)
    focal = -(0.25 * 0.2**2 * math.log(0.8) + 0.75 * 0.4**2 * math.log(0.6)) / 2
    bce = -(math.log(0.8) + math.log(0.6)) / 2
    for config, expected in (("dice_focal", dice + focal), ("dice_bce", dice + bce)):
        kwargs = plain(compose_config([f"loss={config}"]).loss)
        loss = build_loss(kwargs.pop("name"), **kwargs)
        assert loss(LOGITS, TARGET).item() == pytest.approx(expected, rel=1e-6)
    weighted = build_loss("combined", terms=[{"name": "dice", "weight": 0.3}, {"name": "bce", "weight": 2.0}])
    assert weighted(LOGITS, TARGET).item() == pytest.approx(0.3 * dice + 2.0 * bce, rel=1e-6)
    on_probs = build_loss("combined", terms=[{"name": "dice"}, {"name": "bce"}], from_logits=False)
    assert on_probs(PROBS, TARGET).item() == pytest.approx(dice + bce, rel=1e-6)
    with pytest.raises(ValueError, match=r"loss.terms\[1\] names no loss"):
        build_loss("combined", terms=[{"name": "dice"}, {"weight": 1.0}])
    with pytest.raises(ValueError, match=r"terms\[0\] \(focal\) takes no key alpah; its keys: weight, alpha, gamma"):
        build_loss("combined", terms=[{"name": "focal", "alpah": 0.5}])
    with pytest.raises(ValueError, match="reduces each term to one value"):
        build_loss("combined", terms=[{"name": "dice"}], reduction="none")


def test_a_class_balanced_focal_alpha_comes_from_the_training_labels():
    """loss.alpha=balanced: 1 - the target's share of the training split's label pixels, worked out
    by dflow.train (here on two hand-made sequences: 3 + 1 target pixels of 16), in a combined
    loss's terms too; the loss itself takes only the number."""
    import numpy as np

    from dflow.data.clips import DecodedSequence
    from dflow.training.plan import resolved_loss
    from dflow.training.validate import validate

    masks_a, masks_b = np.zeros((2, 2, 2), bool), np.zeros((2, 2, 2), bool)
    masks_a[0, 0, :] = True
    masks_a[1, 0, 0] = True
    masks_b[1, 1, 1] = True
    frames = np.zeros((2, 2, 2, 3), np.uint8)

    class TrainSplit:
        sequences = [DecodedSequence("a", frames, masks_a), DecodedSequence("b", frames, masks_b)]

    class Data:
        def dataset(self, split):
            assert split == "train"  # never val or test
            return TrainSplit()

    assert resolved_loss({"name": "focal", "alpha": "balanced", "gamma": 2.0}, Data())["alpha"] == 1 - 4 / 16
    combined = {"name": "combined", "terms": [{"name": "dice"}, {"name": "focal", "alpha": "balanced"}]}
    assert resolved_loss(combined, Data())["terms"] == [{"name": "dice"}, {"name": "focal", "alpha": 0.75}]
    assert resolved_loss({"name": "focal", "alpha": 0.25}, None) == {"name": "focal", "alpha": 0.25}  # untouched
    with pytest.raises(ValueError, match="worked out from the training labels by dflow.train"):
        build_loss("focal", alpha="balanced")
    from tests.test_validate import composed, error_of

    validate(composed(["loss=focal", "loss.alpha=balanced"]), "train")  # a valid value of the key
    assert error_of(["loss=focal", "loss.alpha=even"]).key == "loss.alpha"
