"""Clip-consistent augmentation: one draw per clip, geometry shared by frames and mask."""

from __future__ import annotations

import pytest
import torch

from dflow.data.augment import ClipAugment, build_augment, colour_turn

OFF = dict(hflip=0.0, scale=(1.0, 1.0), brightness=0.0, contrast=0.0, gamma=(1.0, 1.0), colour_temperature=0.0)


def rectangle_clip(steps: int = 4, height: int = 24, width: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """Every frame shows the mask itself (grey 0.8 on the target, 0.1 elsewhere)."""
    mask = torch.zeros(1, height, width)
    mask[:, 5:17, 3:13] = 1
    frame = 0.1 + 0.7 * mask.expand(3, height, width)
    return frame.expand(steps, 3, height, width).clone(), mask


def test_all_off_is_identity():
    clip, mask = rectangle_clip()
    out_clip, out_mask = ClipAugment(**OFF)(clip, mask)
    torch.testing.assert_close(out_clip, clip)
    torch.testing.assert_close(out_mask, mask)


def test_one_draw_for_the_whole_clip():
    torch.manual_seed(0)
    augment = ClipAugment()
    for _ in range(10):
        clip, mask = rectangle_clip()
        out, _ = augment(clip, mask)
        for t in range(1, out.shape[0]):  # identical input frames stay identical
            torch.testing.assert_close(out[t], out[0], rtol=0, atol=0)


def test_geometry_moves_frames_and_mask_together():
    torch.manual_seed(1)
    augment = ClipAugment(**{**OFF, "hflip": 0.5, "scale": (0.5, 0.9)})
    flips = 0
    for _ in range(20):
        clip, mask = rectangle_clip()
        out_clip, out_mask = augment(clip, mask)
        # the frame's bright pixels are the mask's pixels, after any flip and crop
        bright = (out_clip[0, 0] > 0.45).float()
        assert (bright != out_mask[0]).float().mean() < 0.03
        assert set(out_mask.unique().tolist()) <= {0.0, 1.0}
        flips += int(out_mask[0, :, :16].sum() < out_mask[0, :, 16:].sum())
    assert 0 < flips < 20  # both flipped and unflipped clips occur


def test_brightness_range():
    torch.manual_seed(2)
    augment = ClipAugment(**{**OFF, "brightness": 0.3})
    clip = torch.full((2, 3, 8, 8), 0.5)
    means = [augment(clip, torch.zeros(1, 8, 8))[0].mean().item() for _ in range(200)]
    assert 0.5 * 0.7 - 1e-6 <= min(means) < 0.4 and 0.6 < max(means) <= 0.5 * 1.3 + 1e-6


def test_colour_temperature_shifts_red_against_blue():
    torch.manual_seed(3)
    augment = ClipAugment(**{**OFF, "colour_temperature": 0.2})
    clip = torch.full((1, 3, 4, 4), 0.5)
    for _ in range(20):
        out, _ = augment(clip, torch.zeros(1, 4, 4))
        red, green, blue = out[0, :, 0, 0].tolist()
        assert green == pytest.approx(0.5) and red - 0.5 == pytest.approx(0.5 - blue, abs=1e-6)


def test_local_illumination_is_a_smooth_gain_field_of_the_given_spread():
    """One gain per pixel, the same in every frame and channel, near 1 on average, log-normal with
    the configured spread at the field's control points (the frame's corners among them), smooth
    between neighbours and independent between opposite corners."""
    torch.manual_seed(4)
    sigma = 0.3
    augment = ClipAugment(**{**OFF, "illumination": sigma})
    clip, mask = torch.full((3, 3, 30, 40), 0.25), torch.ones(1, 30, 40)
    corners, steps = [], []
    for _ in range(400):
        out, out_mask = augment(clip, mask)
        assert torch.equal(out_mask, mask)
        log_gain = (out / 0.25).log()
        torch.testing.assert_close(log_gain, log_gain[:1, :1].expand_as(log_gain), rtol=0, atol=1e-6)
        field = log_gain[0, 0]
        corners.append([field[0, 0].item(), field[-1, -1].item()])
        steps.append((field[:, 1:] - field[:, :-1]).abs().mean().item())
    corners = torch.tensor(corners)
    assert corners.mean(0).abs().max() < 0.05
    assert corners.std(0).sub(sigma).abs().max() < 0.04  # a normal draw's std over 400 draws: within 0.03
    assert abs(torch.corrcoef(corners.T)[0, 1].item()) < 0.15
    # 40 columns span 3 grid cells: the step to a neighbour is a small share of the difference
    # between opposite corners (pure per-pixel noise would make the two alike)
    corner_gap = (corners[:, 0] - corners[:, 1]).abs().mean().item()
    assert sum(steps) / len(steps) < 0.1 * corner_gap


def test_no_local_illumination_draws_nothing():
    clip, mask = rectangle_clip()
    plain, lit = ClipAugment(), ClipAugment(illumination=0.0)
    first, second = (torch.Generator().manual_seed(5) for _ in range(2))
    torch.testing.assert_close(plain(clip, mask, first)[0], lit(clip, mask, second)[0], rtol=0, atol=0)
    assert torch.equal(first.get_state(), second.get_state())


def hsv(rgb: torch.Tensor):
    """OpenCV's HSV of (3, H, W) RGB in [0, 1], as (H, W, 3): hue in degrees."""
    import cv2
    import numpy as np

    return cv2.cvtColor(np.float32(rgb.permute(1, 2, 0).numpy()), cv2.COLOR_RGB2HSV)


def colours() -> torch.Tensor:
    """Turf green, sky blue and brick red side by side, (3, 1, 3)."""
    return torch.tensor([[0.24, 0.3, 0.7], [0.55, 0.5, 0.4], [0.2, 0.7, 0.3]]).view(3, 1, 3)


def test_saturation_zero_gives_opencvs_grey_and_every_turn_keeps_it():
    import cv2
    import numpy as np

    rgb = colours()
    grey = cv2.cvtColor(np.float32(rgb.permute(1, 2, 0).numpy()), cv2.COLOR_RGB2GRAY)
    for saturation, turn in ((0.0, 0.0), (0.0, 0.3), (1.0, 0.1), (1.4, -0.2)):
        out = colour_turn(rgb, saturation, turn)
        luma = cv2.cvtColor(np.float32(out.permute(1, 2, 0).numpy()), cv2.COLOR_RGB2GRAY)
        np.testing.assert_allclose(luma, grey, atol=1e-3)
        if saturation == 0:
            np.testing.assert_allclose(out.numpy(), np.broadcast_to(grey, (3, 1, 3)), atol=2e-3)


def test_saturation_scales_opencvs_saturation_and_a_turn_moves_its_hue():
    rgb = colours()
    before = hsv(rgb)
    richer = hsv(colour_turn(rgb, 1.3, 0.0))
    assert (richer[..., 1] > before[..., 1]).all() and (abs(richer[..., 0] - before[..., 0]) < 2).all()
    for turn in (1 / 12, -1 / 12, 1 / 6):  # YIQ's hue is not HSV's: within a factor of 1.5 either way
        moved = (hsv(colour_turn(rgb, 1.0, turn))[..., 0] - before[..., 0] + 180) % 360 - 180
        degrees = 360 * turn
        assert ((abs(moved) > abs(degrees) / 1.5) & (abs(moved) < 1.5 * abs(degrees))).all(), (turn, moved)
        assert (torch.sign(torch.from_numpy(moved)) == -torch.sign(torch.tensor(degrees))).all()
    torch.testing.assert_close(colour_turn(colour_turn(rgb, 1.0, 0.2), 1.0, -0.2), rgb)


def test_saturation_and_hue_are_one_draw_per_clip_and_off_draws_nothing():
    clip, mask = rectangle_clip()
    clip = clip * torch.tensor([0.5, 1.0, 0.4]).view(1, 3, 1, 1)  # a green target
    out, _ = ClipAugment(**{**OFF, "saturation": 0.5, "hue": 0.2})(clip, mask, torch.Generator().manual_seed(3))
    assert not torch.allclose(out, clip)
    for t in range(1, out.shape[0]):
        torch.testing.assert_close(out[t], out[0], rtol=0, atol=0)
    first, second = (torch.Generator().manual_seed(5) for _ in range(2))
    ClipAugment()(clip, mask, first)
    ClipAugment(saturation=0.0, hue=0.0)(clip, mask, second)
    assert torch.equal(first.get_state(), second.get_state())


def test_build_augment():
    assert build_augment(False) is None and build_augment(None) is None
    assert isinstance(build_augment(True), ClipAugment)
    assert build_augment({"enabled": False, "hflip": 0.2}) is None
    assert build_augment({"hflip": 0.2}).hflip == 0.2
    with pytest.raises(ValueError, match="allowed keys"):
        build_augment({"rotate": 10})
    with pytest.raises(ValueError, match=r"augment.scale"):
        build_augment({"scale": [0.9, 0.5]})
    with pytest.raises(ValueError, match=r"augment.hflip"):
        build_augment({"hflip": 2})
    with pytest.raises(ValueError, match=r"augment.illumination"):
        build_augment({"illumination": -0.1})
    with pytest.raises(ValueError, match=r"augment.hue must be in \[0, 0.5\]"):
        build_augment({"hue": 0.7})
