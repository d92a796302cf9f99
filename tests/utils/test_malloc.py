"""utils.malloc.keep_freed_memory: freed blocks are reused instead of page-faulted in again."""

from __future__ import annotations

import subprocess
import sys

import pytest

from motionnet_pl.utils.malloc import keep_freed_memory

# Allocate, touch and free two 12 MiB arrays, ten times after three warm-ups; print the minor
# page faults per iteration (fresh pages the kernel had to map and zero).
PATTERN = """
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from motionnet_pl.utils.malloc import keep_freed_memory
    assert keep_freed_memory()
n = 3 << 20
for _ in range(3):
    a = np.ones(n, np.float32); b = np.ones(n, np.float32); del a, b
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    a = np.ones(n, np.float32); b = np.ones(n, np.float32); del a, b
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 10)
"""


def faults_per_iteration(mode: str) -> float:
    proc = subprocess.run(
        [sys.executable, "-c", PATTERN, mode], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    return float(proc.stdout.strip().splitlines()[-1])


def test_freed_blocks_are_reused_without_page_faults():
    default = faults_per_iteration("default")
    if default < 100:
        pytest.skip(f"this C library keeps the memory anyway ({default} faults per iteration)")
    # 2 x 12 MiB per iteration is 6144 pages; with the settings none is mapped again.
    assert faults_per_iteration("keep") == 0.0, f"default: {default} faults per iteration"


def test_negative_size_refused():
    with pytest.raises(ValueError, match="trim_threshold must be >= 0 bytes, got -1"):
        keep_freed_memory(trim_threshold=-1)
