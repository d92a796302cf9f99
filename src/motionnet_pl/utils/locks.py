"""Advisory file locks for first use shared by concurrent jobs (Linux ``fcntl.flock``).

Generating the synthetic world and building a cache each run under one lock file, so that a
second job (a joblib multirun, two shells) waits for the first to finish instead of reading
half-written files. ``flock`` locks belong to the open file: a process that dies releases its
lock, so a killed job never leaves a stale lock behind. The lock files themselves stay
(removing them would race with a process that just opened one).
"""

from __future__ import annotations

import errno
import fcntl
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

# A folder one cannot create a lock file in (read-only mount, no permission) is one nobody
# else writes to either: callers that only read there may go on without the lock.
_UNWRITABLE = (errno.EROFS, errno.EACCES, errno.EPERM)


def _holder(fd: int) -> str:
    """The pid the current holder wrote into the lock file, as text ("" when unknown)."""
    try:
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
    except OSError:
        return ""
    return text if text.isdigit() else ""


@contextmanager
def file_lock(path: str | Path, what: str, *, optional: bool = False) -> Iterator[bool]:
    """Hold an exclusive lock on ``path`` (created if absent, mode from the umask) in the block.

    When another process holds it, prints ``waiting for <what>: <path> is locked by process
    <pid>`` to stderr once, then blocks until it is free. Yields True once locked. With
    ``optional``, a lock file that cannot be created because its folder is read-only or not
    writable yields False instead of raising (the caller then works without the lock).
    """
    path = Path(path)
    writable = True
    try:
        if not path.parent.is_dir():
            path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as err:
        if err.errno not in _UNWRITABLE:
            raise
        try:  # a read-only mount: a lock file already there still locks (flock needs no write)
            fd, writable = os.open(path, os.O_RDONLY), False
        except OSError:
            if not optional:
                raise err from None
            yield False
            return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            by = f" by process {holder}" if holder else " by another process"
            print(f"waiting for {what}: {path} is locked{by}", file=sys.stderr, flush=True)
            fcntl.flock(fd, fcntl.LOCK_EX)
        if writable:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield True
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
