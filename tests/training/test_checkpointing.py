"""ckpt_path=last finds the checkpoint of the same job (task and overrides), not the newest."""

from __future__ import annotations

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
