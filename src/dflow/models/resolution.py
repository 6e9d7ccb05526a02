"""Running a fully convolutional model below the data's resolution (progressive resizing).

A frame is shrunk by block means, as area interpolation does for a whole factor, and the
logits found at the small size are scaled back to the frame's size bilinearly: the mask a
robot gets from a model it runs at the smaller size.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor


def block_mean(x: Tensor, factor: int) -> Tensor:
    """(..., C, H, W) -> (..., C, ceil(H / factor), ceil(W / factor)): the mean of each
    factor x factor block (a partial block at the edge: the mean of its pixels)."""
    if factor == 1:
        return x
    return F.avg_pool2d(x.flatten(0, -4), factor, ceil_mode=True).unflatten(0, x.shape[:-3])


def logits_at(logits: Tensor, height: int, width: int) -> Tensor:
    """(B, C, h, w) logits or features -> (B, C, height, width), bilinear (unchanged at that size)."""
    if tuple(logits.shape[-2:]) == (height, width):
        return logits
    return F.interpolate(logits, size=(height, width), mode="bilinear", align_corners=False)


def interpolation_matrix(size: int, source: int, like: Tensor, align_corners: bool = False) -> Tensor:
    """(size, source): the weights bilinear interpolation gives each output row over the source
    rows, PyTorch's own (an identity interpolated along one axis)."""
    eye = torch.eye(source, device=like.device, dtype=like.dtype)[None, None]
    return F.interpolate(eye, size=(size, source), mode="bilinear", align_corners=align_corners)[0, 0]


def upsample_logits(logits: Tensor, size: tuple[int, int], align_corners: bool = False) -> Tensor:
    """(B, 1, h, w) -> (B, 1, H, W), bilinear as F.interpolate gives it, as two matrix products
    (rows, then columns): the same numbers within rounding, and an exported runtime runs matrix
    products where its resize works in a blocked layout that pads the one channel to 8 or 16."""
    if tuple(logits.shape[-2:]) == tuple(size):
        return logits
    rows = interpolation_matrix(size[0], logits.shape[-2], logits, align_corners)
    cols = interpolation_matrix(size[1], logits.shape[-1], logits, align_corners)
    return rows @ logits @ cols.transpose(0, 1)


def random_windows(
    clip: Tensor, mask: Tensor, factor: int, rank: int = 0, world_size: int = 1
) -> tuple[Tensor, Tensor]:
    """A window 1/factor of each side (rounded up) of every clip of the batch at a random place,
    the same for all its frames and its masks: clip (B, T, C, H, W), mask (B, [T,] 1, H, W). The
    places come from torch's global generator (a training step's seeded draws), drawn for the
    whole batch of `world_size` processes: process `rank` holds its clips j * world_size + rank
    (DDP's shares), so each clip gets the window one process with the whole batch gives it."""
    height, width = clip.shape[-2:]
    h, w = -(-height // factor), -(-width // factor)
    mine = slice(rank, clip.shape[0] * world_size, world_size)
    tops = torch.randint(0, height - h + 1, (clip.shape[0] * world_size,))[mine].tolist()
    lefts = torch.randint(0, width - w + 1, (clip.shape[0] * world_size,))[mine].tolist()
    clips = [c[..., y : y + h, x : x + w] for c, y, x in zip(clip, tops, lefts, strict=True)]
    masks = [m[..., y : y + h, x : x + w] for m, y, x in zip(mask, tops, lefts, strict=True)]
    return torch.stack(clips), torch.stack(masks)


def frame_tensor(frame: np.ndarray, device: torch.device, channels_last: bool = False) -> Tensor:
    """(H, W, 3) uint8 RGB -> (1, 3, H, W) float in [0, 1], as `Segmenter.prepare` makes it
    (channels-last in memory with `channels_last`)."""
    x = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)[None].float().div_(255).to(device)
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x
