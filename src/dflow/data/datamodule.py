"""The LightningDataModule: a data set's train/val/test splits as clip loaders.

When `root` holds no data set (unset, missing or without sequences) the built-in synthetic SPL
benchmark is generated into the cache folder and used instead, and the log says so.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import lightning as L
from torch.utils.data import DataLoader

from dflow.data.folder import find_sequences
from dflow.registry import DATASETS

log = logging.getLogger(__name__)


def resolve_root(root: str | None, synthetic: dict[str, Any], cache_dir: str | Path) -> Path:
    """`root` when it holds sequences; otherwise the synthetic SPL set, generated once into the cache."""
    if root and find_sequences(root):
        return Path(root)
    from dflow.data.synthetic import SYNTHETIC_VERSION, generate_synthetic_spl

    params = {k: int(v) for k, v in synthetic.items()}
    tag = "_".join(f"{k}{v}" for k, v in sorted(params.items()))
    target = Path(cache_dir).expanduser() / f"synthetic_spl_v{SYNTHETIC_VERSION}_{tag}"
    reason = "data.root is not set" if not root else f"data.root={root} holds no <sequence>/frames folders"
    log.warning("%s: using the built-in SYNTHETIC SPL data set at %s", reason, target)
    return generate_synthetic_spl(target, **params)


class SegmentationDataModule(L.LightningDataModule):
    """Train/val/test clip loaders for a registered data set (`name`, e.g. 'spl')."""

    def __init__(
        self,
        name: str = "spl",
        root: str | None = None,
        clip_len: int = 4,
        width: int = 320,
        height: int = 240,
        batch_size: int = 4,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        clip_stride: int = 1,
        eval_clip_stride: int | None = None,
        val_fraction: float = 0.2,
        test_fraction: float = 0.2,
        split_seed: int = 0,
        augment: bool = True,
        synthetic: dict[str, Any] | None = None,
        cache_dir: str = "~/.cache/dflow",
    ):
        super().__init__()
        self.name = name
        self.root = root
        self.clip_len = clip_len
        self.width, self.height = width, height
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.clip_stride = clip_stride
        self.eval_clip_stride = eval_clip_stride or clip_stride
        self.split_kwargs = dict(val_fraction=val_fraction, test_fraction=test_fraction, split_seed=split_seed)
        self.augment = augment
        self.synthetic = dict(synthetic or {})
        self.cache_dir = cache_dir
        self.data_root: Path | None = None
        self.datasets: dict[str, Any] = {}

    def prepare_data(self) -> None:
        if self.data_root is None:
            self.data_root = resolve_root(self.root, self.synthetic, self.cache_dir)

    def _dataset(self, split: str):
        if split not in self.datasets:
            if self.data_root is None:
                self.prepare_data()
            self.datasets[split] = DATASETS.build(
                self.name,
                root=self.data_root,
                split=split,
                clip_len=self.clip_len,
                width=self.width,
                height=self.height,
                clip_stride=self.clip_stride if split == "train" else self.eval_clip_stride,
                augment=self.augment and split == "train",
                **self.split_kwargs,
            )
            log.info("%s split: %d clips from %s", split, len(self.datasets[split]), self.data_root)
            if len(self.datasets[split]) == 0:
                raise ValueError(
                    f"the {split} split of {self.data_root} has no clip of clip_len={self.clip_len} frames; "
                    "lower data.clip_len or add longer sequences"
                )
        return self.datasets[split]

    def setup(self, stage: str | None = None) -> None:
        if stage in ("fit", None):
            self._dataset("train")
            self._dataset("val")
        if stage in ("validate",):
            self._dataset("val")
        if stage in ("test", None):
            self._dataset("test")

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        return DataLoader(
            self._dataset(split),
            batch_size=self.batch_size if split == "train" else self.eval_batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
