"""The LightningDataModule: a registered data set's train/val/test splits as clip loaders.

When `root` holds no data set of that kind (unset, missing or empty), the data set's built-in
synthetic stand-in is generated once into the cache folder and used instead, and the log says so.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import lightning as L
from torch.utils.data import DataLoader

import dflow.data.folder  # noqa: F401  registers the built-in data sets
import dflow.data.smd  # noqa: F401
from dflow.registry import DATASETS

log = logging.getLogger(__name__)


def synthetic_folder(name: str, synthetic: dict[str, Any], cache_dir: str | Path) -> Path:
    """Where the synthetic stand-in for data set `name` with these parameters is cached."""
    dataset = DATASETS.get(name)
    tag = "_".join(f"{k}{v}" for k, v in sorted(synthetic.items()))
    return Path(cache_dir).expanduser() / f"synthetic_{name}_v{dataset.synthetic_version()}_{tag}"


def resolve_root(name: str, root: str | None, synthetic: dict[str, Any], cache_dir: str | Path) -> Path:
    """`root` when it holds data set `name`; otherwise its synthetic stand-in, generated once."""
    dataset = DATASETS.get(name)
    if root and dataset.holds_data(root):
        return Path(root)
    target = synthetic_folder(name, synthetic, cache_dir)
    reason = "data.root is not set" if not root else f"data.root={root} holds no {name} data set"
    log.warning("%s: using the built-in SYNTHETIC %s data set at %s", reason, name, target)
    return dataset.synthesize(target, **synthetic)


class SegmentationDataModule(L.LightningDataModule):
    """Train/val/test clip loaders for a registered data set (`name`: 'spl', 'smd', ...).

    `smoke_synthetic` holds the tiny synthetic parameters that `debug=smoke` puts in `synthetic`.
    Keys this class does not name (`label_dir`, `max_frames`, `on_bad_sample`, `cache`, ...) go to
    the data set's constructor as they are.
    """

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
        augment: bool | dict | None = True,
        synthetic: dict[str, Any] | None = None,
        smoke_synthetic: dict[str, Any] | None = None,
        cache_dir: str = "~/.cache/dflow",
        **dataset_options: Any,
    ):
        super().__init__()
        DATASETS.get(name)  # fail now, with the known names, on a typo
        self.name = name
        self.root = root
        self.clip_len = clip_len
        self.width, self.height = width, height
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.clip_stride = clip_stride
        self.eval_clip_stride = eval_clip_stride or clip_stride
        self.augment = augment
        self.synthetic = dict(synthetic or {})
        self.cache_dir = cache_dir
        self.dataset_options = dataset_options
        self.data_root: Path | None = None
        self.datasets: dict[str, Any] = {}

    def prepare_data(self) -> None:
        if self.data_root is None:
            self.data_root = resolve_root(self.name, self.root, self.synthetic, self.cache_dir)

    def dataset(self, split: str):
        """The `split` data set (built on first use)."""
        if split not in self.datasets:
            self.prepare_data()
            self.datasets[split] = DATASETS.build(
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
            self.datasets[split].return_info = split != "train"
            log.info("%s split: %d clips from %s", split, len(self.datasets[split]), self.data_root)
            if len(self.datasets[split]) == 0:
                raise ValueError(
                    f"the {split} split of {self.data_root} has no clip of data.clip_len={self.clip_len} frames; "
                    "lower data.clip_len or add longer sequences"
                )
        return self.datasets[split]

    def setup(self, stage: str | None = None) -> None:
        if stage in ("fit", None):
            self.dataset("train")
            self.dataset("val")
        if stage == "validate":
            self.dataset("val")
        if stage in ("test", None):
            self.dataset("test")

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        dataset = self.dataset(split)
        batch_size = self.batch_size if split == "train" else self.eval_batch_size
        return DataLoader(
            dataset,
            batch_size=batch_size,
            shuffle=shuffle,
            # a last training batch of one clip breaks batch norm over 1x1 maps (Fast-SCNN's
            # pyramid pooling) and weighs a few clips as much as a full batch
            drop_last=split == "train" and len(dataset) > batch_size,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
