"""Process-wide glibc ``malloc`` settings for steady inference loops (``motionnet-predict``).

A compiled network allocates the same large buffers on every call. glibc returns freed memory
at the top of its heap to the system once more than ``M_TRIM_THRESHOLD`` is free, and serves
blocks above ``M_MMAP_THRESHOLD`` with fresh ``mmap`` pages, so a call can start by
page-faulting (and zeroing) megabytes it had last time: in ``StreamingPredictor`` on this CPU
a median 512 and up to 15,000 minor faults per sweep, and several milliseconds. After
``keep_freed_memory()`` the process keeps what it freed (up to ``trim_threshold``) and the
faults drop to zero (BENCHMARKS.md, streaming). It changes the whole process, so the library
never calls it on its own: applications opt in (``motionnet-predict``; ``motionnet-train`` with
``speed.keep_freed_memory``, on in ``speed=fast``).
"""

from __future__ import annotations

import ctypes
import ctypes.util

# mallopt parameters of glibc's <malloc.h>.
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3
MIB = 1 << 20


def keep_freed_memory(
    mmap_threshold: int = 32 * MIB, trim_threshold: int = 1024 * MIB, top_pad: int = 64 * MIB
) -> bool:
    """Tell glibc to keep freed memory for reuse: blocks up to ``mmap_threshold`` bytes come
    from the heap (32 MiB is glibc's maximum on 64-bit), up to ``trim_threshold`` bytes of free
    heap stay with the process, and the heap grows ``top_pad`` bytes at a time.

    Returns True when every setting was applied; False (and nothing changed) where the C
    library is not glibc. Raises ValueError for a negative size.
    """
    settings = {
        "mmap_threshold": (M_MMAP_THRESHOLD, mmap_threshold),
        "trim_threshold": (M_TRIM_THRESHOLD, trim_threshold),
        "top_pad": (M_TOP_PAD, top_pad),
    }
    for name, (_, value) in settings.items():
        if int(value) < 0:
            raise ValueError(f"keep_freed_memory: {name} must be >= 0 bytes, got {value}")
    mallopt = _glibc_mallopt()
    if mallopt is None:
        return False
    return all(mallopt(param, int(value)) == 1 for param, value in settings.values())


def _glibc_mallopt():
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name)
        # gnu_get_libc_version exists only in glibc; other C libraries' mallopt differ.
        libc.gnu_get_libc_version  # noqa: B018
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return None
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt


__all__ = ["keep_freed_memory"]
