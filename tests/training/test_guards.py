"""Bad data at load time, non-finite losses, the resumable shuffle, atomic checkpoints."""

from __future__ import annotations

import logging

import lightning as L
import numpy as np
import pytest
import torch
from torch import nn

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.sampler import ResumableDataLoader
from motionnet_pl.training.checkpointing import AtomicModelCheckpoint
from motionnet_pl.training.guards import NonFiniteLossError, NonFiniteLossGuard


# ----------------------------------------------------------------------------- bad clip files
@pytest.fixture(scope="module")
def built_cache(tmp_path_factory):
    """A tiny cache (32 x 32 grid, 2 frames) of the synthetic world: its dataset and manifest."""
    from motionnet_pl.data.grid import Grid
    from motionnet_pl.data.preprocess import preprocess
    from motionnet_pl.data.synth import generate_dataset

    root = tmp_path_factory.mktemp("world")
    generate_dataset(root, num_scenes=1, seed=0, duration_s=3.5, progress=False, splits=(1, 0, 0))
    out = root / "cache"
    grid = Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0))
    preprocess(root, out, grid=grid, num_frames=2, progress=False)
    return out


def _dataset(out, policy="raise"):
    from motionnet_pl.data.dataset import ClipDataset

    return ClipDataset(out, "train", on_bad_clip=policy)


def _corrupt(path, how):
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        return "corrupt or truncated"
    arrays = dict(np.load(path, allow_pickle=False))
    if how == "nan_target":
        arrays["disp"] = arrays["disp"].copy()
        arrays["disp"].flat[0] = np.nan
        message = "field 'disp' has non-finite values"
    else:  # a clip of another grid than the manifest's
        arrays["shape"] = arrays["shape"] * np.array([1, 1, 2, 2])
        message = "field 'shape' is"
    np.savez(path, **arrays)
    return message


@pytest.mark.parametrize("how", ["truncated", "nan_target", "shape"])
def test_a_bad_clip_file_is_named_or_skipped_and_counted(built_cache, tmp_path, how):
    import shutil

    out = tmp_path / "cache"
    shutil.copytree(built_cache, out)
    ds = _dataset(out)
    assert len(ds) >= 2
    bad = cache.clip_path(out, "train", ds.items[0])
    message = _corrupt(bad, how)
    with pytest.raises(CacheError) as err:
        ds[0]
    assert str(bad) in str(err.value) and message in str(err.value)

    skipping = _dataset(out, "skip")
    item = skipping[0]
    assert item["clip_id"] == ds.items[1]  # the next good clip stands in
    assert list(skipping.bad_clips) == [ds.items[0]]
    assert message in skipping.bad_clips[ds.items[0]]


# ------------------------------------------------------------------------- non-finite losses
class _Toy(L.LightningModule):
    """y = w x; the batch whose clip id is ``bad`` has a NaN target."""

    def __init__(self):
        super().__init__()
        self.w = nn.Parameter(torch.ones(1))

    def training_step(self, batch, batch_idx):
        return ((self.w * batch["x"] - batch["y"]) ** 2).mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def _loader():
    items = [
        {"x": torch.ones(1), "y": torch.full((1,), v), "clip_id": cid}
        for v, cid in ((2.0, "s_0001"), (float("nan"), "s_0002"), (2.0, "s_0003"))
    ]

    def collate(batch):
        return {
            "x": torch.stack([b["x"] for b in batch]),
            "y": torch.stack([b["y"] for b in batch]),
            "clip_id": [b["clip_id"] for b in batch],
        }

    return torch.utils.data.DataLoader(items, batch_size=1, collate_fn=collate)


def _fit(policy):
    guard = NonFiniteLossGuard(policy=policy)
    model = _Toy()
    trainer = L.Trainer(
        max_epochs=1,
        callbacks=[guard],
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
    )
    return trainer, model, guard


def test_a_nan_loss_is_reported_with_its_clips_and_skipped(caplog):
    trainer, model, guard = _fit("skip")
    with caplog.at_level(logging.WARNING, logger="motionnet_pl.training.guards"):
        trainer.fit(model, _loader())
    # By hand: w=1, target 2, SGD lr 0.1 on (w - 2)^2: w -> 1 + 0.1 * 2 * 1 = 1.2, the NaN step
    # is skipped, then w -> 1.2 + 0.1 * 2 * 0.8 = 1.36.
    assert model.w.item() == pytest.approx(1.36)
    assert guard.events == [{"step": 1, "epoch": 0, "loss": "nan", "clip_ids": ["s_0002"]}]
    assert "s_0002" in caplog.text and "step skipped" in caplog.text


def test_a_nan_loss_stops_the_run_under_policy_stop():
    trainer, model, guard = _fit("stop")
    with pytest.raises(NonFiniteLossError, match="s_0002.*policy=stop"):
        trainer.fit(model, _loader())
    assert model.w.item() == pytest.approx(1.2)  # the NaN step was not applied


# ------------------------------------------------------------------------ resumable shuffle
def test_the_shuffle_resumes_at_the_batch_where_it_stopped():
    data = list(range(10))
    a = ResumableDataLoader(data, batch_size=2, seed=3)
    a.sampler.set_epoch(1)
    it = iter(a)
    head = [next(it).tolist() for _ in range(2)]
    state = a.state_dict()
    assert state == {"epoch": 1, "batches": 2}
    rest = [b.tolist() for b in it]

    b = ResumableDataLoader(data, batch_size=2, seed=3)
    b.load_state_dict(state)
    assert [x.tolist() for x in b] == rest  # the three batches not yet seen, same order
    flat = sorted(v for batch in head + rest for v in batch)
    assert flat == data
    b.sampler.set_epoch(2)  # the next epoch: a whole, other permutation
    assert sorted(v for x in b for v in x.tolist()) == data


# ---------------------------------------------------------------------- atomic checkpoints
def test_a_checkpoint_write_that_dies_leaves_the_previous_file_whole(tmp_path, monkeypatch):
    cb = AtomicModelCheckpoint(dirpath=tmp_path)
    target = tmp_path / "last.ckpt"
    target.write_bytes(b"previous")

    class Trainer:
        global_step, is_global_zero, loggers = 5, True, []

        def save_checkpoint(self, path, weights_only=False):
            with open(path, "wb") as f:
                f.write(b"half")
            raise KeyboardInterrupt  # killed mid-write

    with pytest.raises(KeyboardInterrupt):
        cb._save_checkpoint(Trainer(), str(target))
    assert target.read_bytes() == b"previous"

    class Good(Trainer):
        def save_checkpoint(self, path, weights_only=False):
            with open(path, "wb") as f:
                f.write(b"new")

    cb._save_checkpoint(Good(), str(target))
    assert target.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]  # no temp file left


def test_a_clip_edited_after_the_manifest_is_named_or_skipped(tmp_path):
    """A well-formed edit (same shapes, finite values) is caught by the manifest's sha256."""
    from motionnet_pl.data import cache as cache_mod
    from motionnet_pl.data.dataset import ClipDataset
    from motionnet_pl.data.grid import Grid
    from motionnet_pl.data.preprocess import preprocess
    from motionnet_pl.data.synth import generate_dataset

    root = tmp_path / "world"
    generate_dataset(root, num_scenes=1, seed=0, duration_s=3.5, progress=False, splits=(1, 0, 0))
    out = tmp_path / "cache"
    preprocess(root, out, grid=Grid(x_range=(-4, 4), y_range=(-4, 4)), progress=False)
    ds = ClipDataset(out, "train")
    cid = ds.items[0]
    path = cache_mod.clip_path(out, "train", cid)
    clip = cache_mod.read_clip(path)
    clip["disp"] = clip["disp"] + 1.0  # still valid: same shape, finite
    cache_mod.write_clip(path, clip)
    with pytest.raises(CacheError, match="changed after the manifest") as err:
        ds[0]
    assert cid in str(err.value)
    skipping = ClipDataset(out, "train", on_bad_clip="skip")
    item = skipping[0]
    assert item["clip_id"] != cid and cid in skipping.bad_clips
