"""Fast-SCNN (Poudel et al. 2019) with a binary head: a single-frame baseline of the paper's table.

    learning to downsample   conv 3x3/2 (32), DSConv/2 (48), DSConv/2 (64)          -> 1/8
    global feature extractor bottlenecks 64, 96, 128 (expansion 6, 3 blocks each,
                             strides 2, 2, 1), pyramid pooling with bins 1, 2, 3, 6  -> 1/32
    feature fusion           the 1/32 features upsampled x4 through a depthwise conv,
                             added to the 1/8 features through a 1x1 conv (128)
    classifier               2 DSConv (128), 1x1 conv to one logit, upsampled to the input

Pyramid pooling's adaptive average pooling is two matrix products with PyTorch's own bin edges:
ONNX has none for bins that do not divide the map (at 320x240 the 1/32 map is 10x8, bins 3 and 6).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dflow.models.base import SegmentationModel
from dflow.models.resolution import upsample_logits
from dflow.registry import MODELS


def conv_bn_relu(c_in: int, c_out: int, kernel_size: int = 3, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel_size, stride, kernel_size // 2, groups=groups, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class DSConv(nn.Sequential):
    """Depthwise-separable convolution: depthwise 3x3 (stride s), then pointwise 1x1, each BN + ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__(conv_bn_relu(c_in, c_in, 3, stride, groups=c_in), conv_bn_relu(c_in, c_out, 1))


class Bottleneck(nn.Module):
    """MobileNetV2 inverted residual: 1x1 expand (t), depthwise 3x3 (stride s), 1x1 linear project;
    a residual when shapes allow."""

    def __init__(self, c_in: int, c_out: int, stride: int, expansion: int = 6):
        super().__init__()
        hidden = c_in * expansion
        self.block = nn.Sequential(
            conv_bn_relu(c_in, hidden, 1),
            conv_bn_relu(hidden, hidden, 3, stride, groups=hidden),
            nn.Conv2d(hidden, c_out, 1, bias=False),
            nn.BatchNorm2d(c_out),
        )
        self.residual = stride == 1 and c_in == c_out

    def forward(self, x: Tensor) -> Tensor:
        out = self.block(x)
        return x + out if self.residual else out


def adaptive_pool_matrix(size: int, bins: int, *, device=None, dtype=None) -> Tensor:
    """(bins, size) averaging matrix with adaptive_avg_pool's edges [floor(i n / b), ceil((i+1) n / b))."""
    rows = torch.zeros(bins, size, device=device, dtype=dtype)
    for i in range(bins):
        start, stop = (i * size) // bins, -((-(i + 1) * size) // bins)
        rows[i, start:stop] = 1.0 / (stop - start)
    return rows


def adaptive_avg_pool(x: Tensor, bins: int) -> Tensor:
    """x: (B, C, H, W) -> (B, C, bins, bins), equal to F.adaptive_avg_pool2d(x, bins)."""
    height, width = x.shape[-2:]
    rows = adaptive_pool_matrix(height, bins, device=x.device, dtype=x.dtype)
    cols = adaptive_pool_matrix(width, bins, device=x.device, dtype=x.dtype)
    return rows @ x @ cols.transpose(0, 1)


class PyramidPooling(nn.Module):
    """Average-pool to each bin size, 1x1 conv to C/4, upsample, concatenate with the input, 1x1 conv."""

    def __init__(self, channels: int, bins: Sequence[int] = (1, 2, 3, 6)):
        super().__init__()
        self.bins = tuple(int(b) for b in bins)
        branch = channels // 4
        self.branches = nn.ModuleList(conv_bn_relu(channels, branch, 1) for _ in self.bins)
        self.project = conv_bn_relu(channels + branch * len(self.bins), channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        size = x.shape[-2:]
        pooled = [
            F.interpolate(branch(adaptive_avg_pool(x, b)), size=size, mode="bilinear", align_corners=True)
            for b, branch in zip(self.bins, self.branches, strict=True)
        ]
        return self.project(torch.cat([x, *pooled], dim=1))


@MODELS.register("fastscnn")
class FastSCNN(SegmentationModel):
    """forward(x: (B, T, 3, H, W) RGB in [0, 1]) -> logits of the last frame: (B, 1, H, W)."""

    # the pyramid's 1x1 pooling bin is batch-normalised over the batch: one clip has no variance
    min_train_batch = 2

    def __init__(
        self,
        downsample_channels: Sequence[int] = (32, 48, 64),
        block_channels: Sequence[int] = (64, 96, 128),
        blocks_per_stage: int = 3,
        expansion: int = 6,
        pyramid_bins: Sequence[int] = (1, 2, 3, 6),
        fusion_channels: int = 128,
    ):
        super().__init__()
        c1, c2, c3 = downsample_channels
        self.learning_to_downsample = nn.Sequential(conv_bn_relu(3, c1, 3, 2), DSConv(c1, c2, 2), DSConv(c2, c3, 2))
        stages, c_in = [], c3
        for c_out, stride in zip(block_channels, (2, 2, 1), strict=True):
            for i in range(blocks_per_stage):
                stages.append(Bottleneck(c_in, c_out, stride if i == 0 else 1, expansion))
                c_in = c_out
        self.global_features = nn.Sequential(*stages, PyramidPooling(c_in, pyramid_bins))
        self.fuse_low = nn.Sequential(
            conv_bn_relu(c_in, c_in, 3, groups=c_in),
            nn.Conv2d(c_in, fusion_channels, 1, bias=False),
            nn.BatchNorm2d(fusion_channels),
        )
        self.fuse_high = nn.Sequential(nn.Conv2d(c3, fusion_channels, 1, bias=False), nn.BatchNorm2d(fusion_channels))
        self.classifier = nn.Sequential(
            DSConv(fusion_channels, fusion_channels),
            DSConv(fusion_channels, fusion_channels),
            nn.Conv2d(fusion_channels, 1, 1),
        )

    def forward(self, x: Tensor) -> Tensor:
        frame = x[:, -1] if x.dim() == 5 else x
        high = self.learning_to_downsample(frame)
        low = self.global_features(high)
        low = F.interpolate(low, size=high.shape[-2:], mode="bilinear", align_corners=True)
        fused = F.relu(self.fuse_high(high) + self.fuse_low(low))
        return upsample_logits(self.classifier(fused), frame.shape[-2:], align_corners=True)
