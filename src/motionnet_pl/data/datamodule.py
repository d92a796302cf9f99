"""``MotionNetDataModule``: dataset root -> (synthetic world) -> cache -> DataLoaders."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import DataLoader

from motionnet_pl.data.cache_index import load_cache
from motionnet_pl.data.clips import DEFAULT_CLIP, ClipSettings
from motionnet_pl.data.dataset import ClipDataset, calibration_clips, collate
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.preprocess import preprocess
from motionnet_pl.data.sampler import ResumableDataLoader
from motionnet_pl.utils.locks import file_lock


def _has_dataset(root: Path) -> bool:
    return root.is_dir() and any(p.is_dir() and p.name.startswith("v1.0-") for p in root.iterdir())


def cache_variant_name(settings: ClipSettings) -> str:
    """``sync-none``, ``sync-icp``, ``points``, ``in0.5-0.5-1`` ... joined by ``_`` for the
    non-default input settings; "" for the defaults."""
    parts = []
    if settings.sync != "gt":
        parts.append(f"sync-{settings.sync}")
    if settings.points:
        parts.append("points" + (f"{settings.max_points}" if settings.max_points else ""))
    if settings.input_voxel_scale != (1.0, 1.0, 1.0):
        parts.append("in" + "-".join(f"{v:g}" for v in settings.input_voxel_scale))
    return "_".join(parts)


class MotionNetDataModule(L.LightningDataModule):
    """Batches of cached clips (ARCHITECTURE.md "Batches").

    ``root`` is the nuScenes-format dataset, ``cache_dir`` its clip cache. With ``synthetic``
    (keyword arguments of ``synth.generate_dataset``, e.g. ``{"num_scenes": 4, "seed": 0}``) a
    root holding no dataset is generated first. ``prepare_data`` builds the cache (resumable,
    cheap once built; ``splits`` and ``split`` as in ``preprocess``); without ``root`` the cache
    must already exist. ``pairs`` makes train items train pairs (for the temporal consistency
    losses); without pairs ``train_clips`` ("all": both clips of every pair, the release;
    "keyframes": one per keyframe) picks the single train clips; ``limit_clips`` caps each
    split.
    ``sync`` (gt, none, icp; None: from ``ego_compensation``),
    ``representation`` (bev, voxel, pillar), ``input_voxel_scale`` and ``max_points``: see
    ``clips.ClipSettings`` (whose defaults these are; ``clip_settings`` holds them).
    ``cache_variant="auto"`` appends ``_<variant>`` to ``cache_dir`` for non-default such
    settings (``cache_variant_name``), so that each gets its own cache and the default keeps its
    folder; any other string is appended as given, "" none.
    ``strict_categories`` False maps unknown category names to "others" (see ``preprocess``).
    """

    def __init__(
        self,
        cache_dir: str,
        root: str | None = None,
        synthetic: dict | None = None,
        grid: Grid | dict | None = None,
        num_frames: int = DEFAULT_CLIP.num_frames,
        frame_spacing: int = DEFAULT_CLIP.frame_spacing,
        future_steps: int = DEFAULT_CLIP.future_steps,
        ego_compensation: bool = DEFAULT_CLIP.ego_compensation,
        workers: int = 1,
        splits: dict | None = None,
        split: str = "auto",
        on_error: str = "skip",
        on_bad_clip: str = "raise",
        batch_size: int = 8,
        eval_batch_size: int = 1,
        num_workers: int = 0,
        pin_memory: bool = False,
        persistent_workers: bool = False,
        pairs: bool = False,
        train_clips: str = "all",
        limit_clips: int | None = None,
        progress: bool = True,
        sync: str | None = DEFAULT_CLIP.sync,
        representation: str = DEFAULT_CLIP.representation,
        input_voxel_scale: tuple[float, float, float]
        | list[float] = DEFAULT_CLIP.input_voxel_scale,
        max_points: int = DEFAULT_CLIP.max_points,
        cache_variant: str | None = "auto",
        strict_categories: bool = DEFAULT_CLIP.strict_categories,
    ) -> None:
        super().__init__()
        self.cache_dir = str(cache_dir)
        self.root = None if root is None else str(root)
        self.synthetic = None if synthetic is None else dict(synthetic)
        # One ClipSettings from the arguments: validates and resolves sync / representation /
        # scale once, at construction, and is what preprocess and load_cache are given.
        self.clip_settings = ClipSettings(
            grid if grid is not None else Grid(),
            num_frames,
            frame_spacing,
            future_steps,
            bool(ego_compensation),
            sync=sync,
            representation=representation,
            input_voxel_scale=tuple(input_voxel_scale),
            max_points=max_points,
            strict_categories=bool(strict_categories),
        )
        variant = (
            cache_variant_name(self.clip_settings) if cache_variant == "auto" else cache_variant
        )
        if variant:
            self.cache_dir = f"{self.cache_dir}_{variant}"
        self.workers = int(workers)
        self.splits = None if splits is None else {k: list(v) for k, v in dict(splits).items()}
        self.split = split
        self.on_error = on_error
        self.on_bad_clip = on_bad_clip
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size)
        self.num_workers = int(num_workers)
        self.pin_memory = bool(pin_memory)
        self.persistent_workers = bool(persistent_workers) and self.num_workers > 0
        self.pairs = bool(pairs)
        self.train_clips = train_clips
        self.limit_clips = limit_clips
        self.progress = progress
        self.datasets: dict[str, ClipDataset] = {}
        self.predict_split = "test"

    @property
    def grid(self) -> Grid:
        return self.clip_settings.grid

    @property
    def num_frames(self) -> int:
        return self.clip_settings.num_frames

    @property
    def frame_spacing(self) -> int:
        return self.clip_settings.frame_spacing

    @property
    def future_steps(self) -> int:
        return self.clip_settings.future_steps

    @property
    def ego_compensation(self) -> bool:
        return self.clip_settings.ego_compensation

    @property
    def sync(self) -> str:
        return self.clip_settings.sync

    @property
    def representation(self) -> str:
        return self.clip_settings.representation

    def _expected_config(self) -> dict:
        return self.clip_settings.cache_fields()

    def prepare_data(self) -> None:
        if self.root is None:
            return
        root = Path(self.root)
        if self.synthetic is not None:
            # One generator at a time: a second job waits, then finds the world complete.
            lock = root.with_name(f".{root.name}.lock")
            with file_lock(lock, f"the synthetic world {root}", optional=True):
                if not _has_dataset(root):
                    from motionnet_pl.data.synth import generate_dataset

                    generate_dataset(root, **{"progress": self.progress, **self.synthetic})
        preprocess(
            root,
            self.cache_dir,
            self.clip_settings,
            workers=self.workers,
            splits=self.splits,
            split=self.split,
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
                    on_bad_clip=self.on_bad_clip,
                    clips=self.train_clips if split == "train" else "keyframes",
                )

    def _loader(self, split: str, batch_size: int, shuffle: bool) -> DataLoader:
        if split not in self.datasets:
            raise RuntimeError(f"no {split!r} dataset: call setup() first, or the cache lacks it")
        # Shuffling: an order fixed by (seed, epoch) and a position saved in checkpoints, so a
        # run resumed mid-epoch sees the batches an uninterrupted one would (fault.py).
        loader = ResumableDataLoader if shuffle else DataLoader
        extra = {}
        if not shuffle and torch.distributed.is_available() and torch.distributed.is_initialized():
            # Evaluation under DDP: every clip exactly once over the ranks (Lightning's default
            # sampler pads the split by repeating clips); the metrics gather uneven shards.
            extra["sampler"] = UnrepeatedDistributedSampler(self.datasets[split], shuffle=False)
        return loader(
            self.datasets[split],
            batch_size=batch_size,
            **extra,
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

    def calibration_batches(self, clips: int = 16):
        """``dataset.calibration_clips`` of this datamodule's cache (its config checked)."""
        manifest = load_cache(self.cache_dir, self._expected_config())
        return calibration_clips(self.cache_dir, clips, manifest)

    def predict_dataloader(self) -> DataLoader:
        """``trainer.predict``: the clips of ``predict_split`` (default the test split)."""
        return self._loader(self.predict_split, self.eval_batch_size, shuffle=False)
