"""ckpt_path=last finds the checkpoint of the same job (task and overrides), not the newest."""

from __future__ import annotations

import errno
import os
import time

from motionnet_pl.training.checkpointing import (
    JOB_KEY_FILE,
    find_last_checkpoint,
    job_key,
    write_run_id,
)


def test_a_job_is_its_task_and_overrides_in_any_order():
    a = job_key("train", ["row=t1_spatial", "experiment=paper_table1"])
    assert a == job_key("train", ["experiment=paper_table1", "row=t1_spatial"])
    assert a == job_key("train", ["experiment=paper_table1", "row=t1_spatial", "ckpt_path=last"])
    assert a == job_key("train", ["experiment=paper_table1", "row=t1_spatial", "hydra.job.n=2"])
    assert a != job_key("train", ["experiment=paper_table1", "row=t1_all"])
    assert a != job_key("eval", ["row=t1_spatial", "experiment=paper_table1"])


def test_the_newest_checkpoint_of_another_job_is_not_resumed(tmp_path):
    ours, theirs = job_key("train", ["seed=1"]), job_key("train", ["seed=2"])
    paths = {}
    for name, key in (("a", ours), ("b", theirs), ("c", None)):  # c: no key (older run)
        d = tmp_path / name / "checkpoints"
        write_run_id([d], f"run-{name}", key)
        paths[name] = d / "last.ckpt"
        paths[name].write_bytes(b"x")
        time.sleep(0.01)
    os.utime(paths["b"])  # the other job's file is the newest
    assert (paths["a"].parent / JOB_KEY_FILE).read_text().strip() == ours
    assert find_last_checkpoint(tmp_path, key=ours) == paths["a"]
    assert find_last_checkpoint(tmp_path, key=theirs) == paths["b"]
    assert find_last_checkpoint(tmp_path, key=job_key("train", ["seed=3"])) is None
    assert find_last_checkpoint(tmp_path) == paths["b"]  # no key asked: the newest


def test_a_checkpoint_to_resume_that_is_empty_or_pickled_is_refused_before_any_run(tmp_path):
    import pytest
    import torch
    from omegaconf import OmegaConf

    from motionnet_pl.checkpoints.loader import CheckpointError
    from motionnet_pl.training.checkpointing import resolve_resume
    from tests.helpers import evil_checkpoint

    def cfg(path):
        return OmegaConf.create({"ckpt_path": str(path), "paths": {"output_dir": str(tmp_path)}})

    empty = tmp_path / "empty.ckpt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match="an empty file"):
        resolve_resume(cfg(empty))
    marker = tmp_path / "ran.txt"
    with pytest.raises(CheckpointError, match="not a readable weights-only checkpoint"):
        resolve_resume(cfg(evil_checkpoint(tmp_path / "evil.ckpt", marker)))
    assert not marker.exists()
    good = tmp_path / "good.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1)}}, good)
    with pytest.raises(CheckpointError, match="carries no run config"):  # an older file
        resolve_resume(cfg(good))
    testing = OmegaConf.merge(cfg(good), {"train": False})
    assert resolve_resume(testing) == (str(good), None)


class _FullDiskTrainer:
    """What ``atomic_save`` asks of a trainer, whose write fails half-way: no space left."""

    is_global_zero = True
    optimizers: list = []

    def __init__(self) -> None:
        import torch

        self.lightning_module = torch.nn.Linear(1000, 1000)  # 4 MB of weights

    def save_checkpoint(self, path: str, weights_only: bool = False) -> None:
        with open(path, "wb") as f:
            f.write(b"x" * 1000)  # a partial file, as a full disk leaves
        raise OSError(errno.ENOSPC, "No space left on device")


def test_disk_full_while_checkpointing_removes_the_temp_file_and_says_what_is_needed(tmp_path):
    import pytest

    from motionnet_pl.training.checkpointing import CheckpointSpaceError, atomic_save

    target = tmp_path / "last.ckpt"
    target.write_bytes(b"previous checkpoint")
    with pytest.raises(CheckpointSpaceError) as info:
        atomic_save(_FullDiskTrainer(), target)
    message = str(info.value)
    assert "No space left on device" in message and "needs about 4.0 MB" in message, message
    assert " MB free in " in message and "ckpt_path=last" in message and "\n" not in message
    assert target.read_bytes() == b"previous checkpoint"  # the previous one, whole
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]  # no temp file left


def test_temp_files_of_dead_writers_are_removed_at_the_next_start(tmp_path):
    import socket
    import subprocess
    import sys

    import torch
    from omegaconf import OmegaConf

    from motionnet_pl.training.checkpointing import remove_stale_temps, resolve_resume

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    host = socket.gethostname()
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    stale = folder / f".tmp-last.ckpt.{host}.{int(dead.stdout)}"
    live = folder / f".tmp-last.ckpt.{host}.{os.getppid()}"  # a writer still running
    other = folder / f".tmp-last.ckpt.another-host.{int(dead.stdout)}"
    for p in (stale, live, other):
        p.write_bytes(b"x" * 10)
    assert remove_stale_temps(folder) == [stale]
    assert live.exists() and other.exists()

    # At a resume, the resumed checkpoint's folder is cleaned first.
    stale.write_bytes(b"x")
    ckpt = folder / "last.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1)}}, ckpt)
    cfg = OmegaConf.create(
        {"ckpt_path": str(ckpt), "train": False, "paths": {"output_dir": str(tmp_path)}}
    )
    assert resolve_resume(cfg) == (str(ckpt), None)
    assert not stale.exists()


def _chain(tmp_path, stops: list[int]):
    """Train a linear model 4 epochs of 2 batches, stopped after each of ``stops`` steps and
    resumed from its ``last.ckpt`` (step checkpoints); the final trainer and weights."""
    import lightning as L
    import torch
    from torch.utils.data import DataLoader, TensorDataset

    from motionnet_pl.training.checkpointing import AtomicModelCheckpoint

    class Linear(L.LightningModule):
        def __init__(self) -> None:
            super().__init__()
            self.layer = torch.nn.Linear(2, 1)

        def training_step(self, batch, batch_idx):
            return ((self.layer(batch[0]) - 1.0) ** 2).mean()

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    # Two equal samples: the weights depend on how many steps ran, not on the batch order
    # (this loader is not resumable mid-epoch; the project's sampler is).
    data = TensorDataset(torch.ones(2, 2))
    ckpt = None
    for max_steps in [*stops, -1]:
        torch.manual_seed(0)
        step_ckpt = AtomicModelCheckpoint(
            dirpath=tmp_path, every_n_train_steps=1, save_top_k=0, save_last=True
        )
        trainer = L.Trainer(
            max_epochs=4,
            max_steps=max_steps,
            logger=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            callbacks=[step_ckpt],
            default_root_dir=tmp_path,
        )
        module = Linear()
        trainer.fit(module, DataLoader(data, batch_size=1), ckpt_path=ckpt)
        ckpt = str(tmp_path / "last.ckpt")
    return trainer, module.layer.weight.detach().clone()


def test_resumes_after_a_stop_at_an_epochs_last_batch_keep_the_uninterrupted_steps(tmp_path):
    """Lightning alone counts the epoch after such a resume as not started, and a second
    resume then trains steps again (10 instead of 8 here): ``repair_epoch_progress``."""
    import torch

    whole, want = _chain(tmp_path / "whole", [])
    assert whole.global_step == 8
    for stops in ([2, 3], [1, 2, 3], [2, 4, 5], [4, 5, 6]):
        trainer, got = _chain(tmp_path / "-".join(map(str, stops)), stops)
        assert trainer.global_step == 8 and trainer.current_epoch == 4, stops
        torch.testing.assert_close(got, want, rtol=0, atol=0)
