"""The paper's numbers: Table 1 of MotionNet (CVPR 2020), read from ``resources/paper.json``.

The one place for them: the report adds them below our rows (``tracking.report``), the data
statistics compare the Static Model row (``data.stats``). Errors are metres, accuracies
fractions (the file holds the percentages as printed), ``s_per_clip`` seconds.
"""

from __future__ import annotations

import functools
import json
import math
import re
from importlib import resources

PAPER_SUFFIX = " (paper)"
RESOURCE = "resources/paper.json"
_PERCENT = ("acc_", "mca", "oa")


class PaperResourceError(ValueError):
    """The packaged table of the paper's numbers is malformed."""


def _resource_text() -> tuple[str, str]:
    path = resources.files("motionnet_pl.evaluation").joinpath(RESOURCE)
    return str(path), path.read_text()


def parse_rows(text: str, where: str = RESOURCE) -> dict[str, dict[str, float]]:
    """Rows of a ``paper.json`` text: method -> {metric: value}; percentages become fractions,
    a null accuracy NaN, a null ``s_per_clip`` is left out. ``PaperResourceError`` (one line
    naming ``where``) when the text is not such a table."""
    try:
        table = json.loads(text)
        columns = [str(c) for c in table["columns"]]
        rows = {}
        for name, values in table["rows"].items():
            if len(values) != len(columns):
                raise ValueError(
                    f"row {name!r} has {len(values)} values for {len(columns)} columns"
                )
            rows[str(name)] = _row(columns, values)
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise PaperResourceError(
            f"{where}: not a table of the paper's numbers ({type(err).__name__}: {err}); "
            'expected {"columns": [...], "rows": {method: [a number or null per column]}}'
        ) from None
    return rows


def _row(columns: list[str], values: list) -> dict[str, float]:
    row: dict[str, float] = {}
    for key, value in zip(columns, values, strict=True):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise ValueError(f"{key}={value!r} is not a number")
        if key == "s_per_clip":
            if value is not None:
                row[key] = float(value)
            continue
        v = math.nan if value is None else float(value)
        row[key] = v / 100 if key.startswith(_PERCENT) else v
    return row


@functools.cache
def _rows() -> dict[str, dict[str, float]]:
    where, text = _resource_text()
    return parse_rows(text, where)


def paper_rows() -> dict[str, dict[str, float]]:
    """The paper's Table 1 (nuScenes, 1 s horizon): method -> {metric: value} (a copy)."""
    return {name: dict(row) for name, row in _rows().items()}


def metric_keys() -> tuple[str, ...]:
    """The table's metric columns, ``s_per_clip`` left out (errors, accuracies, mca, oa)."""
    return tuple(k for k in _rows()["MotionNet"] if k != "s_per_clip")


def paper_row_for(*names: str | None) -> str | None:
    """The paper's Table 1 row that one of ``names`` matches, or None.

    Case, spaces, underscores and braces are ignored: ``MotionNet + L_s`` matches
    ``MotionNet + Ls``.
    """

    def key(name: str) -> str:
        return re.sub(r"[^a-z0-9+]", "", name.lower())

    table = {key(k): k for k in _rows()}
    for name in names:
        if name and key(name) in table:
            return table[key(name)]
    return None
