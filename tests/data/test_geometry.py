"""Quaternions, transforms and points in boxes, on cases worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from motionnet_pl.data.geometry import (
    points_in_box,
    quat_conj,
    quat_mul,
    quat_to_rot,
    quat_to_yaw,
    rot_to_quat,
    slerp,
    transform_boxes,
    transform_matrix,
    transform_points,
    yaw_to_quat,
)

S = math.sqrt(0.5)
YAW_90 = np.array([S, 0.0, 0.0, S])  # 90 degrees about +z, (w, x, y, z)


def test_a_quarter_turn_about_z_maps_x_to_y():
    r = quat_to_rot(YAW_90)
    np.testing.assert_allclose(r, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(yaw_to_quat(math.pi / 2), YAW_90, atol=1e-12)
    assert quat_to_yaw(YAW_90) == pytest.approx(math.pi / 2)


def test_hamilton_product_composes_and_the_conjugate_undoes():
    half_turn = quat_mul(YAW_90, YAW_90)  # 90 + 90 degrees about z
    np.testing.assert_allclose(half_turn, [0.0, 0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(quat_mul(YAW_90, quat_conj(YAW_90)), [1, 0, 0, 0], atol=1e-12)
    i, j = np.array([0.0, 1, 0, 0]), np.array([0.0, 0, 1, 0])
    np.testing.assert_allclose(quat_mul(i, j), [0, 0, 0, 1])  # i * j = k
    np.testing.assert_allclose(quat_mul(j, i), [0, 0, 0, -1])  # j * i = -k


@pytest.mark.parametrize("q", [YAW_90, [0.0, 1, 0, 0], [0.0, 0, 1, 0], [0.5, 0.5, 0.5, 0.5]])
def test_rotation_matrix_round_trips_to_the_quaternion_with_w_not_negative(q):
    q = np.asarray(q, dtype=np.float64)
    back = rot_to_quat(quat_to_rot(q))
    assert back[0] >= 0
    np.testing.assert_allclose(back, q if q[0] >= 0 else -q, atol=1e-12)


def test_slerp_halfway_between_0_and_90_degrees_is_45_and_takes_the_short_way():
    mid = slerp(np.array([1.0, 0, 0, 0]), YAW_90, 0.5)
    assert quat_to_yaw(mid) == pytest.approx(math.pi / 4)
    # -YAW_90 is the same rotation: the short way still passes 45 degrees.
    assert quat_to_yaw(slerp(np.array([1.0, 0, 0, 0]), -YAW_90, 0.5)) == pytest.approx(math.pi / 4)
    np.testing.assert_allclose(slerp(YAW_90, YAW_90, 0.3), YAW_90, atol=1e-12)


def test_a_transform_and_its_inverse_move_a_point_there_and_back():
    m = transform_matrix([10.0, 0.0, 1.0], YAW_90)
    pts = np.array([[1.0, 0.0, 0.0, 7.0]])  # the 4th column (intensity) rides along
    moved = transform_points(m, pts)
    np.testing.assert_allclose(moved, [[10.0, 1.0, 1.0, 7.0]], atol=1e-12)
    back = transform_points(transform_matrix([10.0, 0.0, 1.0], YAW_90, inverse=True), moved)
    np.testing.assert_allclose(back, pts, atol=1e-12)
    assert transform_points(m, pts.astype(np.float32)).dtype == np.float32


def test_a_box_turns_with_the_frame_and_keeps_its_size():
    box = np.array([1.0, 0, 0, 2.0, 4.0, 1.5, 1.0, 0, 0, 0])  # centre, wlh, identity
    out = transform_boxes(transform_matrix([0.0, 0, 0], YAW_90), box[None])[0]
    np.testing.assert_allclose(out[:3], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(out[3:6], box[3:6])
    assert quat_to_yaw(out[6:10]) == pytest.approx(math.pi / 2)


def test_points_in_a_turned_box_use_its_own_axes_with_inclusive_bounds():
    # Length 4 along the box's x, width 2 along its y; the box is turned 90 degrees, so its
    # length lies along the world's y.
    box = np.array([0.0, 0, 0, 2.0, 4.0, 2.0, *YAW_90])
    pts = np.array([[0.0, 1.9, 0], [1.9, 0.0, 0], [0.0, 2.1, 0], [0.9, 0, 0]])
    assert points_in_box(pts, box).tolist() == [True, False, False, True]
    # Unturned, a point exactly on a face is inside.
    upright = np.array([0.0, 0, 0, 2.0, 4.0, 2.0, 1.0, 0, 0, 0])
    on_faces = np.array([[2.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [2.0, 1.0, 1.0001]])
    assert points_in_box(on_faces, upright).tolist() == [True, True, True, False]
