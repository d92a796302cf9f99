"""Targets (SPEC section 2) on a tiny grid, with answers worked out by hand."""

import numpy as np
import pytest

from motionnet_pl.data.bev import occupancy
from motionnet_pl.data.geometry import points_in_box, quat_conj, quat_mul, quat_to_rot, yaw_to_quat
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.targets import (
    compute_sparse_targets,
    compute_targets,
    densify_targets,
    point_displacement,
    point_labels,
)

# H = W = 32; cell of a point: i = floor(x / 0.25) + 16, j = floor(y / 0.25) + 16.
TINY = Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0), z_range=(-3.0, 2.0))
VEH, PED, BIC, OTH = 1, 2, 3, 4
NAN_ROW = np.full(10, np.nan)


def box_row(centre, size_wlh, yaw=0.0):
    return np.r_[np.asarray(centre, dtype=float), size_wlh, yaw_to_quat(yaw)]


def axis_box(x0, x1, y0, y1, z0=-1.0, z1=1.0):
    """Axis-aligned box with inclusive bounds (w along y, l along x)."""
    return box_row(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), (y1 - y0, x1 - x0, z1 - z0))


def track(row, num_steps, velocity=(0.0, 0.0), nan_steps=()):
    """[S, 10]: the box translated by ``velocity`` metres per step, NaN at ``nan_steps``."""
    out = np.repeat(row[None], num_steps, axis=0)
    out[:, :2] += np.arange(num_steps)[:, None] * np.asarray(velocity)
    out[list(nan_steps)] = np.nan
    return out


def pts(*xyz):
    return np.array(xyz, dtype=np.float64).reshape(-1, 3)


def test_translating_box_moves_its_cells_by_its_offset():
    box = track(axis_box(-0.5, 0.75, -0.5, 0.5), 21, velocity=(0.05, 0.0))
    points = pts((0.1, 0.1, 0.0), (0.6, 0.1, 0.0), (2.1, 2.1, 0.0))  # cells (16,16) (18,16) (24,24)
    t = compute_targets(points, box[None], np.array([VEH]), TINY)
    assert t["disp"].shape == (20, 2, 32, 32) and t["disp"].dtype == np.float32
    expected = np.stack([np.arange(1, 21) * 0.05, np.zeros(20)], axis=1)  # [20, 2]
    for i, j in [(16, 16), (18, 16)]:
        np.testing.assert_allclose(t["disp"][:, :, i, j], expected, atol=1e-6)
        assert t["valid"][:, i, j].all()
        assert t["cat"][:, i, j].tolist() == [0, 1, 0, 0, 0]
        assert t["instance"][i, j] == 1 and t["state"][i, j] == 1
    np.testing.assert_allclose(t["disp"][19, :, 16, 16], [1.0, 0.0], atol=1e-6)
    assert not t["disp"][:, :, 24, 24].any() and t["valid"][:, 24, 24].all()
    assert t["cat"][:, 24, 24].tolist() == [1, 0, 0, 0, 0]
    assert t["instance"][24, 24] == 0 and t["state"][24, 24] == 0
    assert t["non_empty"].sum() == 3


def test_rotating_box_gives_the_rigid_displacement():
    s = np.arange(6)
    c = np.c_[1.0 + 0.1 * s, 1.0 - 0.04 * s, np.zeros(6)]
    yaw = 0.3 + 0.1 * s
    boxes = np.stack([box_row(c[k], (2.0, 2.0, 2.0), yaw[k]) for k in s])[None]
    p1, p2 = np.array([1.6, 1.3, 0.0]), np.array([0.3, 0.55, 0.2])  # cells (22, 21) and (17, 18)
    t = compute_targets(np.stack([p1, p2]), boxes, np.array([PED]), TINY)
    for p, (i, j) in [(p1, (22, 21)), (p2, (17, 18))]:
        for step in range(1, 6):
            th = 0.1 * step
            r = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            d = r @ (p[:2] - c[0, :2]) + c[step, :2] - p[:2]
            np.testing.assert_allclose(t["disp"][step - 1, :, i, j], d, atol=1e-6)
        assert t["valid"][:, i, j].all() and t["cat"][PED, i, j] == 1


def test_category_is_one_hot_from_four_fifths_and_soft_below():
    boxes = np.stack(
        [
            axis_box(0.0, 0.125, 0.0, 0.25),  # cell (16, 16)
            axis_box(1.0, 1.125, 0.0, 0.25),  # cell (20, 16)
            axis_box(2.0, 2.125, 0.0, 0.25),  # cell (24, 16)
        ]
    )[:, None].repeat(2, axis=1)
    points = pts(
        *[(0.05, y, 0.0) for y in (0.05, 0.1, 0.15, 0.2)],  # 4 vehicle
        (0.2, 0.1, 0.0),  # + 1 background: 4/5 = 0.8 -> one-hot
        *[(1.05, y, 0.0) for y in (0.05, 0.1, 0.15)],  # 3 pedestrian
        (1.2, 0.1, 0.0),  # + 1 background: 3/4 -> soft
        (2.05, 0.1, 0.0),  # 1 bicycle
        (2.2, 0.1, 0.0),  # + 1 background: 50/50 -> background on top
    )
    t = compute_targets(points, boxes, np.array([VEH, PED, BIC]), TINY)
    np.testing.assert_allclose(t["cat"][:, 16, 16], [0, 1, 0, 0, 0])
    assert t["instance"][16, 16] == 1
    np.testing.assert_allclose(t["cat"][:, 20, 16], [0.25, 0, 0.75, 0, 0])
    assert t["instance"][20, 16] == 0
    np.testing.assert_allclose(t["cat"][:, 24, 16], [0.5, 0, 0, 0.5, 0])
    assert t["instance"][24, 16] == 0


@pytest.mark.parametrize("first_box, expected_instance", [(1, 2), (0, 1)])
def test_instance_is_that_of_the_first_point_of_the_top_class(first_box, expected_instance):
    boxes = np.stack([axis_box(0.0, 0.125, 0.0, 0.25), axis_box(0.15, 0.25, 0.0, 0.25)])
    boxes = boxes[:, None].repeat(2, axis=1)
    in_box = [pts((0.05, 0.1, 0.0), (0.05, 0.2, 0.0)), pts((0.2, 0.1, 0.0), (0.2, 0.2, 0.0))]
    # Background first, then one point of ``first_box``, then the rest, all in cell (16, 16).
    points = np.concatenate(
        [pts((0.14, 0.1, 0.0)), in_box[first_box][:1], in_box[1 - first_box], in_box[first_box][1:]]
    )
    t = compute_targets(points, boxes, np.array([VEH, VEH]), TINY)
    np.testing.assert_allclose(t["cat"][:, 16, 16], [0, 1, 0, 0, 0])
    assert t["instance"][16, 16] == expected_instance


def test_later_boxes_overwrite_earlier_ones_and_nan_boxes_hold_nothing():
    boxes_now = np.stack([axis_box(0.0, 1.0, 0.0, 1.0), axis_box(0.5, 1.5, 0.0, 1.0), NAN_ROW])
    points = pts((0.25, 0.5, 0.0), (0.75, 0.5, 0.0), (1.25, 0.5, 0.0), (2.0, 2.0, 0.0))
    cls, instance = point_labels(points, boxes_now, np.array([VEH, PED, OTH]))
    assert cls.tolist() == [VEH, PED, PED, 0]
    assert instance.tolist() == [1, 2, 2, 0]


def test_box_bounds_are_inclusive_on_every_face_in_the_box_frame():
    box = axis_box(0.0, 0.5, -0.5, 0.5, -1.0, 1.0)
    on_faces = pts(
        (0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.25, -0.5, 0.0), (0.25, 0.5, 0.0),
        (0.25, 0.0, -1.0), (0.25, 0.0, 1.0), (0.5, 0.5, 1.0),
    )  # fmt: skip
    outside = pts((-1e-9, 0.0, 0.0), (0.5 + 1e-9, 0.0, 0.0), (0.25, 0.5 + 1e-9, 0.0),
                  (0.25, 0.0, 1.0 + 1e-9))  # fmt: skip
    _, inst = point_labels(np.concatenate([on_faces, outside]), box[None], np.array([VEH]))
    assert inst.tolist() == [1] * 7 + [0] * 4
    # Yaw 90 degrees: the box's length (2 m, its x) lies along world y.
    turned = box_row((0.0, 0.0, 0.0), (1.0, 2.0, 2.0), np.pi / 2)
    _, inst = point_labels(pts((0.0, 0.9, 0.0), (0.9, 0.0, 0.0)), turned[None], np.array([VEH]))
    assert inst.tolist() == [1, 0]


def test_missing_box_makes_cells_invalid_and_earlier_overlapping_box_takes_over():
    s = 4
    boxes = np.stack(
        [
            track(axis_box(0.0, 0.5, 0.0, 0.25), s, (0.1, 0.0), nan_steps=[3]),
            track(axis_box(0.0, 0.25, 0.0, 0.25), s, (0.0, 0.2), nan_steps=[2, 3]),
            track(axis_box(1.0, 1.25, 0.0, 0.25), s, (0.0, -0.1), nan_steps=[2]),
        ]
    )
    # (16, 16) in boxes 0 and 1; (17, 16) in box 0 only; (20, 16) in box 2 only.
    points = pts((0.1, 0.1, 0.0), (0.4, 0.1, 0.0), (1.1, 0.1, 0.0))
    t = compute_targets(points, boxes, np.array([VEH, PED, OTH]), TINY, future_steps=3)
    d, v = t["disp"], t["valid"]
    np.testing.assert_allclose(d[:, :, 16, 16], [[0.0, 0.2], [0.2, 0.0], [0.0, 0.0]], atol=1e-6)
    assert v[:, 16, 16].tolist() == [True, True, False]
    assert t["cat"][PED, 16, 16] == 1 and t["instance"][16, 16] == 2
    np.testing.assert_allclose(d[:, :, 17, 16], [[0.1, 0.0], [0.2, 0.0], [0.0, 0.0]], atol=1e-6)
    assert v[:, 17, 16].tolist() == [True, True, False]
    np.testing.assert_allclose(d[:, :, 20, 16], [[0.0, -0.1], [0.0, 0.0], [0.0, -0.3]], atol=1e-6)
    assert v[:, 20, 16].tolist() == [True, False, True]


def test_displacement_is_the_mean_of_the_top_class_when_its_share_is_at_least_half():
    s = 3
    boxes = np.stack(
        [
            track(axis_box(0.0, 0.0625, 0.0, 0.25), s, (0.1, 0.0)),  # A, vehicle, cell (16, 16)
            track(axis_box(0.125, 0.1875, 0.0, 0.25), s, (0.3, 0.0)),  # B, vehicle, cell (16, 16)
            track(axis_box(1.0, 1.125, 0.0, 0.25), s, (0.4, 0.0)),  # D, vehicle, cell (20, 16)
            track(axis_box(2.0, 2.0625, 0.0, 0.25), s, (0.4, 0.0)),  # E, vehicle, cell (24, 16)
            track(axis_box(2.125, 2.1875, 0.0, 0.25), s, (0.0, 0.5)),  # C, pedestrian, (24, 16)
            track(axis_box(3.0, 3.0625, 0.0, 0.25), s, (0.1, 0.0)),  # F, vehicle, cell (28, 16)
            track(axis_box(3.125, 3.1875, 0.0, 0.25), s, (0.3, 0.0), nan_steps=[1]),  # G, vehicle
        ]
    )
    cats = np.array([VEH, VEH, VEH, VEH, PED, VEH, VEH])
    points = pts(
        (0.03, 0.1, 0.0), (0.15, 0.1, 0.0), (0.22, 0.1, 0.0),  # A, B, background
        (1.05, 0.1, 0.0), (1.05, 0.2, 0.0), (1.2, 0.1, 0.0), (1.2, 0.2, 0.0),  # 2 D, 2 bg
        (2.2, 0.1, 0.0), (2.03, 0.1, 0.0), (2.15, 0.1, 0.0),  # bg, E, C
        (3.03, 0.1, 0.0), (3.15, 0.1, 0.0),  # F, G
    )  # fmt: skip
    t = compute_targets(points, boxes, cats, TINY)
    d, v = t["disp"], t["valid"]
    # 2/3 vehicle: soft, instance 0, displacement = mean of A and B = 0.2 m per step.
    np.testing.assert_allclose(t["cat"][:, 16, 16], [1 / 3, 2 / 3, 0, 0, 0], rtol=1e-6)
    assert t["instance"][16, 16] == 0
    np.testing.assert_allclose(d[:, :, 16, 16], [[0.2, 0.0], [0.4, 0.0]], atol=1e-6)
    assert v[:, 16, 16].all() and t["state"][16, 16] == 1
    # 50/50: background on top with share 0.5, so the mean of its (still) points, valid.
    assert not d[:, :, 20, 16].any() and v[:, 20, 16].all() and t["state"][20, 16] == 0
    # 1/3 each: top share < 0.5, invalid with zero displacement.
    np.testing.assert_allclose(t["cat"][:, 24, 16], [1 / 3, 1 / 3, 1 / 3, 0, 0], rtol=1e-6)
    assert not d[:, :, 24, 16].any() and not v[:, 24, 16].any()
    # G has no box at step 1: that step is invalid; step 2 is the mean of F and G.
    assert v[:, 28, 16].tolist() == [False, True]
    np.testing.assert_allclose(d[:, :, 28, 16], [[0.0, 0.0], [0.4, 0.0]], atol=1e-6)


def test_motion_state_uses_the_one_centimetre_rule_at_every_step():
    s = np.arange(21)
    out_and_back = 0.02 * (1 - np.abs(s - 10) / 10)
    offsets = [
        np.c_[0.01 * s / 20, 0 * s],  # 0.01 m in total: static
        np.c_[0.011 * s / 20, 0 * s],  # 0.011 m: moving
        np.c_[0.006 * s / 20, 0.008 * s / 20],  # norm 0.01 m: static
        np.c_[out_and_back, 0 * s],  # 0.02 m at step 10, back at 20: moving
    ]
    boxes = []
    for n, off in enumerate(offsets):
        b = track(axis_box(n, n + 0.25, 0.0, 0.25), 21)
        b[:, :2] += off
        boxes.append(b)
    boxes.append(track(axis_box(-2.0, -1.75, 0.0, 0.25), 21, (5.0, 0.0), nan_steps=range(1, 21)))
    boxes = np.stack(boxes)
    # Cells (16 + 4n, 16) for n = 0..3; the never-annotated box in cell (8, 16).
    points = pts(*[(n + 0.1, 0.1, 0.0) for n in range(4)], (-1.9, 0.1, 0.0))
    t = compute_targets(points, boxes, np.array([VEH] * 5), TINY)
    assert [int(t["state"][16 + 4 * n, 16]) for n in range(4)] == [0, 1, 0, 1]
    # No annotation at any future step: every step invalid, counted as 0, so static.
    assert not t["valid"][:, 8, 16].any() and t["state"][8, 16] == 0


def test_crop_is_applied_before_counting_points():
    box = track(axis_box(0.0, 0.125, 0.0, 0.25, -1.0, 3.0), 2, (1.0, 0.0))
    points = pts(
        (0.05, 0.1, 0.0),  # vehicle, in the crop
        (0.2, 0.1, 0.0),  # background
        (0.05, 0.1, 2.5), (0.05, 0.2, 2.0), (0.05, 0.1, -3.0),  # vehicle, out of the crop (z)
    )  # fmt: skip
    t = compute_targets(points, box[None], np.array([VEH]), TINY)
    np.testing.assert_allclose(t["cat"][:, 16, 16], [0.5, 0.5, 0, 0, 0])
    assert not t["disp"].any()


def test_sparse_form_and_its_densification():
    box = track(axis_box(0.0, 0.5, 0.0, 0.5), 21, (0.05, 0.0))
    points = pts((0.1, 0.1, 0.0), (0.3, 0.4, 0.0), (-3.9, 3.9, 0.0))  # (16,16) (17,17) (0,31)
    sparse = compute_sparse_targets(points, box[None], np.array([VEH]), TINY)
    assert sparse["cells"].dtype == np.int32
    assert sparse["cells"].tolist() == [0 * 32 + 31, 16 * 32 + 16, 17 * 32 + 17]
    shapes = {k: (v.shape, v.dtype) for k, v in sparse.items() if k != "cells"}
    assert shapes == {
        "cat": ((3, 5), np.float32),
        "instance": ((3,), np.int32),
        "state": ((3,), np.uint8),
        "disp": ((3, 20, 2), np.float32),
        "valid": ((3, 20), np.bool_),
    }
    assert sparse["instance"].tolist() == [0, 1, 1] and sparse["state"].tolist() == [0, 1, 1]
    dense = densify_targets(sparse, TINY)
    direct = compute_targets(points, box[None], np.array([VEH]), TINY)
    for key in dense:
        np.testing.assert_array_equal(dense[key], direct[key])
    assert dense["instance"].dtype == np.int64 and dense["state"].dtype == np.int64
    assert np.argwhere(dense["non_empty"]).tolist() == [[0, 31], [16, 16], [17, 17]]
    empty = ~dense["non_empty"]
    assert not dense["valid"][:, empty].any() and not dense["disp"][:, :, empty].any()
    assert not dense["cat"][:, empty].any() and not dense["instance"][empty].any()
    np.testing.assert_allclose(dense["disp"][4, :, 17, 17], [0.25, 0.0], atol=1e-6)


def test_no_boxes_and_no_points():
    t = compute_targets(pts((0.1, 0.1, 0.0)), np.zeros((0, 21, 10)), np.zeros(0, int), TINY)
    assert t["cat"][:, 16, 16].tolist() == [1, 0, 0, 0, 0] and t["valid"][:, 16, 16].all()
    t = compute_targets(np.zeros((0, 4)), np.zeros((0, 3, 10)), np.zeros(0, int), TINY)
    assert t["disp"].shape == (2, 2, 32, 32) and not t["non_empty"].any()


def test_bad_inputs_are_refused_with_the_field_named():
    p, box, cat = pts((0.1, 0.1, 0.0)), track(axis_box(0, 1, 0, 1), 21), np.array([VEH])
    with pytest.raises(ValueError, match=r"boxes must be \[K, S, 10\]"):
        compute_targets(p, box, cat, TINY)
    with pytest.raises(ValueError, match="future_steps"):
        compute_targets(p, box[None], cat, TINY, future_steps=10)
    with pytest.raises(ValueError, match="categories must be in 1..4"):
        compute_targets(p, box[None], np.array([5]), TINY)
    with pytest.raises(ValueError, match=r"categories must be \[K\]"):
        compute_targets(p, box[None], np.array([1, 2]), TINY)
    partial = box.copy()
    partial[3, 0] = np.nan
    with pytest.raises(ValueError, match=r"boxes\[0, 3\] is partly NaN"):
        compute_targets(p, partial[None], cat, TINY)
    with pytest.raises(ValueError, match=r"points must be \[N, >=3\]"):
        compute_targets(p[:, :2], box[None], cat, TINY)
    sparse = compute_sparse_targets(p, box[None], cat, TINY)
    del sparse["valid"]
    with pytest.raises(ValueError, match="lack keys"):
        densify_targets(sparse, TINY)


def _reference_point_targets(p, boxes, categories):
    """Per-box loop over the SPEC rules, with geometry.points_in_box (for comparison only)."""
    n, (k_count, s_count) = len(p), boxes.shape[:2]
    inside = np.zeros((k_count, n), dtype=bool)
    for k in range(k_count):
        if not np.isnan(boxes[k, 0]).any():
            inside[k] = points_in_box(p, boxes[k, 0])
    instance = np.zeros(n, dtype=int)
    for k in range(k_count):
        instance[inside[k]] = k + 1
    cls = np.where(instance > 0, categories[np.maximum(instance - 1, 0)], 0)
    disp = np.zeros((n, s_count - 1, 2))
    valid = ~inside.any(axis=0)[:, None].repeat(s_count - 1, axis=1)
    for s in range(1, s_count):
        for k in range(k_count):
            if np.isnan(boxes[k, s]).any() or np.isnan(boxes[k, 0]).any():
                continue
            r = quat_to_rot(quat_mul(quat_conj(boxes[k, 0, 6:]), boxes[k, s, 6:]))
            d = p @ r.T + (boxes[k, s, :3] - r @ boxes[k, 0, :3]) - p
            disp[inside[k], s - 1] = d[inside[k], :2]
            valid[inside[k], s - 1] = True
    disp[~valid] = 0
    return cls, instance, disp, valid


def test_point_rules_match_a_per_box_loop_on_random_rotated_boxes():
    rng = np.random.default_rng(3)
    k, s = 8, 5
    p = np.c_[rng.uniform(-4, 4, (1500, 2)), rng.uniform(-1, 1, 1500)]
    centre = np.c_[rng.uniform(-3, 3, (k, 2)), rng.uniform(-0.3, 0.3, k)]
    boxes = np.zeros((k, s, 10))
    for step in range(s):
        boxes[:, step, :3] = centre + step * rng.normal(0, 0.2, (k, 3))
        boxes[:, step, 3:6] = rng.uniform(1.5, 3.0, (k, 3))
        boxes[:, step, 6:] = yaw_to_quat(rng.uniform(-np.pi, np.pi, k))
    boxes[:, 1:][rng.random((k, s - 1)) < 0.25] = np.nan
    boxes[0, 0] = np.nan
    categories = rng.integers(1, 5, k)
    cls_ref, inst_ref, disp_ref, valid_ref = _reference_point_targets(p, boxes, categories)
    assert (inst_ref > 0).sum() > 100 and (~valid_ref).any()
    cls, inst = point_labels(p, boxes[:, 0], categories)
    disp, valid = point_displacement(p, boxes)
    np.testing.assert_array_equal(cls, cls_ref)
    np.testing.assert_array_equal(inst, inst_ref)
    np.testing.assert_array_equal(valid, valid_ref)
    np.testing.assert_allclose(disp, disp_ref, atol=1e-9)


def test_full_resolution_targets_and_occupancy_have_the_grid_shapes():
    """At the paper's grid, 30k points and 35 moving boxes: targets and occupancy of 5 frames
    (their time is the bench's)."""
    rng = np.random.default_rng(0)
    n, k, s = 30_000, 35, 21
    points = np.c_[rng.uniform(-33, 33, (n, 2)), rng.uniform(-3.2, 2.2, n), np.ones((n, 2))]
    points = points.astype(np.float32)
    steps = np.arange(s) * 0.05
    boxes = np.zeros((k, s, 10))
    boxes[:, :, :2] = (
        rng.uniform(-30, 30, (k, 1, 2)) + rng.uniform(-10, 10, (k, 1, 2)) * steps[None, :, None]
    )
    boxes[:, :, 2] = -1.0
    boxes[:, :, 3:6] = [2.0, 4.5, 1.8]
    boxes[:, :, 6:] = yaw_to_quat(rng.uniform(-np.pi, np.pi, (k, 1)) + 0.3 * steps)
    categories = rng.integers(1, 5, k)
    grid = Grid()
    t = compute_targets(points, boxes, categories, grid)
    assert t["disp"].shape == (20, 2, 256, 256) and t["non_empty"].any()
    assert occupancy(points, grid).shape == (13, 256, 256)
