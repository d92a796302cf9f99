"""A finished cache (and its synthetic world) opens on a read-only mount: nothing is written.

The tests run as any user (root ignores file modes), so the mount is simulated: every
file-system call that would create, change or remove something under the folder raises
``EROFS``, as a read-only mount does, and is recorded.
"""

from __future__ import annotations

import builtins
import errno
import io
import os
from pathlib import Path

import pytest

from motionnet_pl.data.datamodule import MotionNetDataModule

GRID = {"x_range": [-8, 8], "y_range": [-8, 8]}  # H = W = 64, Z = 13
SYNTHETIC = {"num_scenes": 2, "duration_s": 3.5, "seed": 0, "splits": (0.5, 0.5, 0.0)}
_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND


def read_only(monkeypatch, folder: Path) -> list[str]:
    """Make ``folder`` behave as a read-only mount; returns the list of refused writes."""
    folder = str(folder.resolve())
    refused: list[str] = []

    def inside(path) -> bool:
        try:
            p = os.path.abspath(os.fspath(path))
        except TypeError:
            return False  # a file descriptor
        return p == folder or p.startswith(folder + os.sep)

    def refuse(what: str, path) -> None:
        refused.append(f"{what} {path}")
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    def wrap(name: str, check):
        real = getattr(os, name)

        def fn(*args, **kwargs):
            if check(*args, **kwargs):
                refuse(name, args[0])
            return real(*args, **kwargs)

        monkeypatch.setattr(os, name, fn)

    wrap("open", lambda path, flags, *a, **k: inside(path) and flags & _WRITE_FLAGS)
    for name in ("mkdir", "unlink", "remove", "rmdir", "chmod", "utime"):
        wrap(name, lambda path, *a, **k: inside(path))
    for name in ("replace", "rename"):
        wrap(name, lambda src, dst, *a, **k: inside(src) or inside(dst))
    real_open = io.open

    def opener(file, mode="r", *args, **kwargs):
        if inside(file) and any(c in mode for c in "wax+"):
            refuse("open", file)
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", opener)
    monkeypatch.setattr(io, "open", opener)
    return refused


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A synthetic world and its finished cache (one per module: the test that damages a clip
    comes last)."""
    data = tmp_path_factory.mktemp("read_only") / "data"
    _datamodule(data).prepare_data()
    return data


def _datamodule(data: Path) -> MotionNetDataModule:
    """The default flow's datamodule: synthetic world and cache under ``data``."""
    return MotionNetDataModule(
        cache_dir=str(data / "cache"),
        root=str(data / "world"),
        synthetic=SYNTHETIC,
        grid=GRID,
        batch_size=1,
        progress=False,
    )


def test_a_finished_cache_opens_on_a_read_only_mount(finished, monkeypatch):
    refused = read_only(monkeypatch, finished)
    before = {p: p.stat().st_mtime_ns for p in finished.rglob("*")}
    dm = _datamodule(finished)
    dm.prepare_data()  # the default flow: world check, cache check, manifest
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert tuple(batch["bev"].shape) == (1, 5, 13, 64, 64)
    # Only the locks' files were tried for writing (a read-only mount refuses it; the lock
    # then holds through a read-only descriptor): nothing else.
    assert [r for r in refused if not r.endswith(".lock")] == []
    assert {p: p.stat().st_mtime_ns for p in finished.rglob("*")} == before


def test_the_simulated_mount_refuses_writes(finished, monkeypatch):
    """The check above can fail: a cache that needs a write is refused on this mount."""
    from motionnet_pl.data import cache
    from motionnet_pl.data.cache import CacheWriteError

    victim = next((finished / "cache").rglob("*.npz"))
    victim.write_bytes(victim.read_bytes()[:50])  # damaged: preprocessing must rebuild it
    refused = read_only(monkeypatch, finished)
    with pytest.raises(CacheWriteError, match="read-only file system"):
        _datamodule(finished).prepare_data()
    assert refused and not cache.is_valid_clip(victim)
