"""deploy.api: load a checkpoint or an MLflow run; predict on a clip, a cache, a stream."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from motionnet_pl.checkpoints.loader import CheckpointError
from motionnet_pl.deploy.api import Prediction, load
from tests.checkpoints.test_backbone_checkpoints import backbone_config, trained_checkpoint
from tests.helpers import mlflow_runs

ROOT = Path(__file__).resolve().parents[2]


def _cache(smoke_data: Path) -> Path:
    return next((smoke_data / "synthetic").glob("world_*_cache/f5_g8.0"))


def test_predictions_of_a_cache_a_clip_and_a_stream_are_the_modules(tmp_path, smoke_data):
    from motionnet_pl.data.cache_index import load_cache
    from motionnet_pl.data.dataset import ClipDataset, collate
    from motionnet_pl.data.nuscenes import NuScenesReader
    from motionnet_pl.deploy.streaming import StreamingPredictor

    cfg = backbone_config("model/backbone=stpn_tsm", "experiment=smoke")  # 64 x 64 cells
    path, module = trained_checkpoint(tmp_path, cfg)
    model = load(path)
    cache = _cache(smoke_data)
    preds = list(model.predict_cache(cache, split="train", batch_size=2))
    dataset = ClipDataset(cache, "train", manifest=load_cache(cache))
    assert [c for p in preds for c in p.clip_id] == [d["clip_id"] for d in dataset]
    batch = collate([dataset[0], dataset[1]])
    with torch.no_grad():
        want = module.predict_step(batch, 0)  # what trainer.predict gives
    first = preds[0]
    assert first.disp.shape == (2, 20, 2, 64, 64) and first.cls.dtype == torch.int64
    for key in ("disp", "cls", "state"):
        torch.testing.assert_close(getattr(first, key), want[key])
    one = model.predict(batch["bev"][1].bool())  # one clip [T, Z, H, W], occupancy
    assert isinstance(one, Prediction) and one.clip_id is None
    # Alone, not in a batch of two: the same up to the summation order.
    torch.testing.assert_close(one.disp[0], want["disp"][1], rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match=r"T, Z, H, W = \(5, 13, 64, 64\).*got \[5, 13, 32, 32\]"):
        model.predict(torch.zeros(5, 13, 32, 32))

    # A stream of sweeps: the StreamingPredictor of the checkpoint's settings and jitter.
    world = next((smoke_data / "synthetic").glob("world_*_n3"))
    reader = NuScenesReader(world)
    sweeps = reader.lidar_sweeps(reader.scenes[0]["token"])[:6]
    stream = [
        (reader.load_points(sd), reader.sensor_to_global(sd), sd["timestamp"]) for sd in sweeps
    ]
    got = list(model.predict_stream(stream))
    by_hand = StreamingPredictor(
        module.net, model.settings, postprocess=cfg.postprocess, fast={"compile": False}
    )
    for (points, pose, stamp), pred in zip(stream, got, strict=True):
        expected = by_hand.push(points, pose, stamp)
        assert pred.timestamp == stamp and (pred.cls == expected.cls).all()
        torch.testing.assert_close(torch.from_numpy(pred.disp), torch.from_numpy(expected.disp))
    assert got[-1].history_complete is False and got[0].cls.shape == (64, 64)


def test_a_cache_of_another_grid_is_refused_by_name(tmp_path, smoke_data):
    path, _ = trained_checkpoint(
        tmp_path,
        backbone_config(
            "model/backbone=stpn", "data.grid.x_range=[-4,4]", "data.grid.y_range=[-4,4]"
        ),
    )
    cache = _cache(smoke_data)
    with pytest.raises(
        CheckpointError, match=rf"the cache {re.escape(str(cache))} is on the grid x \[-8"
    ):
        next(load(path).predict_cache(cache))


def test_a_run_loads_as_its_checkpoint_does(home):
    client, runs = mlflow_runs(home, "motionnet-smoke")
    (trained,) = [r for r in runs if "train/loss" in r.data.metrics]
    by_run = load(run_id=trained.info.run_id, tracking_uri=f"sqlite:///{home}/runs/mlflow.db")
    (best,) = next((home / "runs" / "train").glob("*/checkpoints")).glob("epoch*.ckpt")
    by_file = load(best)
    assert by_run.settings == by_file.settings and by_run.config["model"] == by_file.config["model"]
    bev = torch.zeros(5, 13, 64, 64)
    bev[:, 3:6, 20:30, 20:30] = 1
    a, b = by_run.predict(bev), by_file.predict(bev)
    for key in ("disp", "cls", "state"):
        torch.testing.assert_close(getattr(a, key), getattr(b, key))
    with pytest.raises(ValueError, match="a checkpoint path or an MLflow run_id, one of them"):
        load()


def test_the_readme_python_api_snippet_runs_as_written(home, tmp_path, monkeypatch, capsys):
    """README's "Python API" block, in a folder whose ``runs/train/DATE`` is the smoke run."""
    text = (ROOT / "README.md").read_text()
    (code,) = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "deploy.api" in b]
    assert 3 <= len(code.strip().splitlines()) <= 6
    job = next((home / "runs" / "train").glob("*/checkpoints/last.ckpt")).parent
    (tmp_path / "runs" / "train" / "DATE").mkdir(parents=True)
    (tmp_path / "runs" / "train" / "DATE" / "checkpoints").symlink_to(job)
    (tmp_path / "data_cache").symlink_to(home / "data_cache")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "torch.Size([1, 64, 64]) torch.Size([1, 20, 2, 64, 64])" in out
