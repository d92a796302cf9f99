"""A killed `motionnet-data preprocess` resumes exactly; a full or read-only disk says so."""

from __future__ import annotations

import errno
import json
import signal
import subprocess
import time

import numpy as np
import pytest

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheWriteError
from tests.helpers import BIN

ARGS = ["--frames", "2", "--grid-crop", "4", "--no-progress", "--workers", "1"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from motionnet_pl.data.synth import generate_dataset

    root = tmp_path_factory.mktemp("pre_world")
    generate_dataset(root, num_scenes=4, seed=1, duration_s=4.5, progress=False)
    return root


@pytest.fixture(scope="module")
def small_world(tmp_path_factory):
    """One scene: enough clips for the disk to refuse after the second."""
    from motionnet_pl.data.synth import generate_dataset

    root = tmp_path_factory.mktemp("small_world")
    generate_dataset(root, num_scenes=1, seed=1, duration_s=3.5, progress=False, splits=(1, 0, 0))
    return root


def _preprocess(world, out, **kw):
    return subprocess.run(
        [str(BIN / "motionnet-data"), "preprocess", "--root", str(world), "--out", str(out), *ARGS],
        capture_output=True,
        text=True,
        timeout=300,
        **kw,
    )


def _clip_files(out):
    return sorted(p.relative_to(out) for p in out.rglob("*.npz"))


@pytest.mark.slow  # a preprocessing process killed and rerun on a four-scene world
def test_killed_preprocess_resumes_without_partial_or_duplicate_clips(world, tmp_path):
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    assert _preprocess(world, whole).returncode == 0
    reference = json.loads((whole / "manifest.json").read_text())
    n_files = len(_clip_files(whole))
    assert n_files >= 4

    proc = subprocess.Popen(
        [str(BIN / "motionnet-data"), "preprocess", "--root", str(world), "--out", str(broken)]
        + ARGS,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(_clip_files(broken) if broken.exists() else []) < 2:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    assert not (broken / "manifest.json").exists()  # killed before the end
    assert 2 <= len(_clip_files(broken)) < n_files

    assert _preprocess(world, broken).returncode == 0
    manifest = json.loads((broken / "manifest.json").read_text())
    assert manifest == reference
    assert _clip_files(broken) == _clip_files(whole)  # nothing partial, nothing extra
    assert not list(broken.rglob(cache.TEMP_PREFIX + "*"))
    for rel in _clip_files(whole):
        a, b = np.load(whole / rel, allow_pickle=False), np.load(broken / rel, allow_pickle=False)
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{rel}:{key}")
    clips = [c for s in manifest["splits"].values() for c in s["clips"]]
    assert len(clips) == len(set(clips))


def _fail_writes(monkeypatch, code, after=0):
    real = cache.tempfile.mkstemp
    calls = {"n": 0}

    def mkstemp(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > after:
            raise OSError(code, __import__("os").strerror(code))
        return real(*args, **kwargs)

    monkeypatch.setattr(cache.tempfile, "mkstemp", mkstemp)


@pytest.mark.parametrize(
    ("code", "words"),
    [(errno.ENOSPC, "no space left on the device"), (errno.EACCES, "permission denied")],
)
def test_a_full_or_read_only_disk_stops_with_a_clear_message(
    small_world, tmp_path, monkeypatch, capsys, code, words
):
    from motionnet_pl.data.cli import main

    out = tmp_path / "cache"
    # The config file and 2 clips are written, then the disk refuses.
    _fail_writes(monkeypatch, code, after=3)
    status = main(["preprocess", "--root", str(small_world), "--out", str(out), *ARGS])
    err = capsys.readouterr().err
    assert status == 2
    assert words in err and str(out) in err and "a rerun resumes" in err
    assert not (out / "manifest.json").exists()  # no manifest claiming clips that are not there
    kept = _clip_files(out)
    assert len(kept) == 2 and all(cache.is_valid_clip(out / p) for p in kept)
    assert not list(out.rglob(cache.TEMP_PREFIX + "*"))


def test_an_unwritable_output_folder_is_named(tmp_path, monkeypatch):
    _fail_writes(monkeypatch, errno.EROFS)
    with pytest.raises(CacheWriteError, match="read-only file system") as err:
        cache.write_json(tmp_path / "x" / "manifest.json", {"a": 1})
    assert str(tmp_path / "x" / "manifest.json") in str(err.value)
