"""Stream batches for truncated backpropagation through time (`data.train_batches=streams`).

Slot b of batch k+1 holds the clip that follows slot b's clip of batch k, so the model carries its
state across batches (detached: the gradient flows back over one clip) and learns from states as
old as the sequences, as `dflow.Segmenter` runs; a slot that starts a sequence is flagged and its
state reset. Each epoch deals the sequences anew from (seed, epoch) alone, in a seeded order, each
to the slot with the fewest clips so far. An epoch has `total clips // batch size` batches: a slot
that runs short goes on from the start of the order (a second, differently augmented pass), and
clips beyond that wait for another epoch. Process `rank` of `world_size` takes every world_size-th slot.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence

import torch
from torch.utils.data import Sampler

from dflow.errors import ConfigError

StreamItem = tuple[int, int, bool]  # (clip index, draw seed, whether the clip starts its sequence)


class EpochOrder:
    """A training order drawn from (seed, epoch) (Lightning calls `set_epoch` before each epoch) that
    a mid-epoch checkpoint resumes: `resume_at` = (epoch, items of it already trained on)."""

    epoch: int = 0
    seed: int = 0
    resume_at: tuple[int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _permutation(self, size: int) -> list[int]:
        """A permutation of range(size) drawn from (seed, epoch) alone."""
        generator = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        return torch.randperm(size, generator=generator).tolist()

    def _draw_seed(self, k: int) -> int:
        """The k-th augmentation seed of this epoch, a function of (seed, epoch, k) alone."""
        return ((self.seed * 1_000_003 + self.epoch) * 1_000_003 + k) % 2**63

    def _resumed(self) -> int:
        """How many items of this epoch to skip: those trained on before the checkpoint, once."""
        resume, self.resume_at = self.resume_at, None
        return resume[1] if resume is not None and resume[0] == self.epoch else 0


class StreamBatchSampler(EpochOrder, Sampler[list[StreamItem]]):
    """Batches of `batch_size` slots (this process's share of them) over consecutive clips. clips: the
    data set's (sequence index, index of the clip's last frame) list, built with clip_stride = clip_len
    so that each sequence's clips follow one another without overlap. Each item is (clip index, draw
    seed, starts): the draw seed is the same for every clip of one pass over a sequence, so its
    augmentation (flip, crop, light) does not jump mid-sequence. len_key: the key that sets the clips'
    length, which a too-short split's message names."""

    def __init__(
        self,
        clips: Sequence[tuple[int, int]],
        batch_size: int,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        len_key: str = "data.clip_len",
    ):
        if batch_size % world_size:
            raise ConfigError(
                "data.batch_size", f"{batch_size} stream slots cannot be shared among {world_size} processes"
            )
        ordered = sorted(range(len(clips)), key=lambda i: (int(clips[i][0]), clips[i][1]))
        self.sequences = [list(run) for _, run in itertools.groupby(ordered, key=lambda i: int(clips[i][0]))]
        self.batch_size, self.seed = int(batch_size), int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        self.batches = len(clips) // self.batch_size
        if self.batches == 0:
            raise ConfigError(
                "data.batch_size",
                f"the training split has {len(clips)} clips, fewer than the {batch_size} stream slots of one "
                f"batch; lower data.batch_size or {len_key}",
            )

    def slots(self) -> list[list[StreamItem]]:
        """Every slot's clips for this epoch, `self.batches` each."""
        order = self._permutation(len(self.sequences))
        streams: list[list[StreamItem]] = [[] for _ in range(self.batch_size)]
        dealt = 0
        while min(len(s) for s in streams) < self.batches:
            sequence = self.sequences[order[dealt % len(order)]]
            slot = min(range(self.batch_size), key=lambda b: len(streams[b]))
            draw_seed = self._draw_seed(dealt)
            streams[slot].extend((clip, draw_seed, k == 0) for k, clip in enumerate(sequence))
            dealt += 1
        return [s[: self.batches] for s in streams]

    def __iter__(self) -> Iterator[list[StreamItem]]:
        mine = self.slots()[self.rank :: self.world_size]
        for k in range(self._resumed(), self.batches):  # resume_at counts batches
            yield [slot[k] for slot in mine]

    def __len__(self) -> int:
        return self.batches
