"""The paper-style tables (SPEC section 5): the main table and the errors at every horizon."""

from __future__ import annotations

import math
from collections.abc import Sequence

from motionnet_pl.evaluation.metrics import HORIZONS, SWEEP_SECONDS, horizon_keys, horizon_suffix

_ERROR_COLUMNS: tuple[tuple[str, str], ...] = (
    ("Static mean", "err_static_mean"),
    ("Static median", "err_static_median"),
    ("Slow mean", "err_slow_mean"),
    ("Slow median", "err_slow_median"),
    ("Fast mean", "err_fast_mean"),
    ("Fast median", "err_fast_median"),
)


_ACC_COLUMNS: tuple[tuple[str, str], ...] = (
    ("Bg", "acc_background"),
    ("Vehicle", "acc_vehicle"),
    ("Ped.", "acc_pedestrian"),
    ("Bike", "acc_bicycle"),
    ("Others", "acc_others"),
    ("MCA", "mca"),
    ("OA", "oa"),
)


def _cell(value, scale: float, digits: int) -> str:
    value = float(value)
    return "-" if math.isnan(value) else f"{value * scale:.{digits}f}"


def format_table(rows: dict[str, dict]) -> str:
    """Markdown table of results in the layout of the paper's Table 1 (SPEC section 5).

    ``rows`` maps a method name to a ``MotionNetMetrics.compute()`` dict (floats or 0-dim
    tensors). Errors are shown in metres with 4 decimals, accuracies in % with 1 decimal, NaN as
    ``-``. When any row has the key ``s_per_clip`` (seconds per clip) a column ``s/clip`` is
    added (3 significant decimals; ``-`` for rows without it).
    """
    with_speed = any("s_per_clip" in r for r in rows.values())
    header = ["Method"] + [h for h, _ in _ERROR_COLUMNS + _ACC_COLUMNS]
    if with_speed:
        header.append("s/clip")
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    for method, r in rows.items():
        missing = [k for _, k in _ERROR_COLUMNS + _ACC_COLUMNS if k not in r]
        if missing:
            raise ValueError(f"format_table: row {method!r} lacks the keys {missing}")
        cells = [method]
        cells += [_cell(r[k], 1.0, 4) for _, k in _ERROR_COLUMNS]
        cells += [_cell(r[k], 100.0, 1) for _, k in _ACC_COLUMNS]
        if with_speed:
            cells.append(_cell(r["s_per_clip"], 1.0, 3) if "s_per_clip" in r else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def format_horizon_table(rows: dict[str, dict], horizons: Sequence[int] = HORIZONS) -> str:
    """Markdown table of the motion errors at every horizon (the release's 0.2 ... 1.0 s).

    One line per (method, horizon) for the rows that have the horizon keys (``horizon_keys``);
    "" when none has them (rows of the paper, which reports 1.0 s only).
    """
    header = ["Method", "Horizon"] + [h for h, _ in _ERROR_COLUMNS]
    lines = []
    for method, r in rows.items():
        if not all(k in r for k in horizon_keys(horizons)):
            continue
        for step in horizons:
            suffix = horizon_suffix(step)
            cells = [method, f"{step * SWEEP_SECONDS:.1f} s"]
            cells += [_cell(r[k + suffix], 1.0, 4) for _, k in _ERROR_COLUMNS]
            lines.append("| " + " | ".join(cells) + " |")
    if not lines:
        return ""
    head = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    return "\n".join(head + lines) + "\n"
