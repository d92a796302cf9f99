"""Concurrent first use: the synthetic world and the cache are each built by one process while
the others wait (and say so), then find them complete; a 4-job multirun on a fresh home (which
also creates the MLflow store, under ``fault.prepare_tracking_store``'s lock) succeeds."""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time

import pytest

from motionnet_pl.data import cache
from motionnet_pl.data.preprocess import LOCK_NAME
from motionnet_pl.utils.locks import file_lock
from tests.helpers import BIN, fast_overrides, run_app

ARGS = ["--frames", "2", "--grid-crop", "4", "--no-progress", "--workers", "1"]
# 2 scenes of 71 sweeps: synth-0000 train (2 pairs), synth-0001 val (2 clips).
SYNTHETIC = {"num_scenes": 2, "duration_s": 3.5, "seed": 0, "splits": (0.5, 0.5, 0.0)}


class Holder(threading.Thread):
    """Holds ``file_lock(path)`` from start until ``release`` is set (and runs ``work``)."""

    def __init__(self, path, work=None) -> None:
        super().__init__(daemon=True)
        self.path, self.work = path, work
        self.locked, self.release = threading.Event(), threading.Event()

    def run(self) -> None:
        with file_lock(self.path, "the test"):
            self.locked.set()
            if self.work is not None:
                self.work()
            self.release.wait(60)


def test_a_waiter_says_it_waits_and_gets_the_lock_once_free(tmp_path, capsys):
    lock = tmp_path / "x.lock"
    holder = Holder(lock)
    holder.start()
    assert holder.locked.wait(10)
    threading.Timer(0.3, holder.release.set).start()
    start = time.monotonic()
    with file_lock(lock, "the thing") as locked:
        waited = time.monotonic() - start
        assert locked is True
        assert lock.read_text().strip() == str(os.getpid())
    holder.join(10)
    assert waited >= 0.25
    err = capsys.readouterr().err
    assert err == f"waiting for the thing: {lock} is locked by process {os.getpid()}\n"
    with file_lock(lock, "the thing"):  # free now: no message
        pass
    assert capsys.readouterr().err == ""


def test_an_unwritable_folder_gives_no_lock_only_when_optional(tmp_path, monkeypatch):
    import errno

    real = os.open

    def refuse(path, flags, *a):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(os, "open", refuse)
    with file_lock(tmp_path / "y.lock", "it", optional=True) as locked:
        assert locked is False
    with pytest.raises(OSError, match="Read-only"), file_lock(tmp_path / "y.lock", "it"):
        pass
    monkeypatch.setattr(os, "open", real)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from motionnet_pl.data.synth import generate_dataset

    root = tmp_path_factory.mktemp("first_use_world")
    generate_dataset(root, **SYNTHETIC, progress=False)
    return root


def _preprocess_cmd(world, out):
    return [str(BIN / "motionnet-data"), "preprocess", "--root", str(world), "--out", str(out)]


def test_a_second_preprocess_waits_for_the_first_and_keeps_its_temp_files(world, tmp_path):
    reference = tmp_path / "reference"
    assert subprocess.run(_preprocess_cmd(world, reference) + ARGS, timeout=300).returncode == 0
    out = tmp_path / "cache"
    # The first writer (this process) holds the cache's lock, one clip file in flight.
    in_flight = out / "train" / "synth-0000" / f"{cache.TEMP_PREFIX}x.npz.{os.getpid()}.abc"
    in_flight.parent.mkdir(parents=True)
    in_flight.write_bytes(b"half")
    holder = Holder(out / LOCK_NAME)
    holder.start()
    assert holder.locked.wait(10)
    second = subprocess.Popen(
        _preprocess_cmd(world, out) + ARGS,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = second.stderr.readline()  # blocks until the second says it waits
        assert line == (
            f"waiting for the cache at {out}: {out / LOCK_NAME} is locked by process "
            f"{os.getpid()}\n"
        )
        assert second.poll() is None and not (out / "manifest.json").exists()
    finally:
        holder.release.set()
    stdout, stderr = second.communicate(timeout=300)
    assert second.returncode == 0, stderr
    assert "skipped: 0" in stdout
    manifest = json.loads((out / "manifest.json").read_text())
    want = json.loads((reference / "manifest.json").read_text())
    assert manifest["splits"] == want["splits"] and manifest["skipped"] == []
    assert in_flight.read_bytes() == b"half"  # a live writer's temp file is its own


def test_the_synthetic_world_is_generated_once_while_others_wait(
    world, tmp_path, monkeypatch, capsys
):
    import shutil

    import motionnet_pl.data.synth as synth
    from motionnet_pl.data.datamodule import MotionNetDataModule

    root = tmp_path / "world"
    calls = []
    monkeypatch.setattr(synth, "generate_dataset", lambda *a, **k: calls.append(a))
    # Another job holds the world's lock while it writes the world (a copy of the same one).
    holder = Holder(root.with_name(f".{root.name}.lock"), lambda: shutil.copytree(world, root))
    holder.start()
    assert holder.locked.wait(10)
    threading.Timer(0.5, holder.release.set).start()
    dm = MotionNetDataModule(
        cache_dir=str(tmp_path / "cache"),
        root=str(root),
        synthetic=SYNTHETIC,
        grid={"x_range": [-4, 4], "y_range": [-4, 4]},
        progress=False,
    )
    dm.prepare_data()
    holder.join(60)
    assert calls == []  # found complete after the wait: not generated a second time
    assert f"waiting for the synthetic world {root}" in capsys.readouterr().err
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 4  # both clips of the 2 train pairs (train_clips=all)


@pytest.mark.slow  # four training processes at once on a fresh home
def test_a_four_job_multirun_on_a_fresh_home_succeeds(tmp_path):
    from mlflow.tracking import MlflowClient

    data_dir = tmp_path / "data_cache"
    proc = run_app(
        "motionnet-train",
        tmp_path,
        "-m",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=4",
        *fast_overrides(data_dir),
        "logger.experiment_name=first-use",
        "trainer.limit_train_batches=1",
        "seed=1,2,3,4",
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/runs/mlflow.db")
    exp = client.get_experiment_by_name("first-use")
    runs = client.search_runs([exp.experiment_id])
    parents = {r.data.tags.get("mlflow.parentRunId") for r in runs}
    jobs = [r for r in runs if r.info.run_id not in parents]
    assert len(jobs) == 4 and all(r.info.status == "FINISHED" for r in jobs)
    (world,) = [
        p
        for p in (data_dir / "synthetic").glob("world_*")
        if p.suffix != ".lock" and not p.name.endswith("_cache")
    ]
    (cache_dir,) = (data_dir / "synthetic").glob("world_*_cache/*")
    manifest = json.loads((cache_dir / "manifest.json").read_text())
    assert manifest["skipped"] == [] and manifest["counts"]["train"]["clips"] > 0
    assert (world / "splits.json").is_file()
