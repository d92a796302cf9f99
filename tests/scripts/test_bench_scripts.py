"""make bench end to end: both scripts run at smoke sizes and write their regions of a
BENCHMARKS.md-like file without touching what was written there by hand."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
HAND = "## Notes written by hand\n\nThis paragraph must survive make bench.\n"


def run_script(name: str, *args: str, timeout: int) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"


def region(text: str, name: str) -> str:
    match = re.search(rf"<!-- begin: {re.escape(name)} -->\n(.*?)<!-- end: {re.escape(name)} -->",
                      text, flags=re.S)  # fmt: skip
    assert match, f"no {name} region in:\n{text[:2000]}"
    return match.group(1)


@pytest.mark.slow  # runs the benchmark script
def test_bench_quick_replaces_its_region_and_keeps_hand_notes(tmp_path):
    out = tmp_path / "BENCHMARKS.md"
    out.write_text("<!-- begin: bench.py -->\nstale figures\n<!-- end: bench.py -->\n\n" + HAND)
    run_script("bench.py", "--quick", "--merge", str(out), timeout=300)
    text = out.read_text()
    assert HAND in text and "stale figures" not in text
    body = region(text, "bench.py")
    for heading in ("## Machine", "## Synthetic scene generation", "## Preprocessing", "## Model"):
        assert heading in body
    # The model row checks the parameter count against SPEC's figure in the same run.
    assert re.search(r"7,946,895 parameters \(SPEC: 7,946,895, match\)", body)
    seconds = re.search(r"\| occupancy \+ targets, per clip \| ([0-9.]+) s \|", body)
    assert seconds and float(seconds.group(1)) > 0


@pytest.mark.slow
def test_bench_perf_quick_writes_every_section(tmp_path):
    out = tmp_path / "BENCHMARKS.md"
    out.write_text(HAND)
    run_script("bench_perf.py", "--quick", "--merge", str(out), timeout=1200)
    text = out.read_text()
    assert text.startswith(HAND)
    body = region(text, "bench_perf.py")
    for heading in ("### Inference", "### Peak memory", "### Training step", "### DataLoader",
                    "### Scaling", "### GPU"):  # fmt: skip
        assert heading in body, heading
    # Ratios are to eager fp32 in the same run: its own row reads 1.00x.
    assert re.search(r"\| eager fp32 \| [0-9.]+ \| 1\.00x \|", body)
    if not torch.cuda.is_available():
        assert "No CUDA device in this run" in body


@pytest.mark.slow
def test_bench_deploy_quick_writes_every_section(tmp_path):
    out = tmp_path / "BENCHMARKS.md"
    out.write_text(HAND)
    run_script("bench_deploy.py", "--quick", "--merge", str(out), timeout=1800)
    text = out.read_text()
    assert text.startswith(HAND)
    body = region(text, "bench_deploy.py")
    for heading in ("### Inference", "### Sparse stem", "### Training step"):
        assert heading in body, heading
    assert re.search(r"\| eager fp32 \| [0-9.]+ \| 1\.00x \|", body)
    # The scatter stem equals the dense convolution on a binary input.
    diff = re.search(r"differs from the dense convolution by at most ([0-9.e+-]+)\.", body)
    assert diff and float(diff.group(1)) < 1e-4


@pytest.mark.slow
def test_bench_gpu_without_cuda_says_so_in_its_region(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present: the slow GPU run measures it")
    out = tmp_path / "BENCHMARKS.md"
    out.write_text(HAND)
    run_script("bench_gpu.py", "--quick", "--merge", str(out), timeout=300)
    body = region(out.read_text(), "bench_gpu.py")
    assert "no CUDA device in this run" in body


def test_bench_deploy_names_a_section_it_could_not_measure(tmp_path, monkeypatch, capsys):
    # Without make train's world the streaming section cannot run: the output says so (the
    # region would otherwise just lack the section, as if it had been measured and dropped).
    sys.path.insert(0, str(ROOT / "scripts"))
    import bench_deploy

    monkeypatch.setattr(bench_deploy, "WORLD", ROOT / "data_cache" / "no_such_world")
    out = tmp_path / "deploy.md"
    assert bench_deploy.main(["--sections", "streaming", "--out", str(out)]) == 0
    text = out.read_text()
    assert "Section `streaming` not measured: it needs the synthetic world" in text
    assert "no_such_world" in text and "### Streaming" not in text
    assert "streaming: skipped" in capsys.readouterr().err


def test_bench_deploy_leaves_int8_out_with_the_reason_unless_forced(monkeypatch):
    sys.path.insert(0, str(ROOT / "scripts"))
    import bench_deploy

    from motionnet_pl.deploy import quantize

    monkeypatch.setattr(quantize, "int8_cpu_features", lambda: [])
    monkeypatch.setattr(bench_deploy, "FORCED", False)
    reason = bench_deploy.int8_refusal(force=False)
    assert reason and "needs a CPU with AVX512-VNNI" in reason
    names = bench_deploy.active_configs(skip_int8=True)
    assert "eager fp32" in names and bench_deploy.FAST_NAME in names
    assert all(cfg["precision"] != "int8" for cfg in names.values())
    assert bench_deploy.int8_refusal(force=True) is None and bench_deploy.FORCED
    quantize.check_int8_available("cpu", "openvino")  # forced for this process only
