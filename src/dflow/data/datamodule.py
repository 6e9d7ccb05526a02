"""The LightningDataModule: a registered data set's train/val/test splits as clip loaders."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import lightning as L
from torch.utils.data import DataLoader, Sampler

from dflow.config.schema import NonEmpty, Note, Range, check_arguments
from dflow.data.clips import ClipDataset, ClipMasks, LabelEvery
from dflow.data.staging import read_metadata
from dflow.data.streams import EpochOrder, StreamBatchSampler
from dflow.errors import ConfigError, DataError
from dflow.registry import DATASETS

log = logging.getLogger(__name__)

# how training clips are batched: independent windows from a zero state, or streams whose slots
# continue their sequences batch after batch with the state carried (dflow.data.streams)
TrainBatches = Literal["windows", "streams"]


def synthetic_folder(name: str, synthetic: dict[str, Any], cache_dir: str | Path) -> Path:
    """Where the synthetic stand-in for data set `name` with these parameters is cached."""
    dataset = DATASETS.get(name)
    tag = "_".join(f"{k}{v}" for k, v in sorted(synthetic.items()))
    return Path(cache_dir).expanduser() / f"synthetic_{name}_v{dataset.synthetic_version()}_{tag}"


def what_is_in(root: Path, shown: int = 4) -> str:
    """A folder's first entries, and what the first subfolders hold, for an error message."""
    if not root.exists():
        return "no such folder"
    if not root.is_dir():
        return "a file, not a folder"
    entries = sorted(root.iterdir())
    if not entries:
        return "an empty folder"

    def name(path: Path) -> str:
        if not path.is_dir():
            return path.name
        inside = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())
        more = f", ... ({len(inside)})" if len(inside) > shown else ""
        return f"{path.name}/ ({', '.join(inside[:shown])}{more})" if inside else f"{path.name}/ (empty)"

    more = f", ... ({len(entries)} entries)" if len(entries) > shown else ""
    return ", ".join(name(p) for p in entries[:shown]) + more


def resolve_root(name: str, root: str | None, synthetic: dict[str, Any], cache_dir: str | Path) -> Path:
    """`root` when it holds data set `name`; its synthetic stand-in, generated once, when no root
    is given; a root without the data set stops with one line (`DataError`)."""
    dataset = DATASETS.get(name)
    if root:
        if dataset.holds_data(root):
            return Path(root)
        raise DataError(
            f"data.root={root} holds no {name} data set: expected {dataset.layout}; found {what_is_in(Path(root))}. "
            "Fix the path, or leave data.root unset for the built-in synthetic set"
        )
    target = synthetic_folder(name, synthetic, cache_dir)
    log.warning("data.root is not set: using the built-in SYNTHETIC %s data set at %s", name, target)
    return dataset.synthesize(target, **synthetic)


def data_identity(data: dict[str, Any]) -> str:
    """Which data a data config reads, for comparing a run's with an evaluation's: the folder a
    root that holds the data set names, else the synthetic stand-in (by its cache folder's name,
    which holds its parameters). A root without the data set, as a run from before such a root
    stopped it, trained on the synthetic stand-in and is named as it."""
    name = str(data.get("name") or "spl")
    root = data.get("root")
    if root and DATASETS.get(name).holds_data(root):
        return f"{name} at {Path(root).expanduser().resolve()}"
    return f"the synthetic {name} set {synthetic_folder(name, dict(data.get('synthetic') or {}), '').name}"


class EpochSampler(EpochOrder, Sampler):
    """Training order: a permutation drawn from (seed, epoch) alone, so a resumed run replays the
    epochs an interrupted one would have seen. Process `rank` takes every world_size-th index of it
    (the last size % world_size are left out), so the processes' batches together are one process's
    at the whole batch size. With `draw_seeds` it yields (index, draw seed) pairs, the seed a
    function of (seed, epoch, index), from which the data set draws the clip's augmentation."""

    def __init__(self, size: int, seed: int = 0, rank: int = 0, world_size: int = 1, draw_seeds: bool = False):
        self.size, self.seed, self.rank, self.world_size = int(size), int(seed), int(rank), int(world_size)
        self.draw_seeds = draw_seeds

    def __iter__(self):
        mine = self._permutation(self.size)[self.rank : len(self) * self.world_size : self.world_size]
        indices = mine[self._resumed() :]  # resume_at counts clips
        if not self.draw_seeds:
            return iter(indices)
        return iter((i, self._draw_seed(i)) for i in indices)

    def __len__(self) -> int:
        return self.size // self.world_size


class ResumableLoader(DataLoader):
    """The training loader, with the state Lightning saves in a checkpoint written mid-epoch
    (`callbacks.step_checkpoint.every_n_train_steps`): the epoch and how many of its batches were
    trained on. Resumed from it, the loader yields the rest of that epoch only."""

    def __init__(self, *args, batches_done: Callable[[], int] = lambda: 0, **kwargs):
        super().__init__(*args, **kwargs)
        self.batches_done = batches_done

    def _order(self) -> EpochOrder | None:
        """What orders the epoch; None where Lightning put its own sampler in (overfit_batches)."""
        return next((order for order in (self.batch_sampler, self.sampler) if isinstance(order, EpochOrder)), None)

    def state_dict(self) -> dict[str, int]:
        order = self._order()
        if order is None:
            return {}
        return {"epoch": order.epoch, "batches_done": int(self.batches_done())}

    def load_state_dict(self, state: dict[str, int]) -> None:
        order = self._order()
        if not state or order is None:
            return
        epoch, done = int(state["epoch"]), int(state["batches_done"])
        # a stream sampler counts batches, the window sampler clips
        order.resume_at = (epoch, done if isinstance(order, StreamBatchSampler) else done * int(self.batch_size))


class ShardSampler(Sampler[int]):
    """Evaluation order: process `rank` of `world_size` takes one contiguous share of the split,
    nothing repeated or left out, so metrics summed over processes are those of one process (and
    consecutive clips stay together for temporal agreement)."""

    def __init__(self, size: int, rank: int = 0, world_size: int = 1):
        self.start = size * rank // world_size
        self.stop = size * (rank + 1) // world_size

    def __iter__(self):
        return iter(range(self.start, self.stop))

    def __len__(self) -> int:
        return self.stop - self.start


def training_clip_len(clip_len: int, train_clip_len: int | None) -> tuple[str, int]:
    """The key that sets the training clips' length, and that length (train_clip_len null: clip_len)."""
    if not train_clip_len or train_clip_len == clip_len:
        return "data.clip_len", clip_len
    return "data.train_clip_len", train_clip_len


def no_clip_error(
    split: str, root: str | Path | None, key: str, clip_len: int, labels: ClipMasks | None = None
) -> DataError:
    """What stops a run on a split with no clip of `clip_len` frames, `key` being what sets that length;
    `labels`: where frames are unlabelled, the frames a clip must label (`clip_ends`' masks)."""
    if labels == "last":
        return DataError(
            f"the {split} split of {root} has no clip of {key}={clip_len} frames that ends on a labelled frame; "
            f"lower {key}, or label a frame at least {clip_len} frames into a sequence"
        )
    if labels == "every":
        return DataError(
            f"the {split} split of {root} has no clip of {key}={clip_len} frames that holds a labelled frame; "
            f"lower {key} or data.clip_stride, or label more frames"
        )
    return DataError(
        f"the {split} split of {root} has no clip of {key}={clip_len} frames; lower {key} or add longer sequences"
    )


def clip_labels(dataset: ClipDataset) -> ClipMasks | None:
    """The frames a clip of `dataset` must label for `no_clip_error`: None where every frame is
    labelled or every clip is kept (streams)."""
    return None if not dataset.sparse or dataset.streamed else dataset.clip_masks


class SegmentationDataModule(L.LightningDataModule):
    """Train/val/test clip loaders for a registered data set (`name`: 'spl', 'smd', ...).

    Training clips have `train_clip_len` frames (None: clip_len, a val, test or deployed window's),
    so the recurrent state is trained at ages beyond a window's. train_batches: `windows`
    (independent clips `clip_stride` apart, in a seeded order) or `streams` (`dflow.data.streams`;
    clip_stride is then train_clip_len). `train_masks` ("last" or "every") is set by `dflow.train`
    from task.supervise; `train_label_every` keeps every N-th training label (docs/data.md#sparse-labels).
    `batch_size` is per optimiser step, shared among DDP processes; `eval_batch_size` is per process.
    `smoke_synthetic` is what `debug=smoke` puts in `synthetic`. Other keys go to the data set.
    """

    def __init__(
        self,
        name: Annotated[str, NonEmpty()] = "spl",
        root: Annotated[str, NonEmpty()] | None = None,
        clip_len: Annotated[int, Range(1), Note("frames per clip")] = 4,
        train_clip_len: Annotated[int, Range(1), Note("frames per training clip; null: clip_len")] | None = None,
        width: Annotated[int, Range(1), Note("pixels")] = 320,
        height: Annotated[int, Range(1), Note("pixels")] = 240,
        batch_size: Annotated[int, Range(1), Note("clips per optimiser step")] = 4,
        eval_batch_size: Annotated[int, Range(1)] | None = None,
        num_workers: Annotated[int, Range(0)] = 0,
        clip_stride: Annotated[int, Range(1), Note("frames between clip ends")] = 1,
        eval_clip_stride: Annotated[int, Range(1)] | None = None,
        train_batches: TrainBatches = "windows",
        train_label_every: LabelEvery = 1,
        augment: bool | dict | None = True,
        synthetic: dict[str, Any] | None = None,
        smoke_synthetic: dict[str, Any] | None = None,
        cache_dir: Annotated[str, NonEmpty()] = "~/.cache/dflow",
        seed: int = 0,
        **dataset_options: Any,
    ):
        super().__init__()
        if name not in DATASETS:  # fail now, with the known names, on a typo
            raise ConfigError("data.name", DATASETS.unknown_message(name))
        self.name = name
        self.root = root
        self.clip_len = clip_len
        self.train_clip_len = train_clip_len or clip_len
        self.width, self.height = width, height
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        check_arguments(
            SegmentationDataModule.__init__,
            "data.",
            root=root,
            clip_len=clip_len,
            train_clip_len=train_clip_len,
            batch_size=batch_size,
            train_batches=train_batches,
            train_label_every=train_label_every,
        )
        self.train_batches = train_batches
        self.train_label_every = train_label_every
        self.train_masks: ClipMasks = "last"
        self.clip_stride = self.train_clip_len if train_batches == "streams" else clip_stride
        self.eval_clip_stride = eval_clip_stride or clip_stride
        self.augment = augment
        self.synthetic = dict(synthetic or {})
        self.cache_dir = cache_dir
        self.seed = seed
        self.dataset_options = dataset_options
        self.data_root: Path | None = None
        self.datasets: dict[str, Any] = {}

    def prepare_data(self) -> None:
        if self.data_root is None:
            self.data_root = resolve_root(self.name, self.root, self.synthetic, self.cache_dir)

    def dataset(self, split: str):
        """The `split` data set (built on first use)."""
        if split not in self.datasets:
            self.datasets[split] = self._build(split)
        return self.datasets[split]

    def _build(self, split: str):
        self.prepare_data()
        if split != "test":
            self.refuse_test_only(split)
        dataset = DATASETS.build(
            self.name,
            root=self.data_root,
            split=split,
            clip_len=self.clip_len,
            width=self.width,
            height=self.height,
            clip_stride=self.clip_stride if split == "train" else self.eval_clip_stride,
            augment=self.augment if split == "train" else False,
            cache_dir=self.cache_dir,
            **self.dataset_options,
        )
        # val and test items carry the clip's place and any exact label, for the quality callback
        dataset.return_info = split != "train"
        key, clip_len = self._set_up_training(dataset) if split == "train" else ("data.clip_len", self.clip_len)
        log.info("%s split: %d clips from %s", split, len(dataset), self.data_root)
        if len(dataset) == 0:
            raise no_clip_error(split, self.data_root, key, clip_len, clip_labels(dataset))
        return dataset

    def _set_up_training(self, dataset) -> tuple[str, int]:
        """The training split as the data.train_* keys say; -> the key that sets its clips' length, and that length."""
        dataset.clip_masks = self.train_masks
        dataset.streamed = self.train_batches == "streams"
        if self.train_label_every > 1:
            dataset.keep_labels_every(self.train_label_every)
        key, _ = training_clip_len(self.clip_len, self.train_clip_len)
        if key == "data.clip_len":
            return key, self.clip_len
        short = dataset.lengthen_clips(self.train_clip_len, self.clip_stride)
        if short:
            log.warning(
                "train split: %d sequence(s) shorter than data.train_clip_len=%d give no training clip: %s; lower "
                "data.train_clip_len to train on them",
                len(short),
                self.train_clip_len,
                ", ".join(short),
            )
        return "data.train_clip_len", self.train_clip_len

    def refuse_test_only(self, split: str) -> None:
        """A test-only data set (its metadata says `test_only`: the synthetic SPL's shifted look)
        never trains or selects a model."""
        meta = read_metadata(self.data_root) or {}
        if meta.get("test_only"):
            raise DataError(
                f"{self.data_root} is a test-only data set (the {meta.get('look', 'shifted')} look): it has no "
                f"{split} split, so it never trains or selects a model. Score a trained model on it with "
                "python -m dflow.eval runs=<run> data=spl_shifted (split=test), and train on data=spl"
            )

    def setup(self, stage: str | None = None) -> None:
        if stage in ("fit", None):
            self.dataset("train")
        if stage in ("fit", "validate", None):
            self.dataset("val")
        if stage in ("test", None):
            self.dataset("test")

    def _processes(self) -> tuple[int, int]:
        """(rank, world size) of this process in the trainer it is attached to."""
        if self.trainer is None:
            return 0, 1
        return int(self.trainer.global_rank), int(self.trainer.world_size)

    def process_batch_size(self) -> int:
        """Clips per training batch in this process: batch_size shared among the processes."""
        _, world_size = self._processes()
        if self.batch_size % world_size:
            raise ConfigError(
                "data.batch_size",
                f"{self.batch_size} clips per step cannot be shared among {world_size} processes; "
                f"make it a multiple of {world_size}",
            )
        return self.batch_size // world_size

    def _loader(self, split: str) -> DataLoader:
        dataset = self.dataset(split)
        rank, world_size = self._processes()
        workers = {"num_workers": self.num_workers, "persistent_workers": self.num_workers > 0}
        if split != "train":
            sampler = ShardSampler(len(dataset), rank, world_size)
            return DataLoader(dataset, batch_size=self.eval_batch_size, sampler=sampler, **workers)
        dataset.clip_masks = self.train_masks  # as set now, also where the split was built before
        batch_size = self.process_batch_size()  # also refuses a batch the processes cannot share evenly
        if self.train_batches == "streams":
            len_key, _ = training_clip_len(self.clip_len, self.train_clip_len)
            streams = StreamBatchSampler(dataset.clips, self.batch_size, self.seed, rank, world_size, len_key)
            return ResumableLoader(dataset, batch_sampler=streams, batches_done=self._batches_done, **workers)
        sampler = EpochSampler(len(dataset), self.seed, rank, world_size, dataset.takes_draw_seeds)
        return ResumableLoader(
            dataset,
            batch_size=batch_size,
            sampler=sampler,
            # a last batch of one clip breaks batch norm over 1x1 maps (Fast-SCNN's pyramid pooling)
            # and weighs a few clips as much as a full batch
            drop_last=len(sampler) > batch_size,
            batches_done=self._batches_done,
            **workers,
        )

    def _batches_done(self) -> int:
        """Training batches of the current epoch done (counted before on_train_batch_end, where a
        mid-epoch checkpoint is written)."""
        return int(self.trainer.fit_loop.epoch_loop.batch_progress.current.processed) if self.trainer is not None else 0

    def train_dataloader(self) -> DataLoader:
        return self._loader("train")

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._loader("test")
