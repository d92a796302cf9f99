"""The embedded default (`make train`) learns motion: MotionNet beats the Static Model.

A full training run (its time: BENCHMARKS.md), so marked slow (`make test-slow`).
"""

from __future__ import annotations

import json

import pytest

from tests.helpers import run_app


@pytest.mark.slow
def test_default_experiment_beats_the_static_model_on_held_out_scenes(tmp_path):
    # The timeout leaves room for a machine shared with other jobs.
    proc = run_app("motionnet-train", tmp_path, "experiment=default", timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    tables = sorted((tmp_path / "runs" / "train").glob("*/eval_table.json"))
    rows = json.loads(tables[-1].read_text())
    ours, static = rows["MotionNet"], rows["Static Model"]
    assert ours["err_slow_mean"] < static["err_slow_mean"]
    assert ours["err_fast_mean"] < static["err_fast_mean"]
