"""MotionNetMetrics and format_table against numbers worked out by hand."""

import math

import pytest
import torch
import torch.nn.functional as F

from motionnet_pl.evaluation.metrics import MotionNetMetrics, horizon_keys
from motionnet_pl.evaluation.table import format_table

S = 20
NAN = float("nan")


def _empty_clip(h: int, w: int):
    """Inputs of one clip with nothing in it: (pred, logits, target, valid, cat, non_empty)."""
    return (
        torch.zeros(1, S, 2, h, w),
        torch.zeros(1, 5, h, w),
        torch.zeros(1, S, 2, h, w),
        torch.zeros(1, S, h, w, dtype=torch.bool),
        torch.zeros(1, 5, h, w),
        torch.zeros(1, h, w, dtype=torch.bool),
    )


def _motion_clip():
    """6 x 6 grid, border 1 (centre rows/cols 1..4); gt constant over the steps unless said.

    static (gt norm <= 0.01 at all steps): errors 0, 0.1, 0.3
        -> mean 0.4 / 3, median 0.1
    slow: gt (1, 0) pred (1, 0.5): 0.5; gt (0, 2) pred (0, 1): 1.0;
          gt 0.02 at step 3 only (moving by the rule, 0 m at 1 s) pred 0: 0.0
        -> mean 0.5, median 0.5
    fast: gt (3, 4) (norm exactly 5) pred (3, 4): 0; gt (10, 0) pred (7, 4): 5;
          gt (0, 19) pred (0, 17): 2; gt (-12, 0) pred (-11, 0): 1
        -> mean 2.0, median (1 + 2) / 2 = 1.5
    excluded: gt (20, 0) (>= 20 m); invalid at 1 s; on the border; empty (each with pred 50 m off).
    """
    pred, logits, target, valid, cat, non_empty = _empty_clip(6, 6)
    cells = [  # (i, j, gt xy, pred xy at 1 s)
        (1, 1, (0.0, 0.0), (0.0, 0.0)),
        (1, 2, (0.01, 0.0), (0.11, 0.0)),
        (1, 3, (0.0, 0.0), (0.0, -0.3)),
        (2, 1, (1.0, 0.0), (1.0, 0.5)),
        (2, 2, (0.0, 2.0), (0.0, 1.0)),
        (2, 3, (0.0, 0.0), (0.0, 0.0)),  # made moving below
        (3, 1, (3.0, 4.0), (3.0, 4.0)),
        (3, 2, (10.0, 0.0), (7.0, 4.0)),
        (3, 3, (0.0, 19.0), (0.0, 17.0)),
        (3, 4, (-12.0, 0.0), (-11.0, 0.0)),
        (4, 1, (20.0, 0.0), (70.0, 0.0)),  # >= 20 m: excluded
        (4, 2, (1.0, 0.0), (51.0, 0.0)),  # invalid at 1 s
        (0, 2, (1.0, 0.0), (51.0, 0.0)),  # border
        (4, 3, (1.0, 0.0), (51.0, 0.0)),  # empty
    ]
    for i, j, gt, pr in cells:
        target[0, :, :, i, j] = torch.tensor(gt)
        pred[0, -1, :, i, j] = torch.tensor(pr)
        valid[0, :, i, j] = True
        non_empty[0, i, j] = True
    target[0, 3, 0, 2, 3] = 0.02
    valid[0, -1, 4, 2] = False
    non_empty[0, 4, 3] = False
    cat[0, 0] = 1.0
    logits[0, 0] = 1.0
    return pred, logits, target, valid, cat, non_empty


def _values(metric) -> dict[str, float]:
    return {k: float(v) for k, v in metric.compute().items()}


def _assert_values(got: dict, expected: dict) -> None:
    for key, want in expected.items():
        if math.isnan(want):
            assert math.isnan(got[key]), key
        else:
            assert got[key] == pytest.approx(want, rel=1e-5, abs=1e-6), key


def test_motion_errors_by_group():
    metric = MotionNetMetrics(border=1)
    metric.update(*_motion_clip())
    got = _values(metric)
    _assert_values(
        got,
        {
            "err_static_mean": 0.4 / 3,
            "err_static_median": 0.1,
            "err_slow_mean": 0.5,
            "err_slow_median": 0.5,
            "err_fast_mean": 2.0,
            "err_fast_median": 1.5,
        },
    )
    assert set(got) == {
        "err_static_mean",
        "err_static_median",
        "err_slow_mean",
        "err_slow_median",
        "err_fast_mean",
        "err_fast_median",
        "acc_background",
        "acc_vehicle",
        "acc_pedestrian",
        "acc_bicycle",
        "acc_others",
        "mca",
        "oa",
    } | set(horizon_keys())
    assert all(isinstance(v, torch.Tensor) and v.dim() == 0 for v in metric.compute().values())


def test_motion_errors_pooled_over_clips_and_eval_step():
    metric = MotionNetMetrics(border=1)
    clip = _motion_clip()
    metric.update(*clip)
    # A second clip with one fast cell of error 4.5: fast errors 0, 5, 2, 1, 4.5
    # -> mean 12.5 / 5 = 2.5, median 2 (pooled, not a mean of per-clip medians).
    pred, logits, target, valid, cat, non_empty = _empty_clip(6, 6)
    target[0, :, 0, 2, 2] = 6.0
    pred[0, -1, 0, 2, 2] = 1.5
    valid[0, :, 2, 2] = True
    non_empty[0, 2, 2] = True
    metric.update(pred, logits, target, valid, cat, non_empty)
    _assert_values(_values(metric), {"err_fast_mean": 2.5, "err_fast_median": 2.0})

    # At step 0 every prediction above is 0, so the errors are the gt norms themselves.
    early = MotionNetMetrics(border=1, eval_step=0)
    early.update(*clip)
    _assert_values(
        _values(early),
        {
            "err_static_mean": 0.01 / 3,
            "err_slow_mean": (1 + 2 + 0) / 3,
            "err_fast_median": 11.0,
        },
    )


def _logits(pred_cls: torch.Tensor) -> torch.Tensor:
    """[1, 5, H, W] logits whose argmax is pred_cls [H, W]."""
    return F.one_hot(pred_cls, 5).permute(2, 0, 1)[None].float() * 4.0


def _cls_clip(cells, h=5, w=5):
    """Clip with (i, j, gt class or soft vector, predicted class, non_empty) cells."""
    pred, _, target, valid, cat, non_empty = _empty_clip(h, w)
    pred_cls = torch.zeros(h, w, dtype=torch.long)
    for i, j, gt, pr, ne in cells:
        cat[0, :, i, j] = (
            F.one_hot(torch.tensor(gt), 5).float() if isinstance(gt, int) else (torch.tensor(gt))
        )
        pred_cls[i, j] = pr
        non_empty[0, i, j] = ne
    return pred, _logits(pred_cls), target, valid, cat, non_empty


BG, VEH, PED, BIKE, OTH = range(5)
# 5 x 5 grid, border 1: centre rows/cols 1..3.
# Clip A: vehicle right, pedestrian wrong -> 1/2; plus excluded cells: a soft 50/50 cell, a
# mispredicted border cell, an empty one-hot cell.
CLIP_A = [
    (1, 1, VEH, VEH, True),
    (1, 2, PED, BG, True),
    (2, 2, [0.5, 0.5, 0.0, 0.0, 0.0], OTH, True),
    (0, 0, VEH, BG, True),
    (3, 3, PED, OTH, False),
]
# Clip B: 6 background right, 1 background as vehicle, 1 others right -> 7/8.
CLIP_B = [(1, j, BG, BG, True) for j in (1, 2, 3)] + [
    (2, 1, BG, BG, True),
    (2, 2, BG, BG, True),
    (2, 3, BG, BG, True),
    (3, 1, BG, VEH, True),
    (3, 2, OTH, OTH, True),
]
# Pooled: background 6/7, vehicle 1/1, pedestrian 0/1, bicycle absent, others 1/1;
# MCA = (6/7 + 1 + 0 + 1) / 4 = 5/7; OA = (1/2 + 7/8) / 2 = 0.6875 (pooled would be 8/10).
EXPECTED_CLS = {
    "acc_background": 6 / 7,
    "acc_vehicle": 1.0,
    "acc_pedestrian": 0.0,
    "acc_bicycle": NAN,
    "acc_others": 1.0,
    "mca": 5 / 7,
    "oa": 0.6875,
}


def test_errors_at_every_horizon_as_the_release():
    """Cells moving linearly (gt at step k = v * k / 20 * 20 ...), prediction 0 everywhere.

    A: gt (0.1 k, 0): 2 m at 1 s, slow; error at step k = 0.1 k.
    B: gt (0.5 k, 0): 10 m at 1 s, fast (grouped by the 1 s norm, also at 0.2 s where it is
       2 m); error 0.5 k.
    C: static (gt 0), prediction (0.01 k, 0): error 0.01 k.
    D: gt (0.2 k, 0): 4 m at 1 s, slow; invalid at step 4 only: not counted at 0.2 s.
    0.2 s (step 4): slow 0.4 (A), fast 2.0, static 0.04.
    0.4 s (step 8): slow 0.8 and 1.6 -> mean 1.2, fast 4.0, static 0.08.
    1.0 s: slow 2 and 4 -> mean 3, median 3, fast 10, static 0.2; equal to the headline keys.
    """
    pred, logits, target, valid, cat, non_empty = _empty_clip(6, 6)
    k = torch.arange(1, S + 1, dtype=torch.float32)
    for (i, j), speed in {(1, 1): 0.1, (1, 2): 0.5, (1, 3): 0.0, (2, 1): 0.2}.items():
        target[0, :, 0, i, j] = speed * k
        valid[0, :, i, j] = True
        non_empty[0, i, j] = True
    pred[0, :, 0, 1, 3] = 0.01 * k
    valid[0, 3, 2, 1] = False
    metric = MotionNetMetrics(border=1)
    metric.update(pred, logits, target, valid, cat, non_empty)
    got = _values(metric)
    want = {
        "err_slow_mean_0.2s": 0.4,
        "err_slow_median_0.2s": 0.4,
        "err_fast_mean_0.2s": 2.0,
        "err_static_mean_0.2s": 0.04,
        "err_slow_mean_0.4s": 1.2,
        "err_slow_median_0.4s": 1.2,
        "err_fast_median_0.4s": 4.0,
        "err_static_mean_0.4s": 0.08,
        "err_slow_mean_0.6s": (1.2 + 2.4) / 2,
        "err_fast_mean_0.8s": 8.0,
        "err_slow_mean_1.0s": 3.0,
        "err_fast_mean_1.0s": 10.0,
        "err_static_median_1.0s": 0.2,
    }
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-5), key
    for group in ("static", "slow", "fast"):
        for stat in ("mean", "median"):
            assert got[f"err_{group}_{stat}_1.0s"] == got[f"err_{group}_{stat}"]
    with pytest.raises(ValueError, match="horizons"):
        MotionNetMetrics(horizons=(4, 4))
    beyond = MotionNetMetrics(border=1, horizons=(4, 24))  # 24 > the 20 future steps
    beyond.update(pred, logits, target, valid, cat, non_empty)
    got = _values(beyond)
    assert got["err_slow_mean_0.2s"] == pytest.approx(0.4, rel=1e-5)
    assert math.isnan(got["err_slow_mean_1.2s"]) and math.isnan(got["err_fast_median_1.2s"])


def test_horizon_table_lists_every_horizon_of_rows_that_have_them():
    from motionnet_pl.evaluation.table import format_horizon_table

    row = {k: 0.5 for k in horizon_keys()}
    row["err_fast_mean_0.2s"] = 1.25
    table = format_horizon_table({"MotionNet": row, "paper": {"err_fast_mean": 1.0}})
    lines = table.strip().splitlines()
    assert len(lines) == 2 + 5 and "paper" not in table
    assert lines[2].startswith("| MotionNet | 0.2 s | 0.5000 | 0.5000 | 0.5000 | 0.5000 | 1.2500 |")
    assert lines[-1].startswith("| MotionNet | 1.0 s |")
    assert format_horizon_table({"paper": {}}) == ""


def test_classification_per_clip_oa_and_mca():
    metric = MotionNetMetrics(border=1)
    metric.update(*_cls_clip(CLIP_A))
    metric.update(*_cls_clip(CLIP_B))
    metric.update(*_empty_clip(5, 5))  # a clip with no evaluated cell does not count for OA
    got = _values(metric)
    _assert_values(got, EXPECTED_CLS)
    # No valid motion cell in these clips.
    assert math.isnan(got["err_static_mean"]) and math.isnan(got["err_fast_median"])


def test_oa_independent_of_batch_size():
    a, b = _cls_clip(CLIP_A), _cls_clip(CLIP_B)
    batched = MotionNetMetrics(border=1)
    batched.update(*(torch.cat([x, y]) for x, y in zip(a, b, strict=True)))
    _assert_values(_values(batched), EXPECTED_CLS)


def test_one_hot_tolerance():
    # max(cat) = 1 - 1e-7 counts as one-hot; 1 - 1e-4 does not.
    cells = [
        (1, 1, [1 - 1e-7, 1e-7, 0, 0, 0], BG, True),
        (1, 2, [1e-4, 1 - 1e-4, 0, 0, 0], BG, True),
    ]
    metric = MotionNetMetrics(border=1)
    metric.update(*_cls_clip(cells))
    _assert_values(_values(metric), {"acc_background": 1.0, "acc_vehicle": NAN, "oa": 1.0})


def test_reset():
    metric = MotionNetMetrics(border=1)
    metric.update(*_cls_clip(CLIP_A))
    metric.update(*_motion_clip())
    metric.reset()
    metric.update(*_cls_clip(CLIP_B))
    got = _values(metric)
    _assert_values(
        got,
        {
            "acc_background": 6 / 7,
            "acc_vehicle": NAN,
            "acc_others": 1.0,
            "oa": 0.875,
            "err_slow_mean": NAN,
        },
    )


def test_bad_input():
    pred, logits, target, valid, cat, non_empty = _motion_clip()
    metric = MotionNetMetrics(border=1)
    with pytest.raises(ValueError, match="valid"):
        metric.update(pred, logits, target, valid[:, :10], cat, non_empty)
    with pytest.raises(ValueError, match="border"):
        MotionNetMetrics(border=3).update(pred, logits, target, valid, cat, non_empty)
    with pytest.raises(ValueError, match="speed_bins"):
        MotionNetMetrics(speed_bins=(20.0, 5.0))


def test_format_table():
    row = {
        "err_static_mean": 0.0201,
        "err_static_median": 0.0,
        "err_slow_mean": 0.2292,
        "err_slow_median": 0.0952,
        "err_fast_mean": 0.9454,
        "err_fast_median": 0.618,
        "acc_background": 0.9876,
        "acc_vehicle": torch.tensor(0.5),
        "acc_pedestrian": 0.1234,
        "acc_bicycle": NAN,
        "acc_others": 1.0,
        "mca": 0.703,
        "oa": 0.958,
    }
    table = format_table({"MotionNet": row})
    lines = table.strip().split("\n")
    assert lines[0] == (
        "| Method | Static mean | Static median | Slow mean | Slow median | Fast mean | "
        "Fast median | Bg | Vehicle | Ped. | Bike | Others | MCA | OA |"
    )
    assert lines[2] == (
        "| MotionNet | 0.0201 | 0.0000 | 0.2292 | 0.0952 | 0.9454 | 0.6180 | 98.8 | 50.0 | 12.3 "
        "| - | 100.0 | 70.3 | 95.8 |"
    )
    timed = format_table({"a": {**row, "s_per_clip": 0.019}, "b": row}).strip().split("\n")
    assert timed[0].endswith("| OA | s/clip |")
    assert timed[2].endswith("| 95.8 | 0.019 |") and timed[3].endswith("| 95.8 | - |")
