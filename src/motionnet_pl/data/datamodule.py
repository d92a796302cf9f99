"""``MotionNetDataModule``: dataset root -> (synthetic world) -> cache -> DataLoaders."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader

from motionnet_pl.data.dataset import ClipDataset, collate
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.preprocess import load_cache, preprocess


def _has_dataset(root: Path) -> bool:
    return root.is_dir() and any(p.is_dir() and p.name.startswith("v1.0-") for p in root.iterdir())


class MotionNetDataModule(L.LightningDataModule):
    """Batches of cached clips (ARCHITECTURE.md "Batches").

    ``root`` is the nuScenes-format dataset, ``cache_dir`` its clip cache. With ``synthetic``
    (keyword arguments of ``synth.generate_dataset``, e.g. ``{"num_scenes": 4, "seed": 0}``) a
    root holding no dataset is generated first. ``prepare_data`` builds the cache (resumable,
    cheap once built; ``splits`` as in ``preprocess``); without ``root`` the cache must already
    exist. ``pairs`` makes train items train pairs (for the temporal consistency losses);
    ``limit_clips`` caps each split.
    """

    def __init__(
        self,
        cache_dir: str,
        root: str | None = None,
        synthetic: dict | None = None,
        grid: Grid | dict | None = None,
        num_frames: int = 5,
        frame_spacing: int = 4,
        future_steps: int = 20,
        ego_compensation: bool = True,
        workers: int = 1,
        splits: dict | None = None,
        on_error: str = "skip",
        batch_size: int = 8,
        eval_batch_size: int = 1,
        num_workers: int = 0,
        pin_memory: bool = False,
        persistent_workers: bool = False,
        pairs: bool = False,
        limit_clips: int | None = None,
        progress: bool = True,
    ) -> None:
        super().__init__()
        if isinstance(grid, Grid):
            self._grid = grid
        else:
            self._grid = Grid(**dict(grid)) if grid else Grid()
        self.cache_dir = str(cache_dir)
        self.root = None if root is None else str(root)
        self.synthetic = None if synthetic is None else dict(synthetic)
        self._num_frames = int(num_frames)
        self.frame_spacing = int(frame_spacing)
        self.future_steps = int(future_steps)
        self.ego_compensation = bool(ego_compensation)
        self.workers = int(workers)
        self.splits = None if splits is None else {k: list(v) for k, v in dict(splits).items()}
        self.on_error = on_error
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size)
        self.num_workers = int(num_workers)
        self.pin_memory = bool(pin_memory)
        self.persistent_workers = bool(persistent_workers) and self.num_workers > 0
        self.pairs = bool(pairs)
        self.limit_clips = limit_clips
        self.progress = progress
        self.datasets: dict[str, ClipDataset] = {}

    @property
    def grid(self) -> Grid:
        return self._grid

    @property
    def num_frames(self) -> int:
        return self._num_frames

    def _expected_config(self) -> dict:
        return {
            "grid": self._grid.to_dict(),
            "num_frames": self._num_frames,
            "frame_spacing": self.frame_spacing,
            "future_steps": self.future_steps,
            "ego_compensation": self.ego_compensation,
        }

    def prepare_data(self) -> None:
        if self.root is None:
            return
        root = Path(self.root)
        if self.synthetic is not None and not _has_dataset(root):
            from motionnet_pl.data.synth import generate_dataset

            generate_dataset(root, **{"progress": self.progress, **self.synthetic})
        preprocess(
            root,
            self.cache_dir,
            grid=self._grid,
            num_frames=self._num_frames,
            frame_spacing=self.frame_spacing,
            future_steps=self.future_steps,
            ego_compensation=self.ego_compensation,
            workers=self.workers,
            splits=self.splits,
            progress=self.progress,
            train_pairs=True,
            on_error=self.on_error,
        )

    def setup(self, stage: str | None = None) -> None:
        manifest = load_cache(self.cache_dir, self._expected_config())
        for split in ("train", "val", "test"):
            if split in manifest["splits"] and split not in self.datasets:
                self.datasets[split] = ClipDataset(
                    self.cache_dir,
                    split,
                    manifest=manifest,
                    pairs=self.pairs and split == "train",
                    dtype=torch.float32,
                    limit=self.limit_clips,
                )

    def _loader(self, split: str, batch_size: int, shuffle: bool) -> DataLoader:
        if split not in self.datasets:
            raise RuntimeError(f"no {split!r} dataset: call setup() first, or the cache lacks it")
        return DataLoader(
            self.datasets[split],
            batch_size=batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers,
            collate_fn=collate,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.batch_size, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", self.eval_batch_size, shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", self.eval_batch_size, shuffle=False)
