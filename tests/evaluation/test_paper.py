"""The paper's Table 1 as a packaged resource (evaluation/resources/paper.json)."""

from __future__ import annotations

import math

import pytest

from motionnet_pl.evaluation import paper
from motionnet_pl.evaluation.paper import PaperResourceError, paper_row_for, paper_rows


def test_rows_hold_the_numbers_of_table_1():
    rows = paper_rows()
    assert list(rows) == [
        "Static Model",
        "MotionNet",
        "MotionNet + Ls",
        "MotionNet + Lft",
        "MotionNet + Lbt",
        "MotionNet + Ls + Lft + Lbt",
        "MotionNet + MGDA",
        "MotionNet + {L} + MGDA",
    ]
    net = rows["MotionNet"]
    # Table 1, row MotionNet: static / slow / fast mean errors (m), their medians.
    assert (net["err_static_mean"], net["err_slow_mean"], net["err_fast_mean"]) == (
        0.0256,
        0.2565,
        1.0744,
    )
    assert (net["err_static_median"], net["err_slow_median"], net["err_fast_median"]) == (
        0.0,
        0.0962,
        0.7332,
    )
    # Accuracies are printed in percent and read as fractions (97.3 % -> 97.3 / 100).
    assert net["acc_background"] == 97.3 / 100 and net["oa"] == 96.1 / 100
    assert net["s_per_clip"] == 0.019
    static = rows["Static Model"]
    assert (static["err_slow_mean"], static["err_fast_mean"]) == (0.6111, 8.6517)
    assert math.isnan(static["acc_vehicle"]) and math.isnan(static["mca"])
    assert "s_per_clip" not in static  # not reported for the Static Model
    assert rows["MotionNet + MGDA"]["err_fast_median"] == 0.6639


def test_rows_are_a_copy():
    paper_rows()["MotionNet"]["err_fast_mean"] = -1.0
    assert paper_rows()["MotionNet"]["err_fast_mean"] == 1.0744


def test_metric_keys_are_the_columns_less_the_time():
    keys = paper.metric_keys()
    assert keys[:6] == (
        "err_static_mean",
        "err_static_median",
        "err_slow_mean",
        "err_slow_median",
        "err_fast_mean",
        "err_fast_median",
    )
    assert keys[-2:] == ("mca", "oa") and "s_per_clip" not in keys and len(keys) == 13


def test_row_names_match_loosely():
    assert paper_row_for("motionnet + l_s") == "MotionNet + Ls"
    assert paper_row_for(None, "static model") == "Static Model"
    assert paper_row_for("nothing") is None


@pytest.mark.parametrize(
    "text, reason",
    [
        ("{", "JSONDecodeError"),
        ('{"rows": {}}', "KeyError"),
        ('{"columns": ["oa", "mca"], "rows": {"A": [1.0]}}', "1 values for 2 columns"),
        ('{"columns": ["oa"], "rows": {"A": ["high"]}}', "is not a number"),
    ],
)
def test_a_malformed_resource_is_one_line_naming_the_file(text, reason):
    with pytest.raises(PaperResourceError) as info:
        paper.parse_rows(text, "/pkg/evaluation/resources/paper.json")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("/pkg/evaluation/resources/paper.json: not a table")
    assert reason in message


def test_the_packaged_file_is_what_is_read(monkeypatch):
    monkeypatch.setattr(paper, "_resource_text", lambda: ("/x/paper.json", "[]"))
    paper._rows.cache_clear()
    try:
        with pytest.raises(PaperResourceError, match=r"^/x/paper.json: "):
            paper_rows()
    finally:
        monkeypatch.undo()
        paper._rows.cache_clear()
    assert "MotionNet" in paper_rows()
