"""FCN with a VGG16 encoder (Long et al. 2015): a single-frame baseline of the paper's table.

    encoder  VGG16's 13 3x3 convolutions in 5 stages, each ending in 2x2 max-pooling   -> 1/32
    fc6/fc7  VGG's fully connected layers as convolutions (fc6: `fc_kernel` x `fc_kernel`,
             fc7: 1x1, `fc_channels` wide, ReLU and dropout)
    head     fcn32s: score fc7, upsample x32
             fcn16s: + score of pool4        fcn8s: + score of pool3   (upsampled and summed)

The paper's table gives 32M parameters and no head; 1x1 fc layers at 4096 come nearest (counts:
docs/results.md). The weights start from scratch (nothing is downloaded), so `batch_norm`
(VGG16-BN's layout) is on by default: plain VGG16 rarely trains from scratch. Upsampling is
bilinear to the skip's own size, so any input size works (no crop offsets).
"""

from __future__ import annotations

from typing import Annotated, Literal

import torch.nn.functional as F
from torch import Tensor, nn

from dflow.cells.base import fp32_on_cpu
from dflow.config.schema import Note, Odd, Range, check_arguments
from dflow.models.base import SegmentationModel
from dflow.registry import MODELS

VGG16_STAGES = ((64, 64), (128, 128), (256, 256, 256), (512, 512, 512), (512, 512, 512))
Head = Literal["fcn32s", "fcn16s", "fcn8s"]


def vgg_stage(c_in: int, widths: tuple[int, ...], batch_norm: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in widths:
        layers.append(nn.Conv2d(c_in, width, 3, padding=1))
        if batch_norm:
            layers.append(nn.BatchNorm2d(width))
        layers.append(nn.ReLU(inplace=True))
        c_in = width
    layers.append(nn.MaxPool2d(2, 2, ceil_mode=True))
    return nn.Sequential(*layers)


@MODELS.register("fcn_vgg")
class FCNVGG(SegmentationModel):
    """forward(x: (B, T, 3, H, W) RGB in [0, 1]) -> logits of the last frame: (B, 1, H, W)."""

    def __init__(
        self,
        head: Head = "fcn8s",
        fc_channels: Annotated[int, Range(1)] = 4096,
        fc_kernel: Annotated[int, Odd(), Range(1), Note("1 or 7")] = 1,
        batch_norm: bool = True,
        dropout: float = 0.5,
    ):
        super().__init__()
        check_arguments(FCNVGG.__init__, "model.", head=head, fc_channels=fc_channels, fc_kernel=fc_kernel)
        stages, c_in = [], 3
        for widths in VGG16_STAGES:
            stages.append(vgg_stage(c_in, widths, batch_norm))
            c_in = widths[-1]
        self.stages = nn.ModuleList(stages)
        self.fc = nn.Sequential(
            nn.Conv2d(c_in, fc_channels, fc_kernel, padding=fc_kernel // 2),
            nn.ReLU(inplace=True),
            nn.Dropout2d(dropout),
            nn.Conv2d(fc_channels, fc_channels, 1),
            nn.ReLU(inplace=True),
            nn.Dropout2d(dropout),
        )
        self.score_fc = nn.Conv2d(fc_channels, 1, 1)
        self.score_pool4 = nn.Conv2d(VGG16_STAGES[3][-1], 1, 1) if head in ("fcn16s", "fcn8s") else None
        self.score_pool3 = nn.Conv2d(VGG16_STAGES[2][-1], 1, 1) if head == "fcn8s" else None

    def forward(self, x: Tensor) -> Tensor:
        frame = x[:, -1] if x.dim() == 5 else x
        features = []
        out = frame
        for stage in self.stages:
            out = stage(out)
            features.append(out)
        score = fp32_on_cpu(self.score_fc, self.fc(out))  # its bf16 CPU backward corrupts the heap
        for skip, scorer in ((features[3], self.score_pool4), (features[2], self.score_pool3)):
            if scorer is not None:
                score = scorer(skip) + F.interpolate(score, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return F.interpolate(score, size=frame.shape[-2:], mode="bilinear", align_corners=False)
