"""The contract every registered model keeps, declared once: what a caller may rely on.

    forward(clip: (B, T, 3, H, W) RGB in [0, 1]) -> logits of the last frame's mask: (B, 1, H, W)
    forward_clip(clip, state=None) -> (logits of every frame: (B, T, 1, H, W), state after the clip)

and three class-level facts the commands read instead of probing the object: `recurrent` (it
carries a state and streams frame by frame), `trainable` (it has weights; False: an eval-only
method) and `min_train_batch` (batch norm over the batch needs 2). A `RecurrentModel` also has
`init_state` and `step`; stepping a clip from `init_state` (or None) gives `forward`'s logits.
`forward_clip` (`task.supervise=every`) starts from `state` (None: zeros), which is how stateful
batches continue a sequence. The defaults here are correct for any model; a model may override
them with a faster equivalent (D-Flow batches its input convolutions over the clip). Plugins'
models subclass one of the two classes.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from dflow.cells.base import step_clip


class SegmentationModel(nn.Module):
    """A model that maps a clip to the logits of its last frame's mask (see the module docstring)."""

    recurrent: ClassVar[bool] = False
    trainable: ClassVar[bool] = True
    min_train_batch: ClassVar[int] = 1

    def forward_clip(self, x: Tensor, state: Any = None) -> tuple[Tensor, Any]:
        """x: (B, T, 3, H, W) -> (logits of each frame seen alone: (B, T, 1, H, W), None)."""
        return self.forward(x.flatten(0, 1).unsqueeze(1)).unflatten(0, x.shape[:2]), None


class RecurrentModel(SegmentationModel):
    """A segmentation model with a state: it trains on clips and streams frame by frame."""

    recurrent: ClassVar[bool] = True

    def init_state(
        self,
        batch_size: int,
        height: int,
        width: int,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> Any:
        """The zero state for frames of height x width."""
        raise NotImplementedError

    def step(self, x_t: Tensor, state: Any = None) -> tuple[Tensor, Any]:
        """x_t: (B, 3, H, W) -> (logits: (B, 1, H, W), the state after this frame)."""
        raise NotImplementedError

    def state_or_zeros(self, state: Any, frames: Tensor) -> Any:
        """`state`, or where it is None the zero state for `frames` (B, [T,] 3, H, W)."""
        if state is not None:
            return state
        return self.init_state(frames.shape[0], *frames.shape[-2:], device=frames.device, dtype=frames.dtype)

    def forward_clip(self, x: Tensor, state: Any = None) -> tuple[Tensor, Any]:
        """x: (B, T, 3, H, W) -> (logits of every frame: (B, T, 1, H, W), the state after the clip),
        by `step` frame after frame from `state` (None: zeros)."""
        return step_clip(self.step, x, state)

    def forward(self, x: Tensor) -> Tensor:
        """x: (B, T, 3, H, W) -> the last frame's logits (B, 1, H, W), stepped from zeros."""
        return self.forward_clip(x)[0][:, -1]
