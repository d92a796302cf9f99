"""Traffic of the synthetic world: queues at red lights, gaps, turns, on hand-built lanes."""

from __future__ import annotations

import numpy as np
import pytest

from motionnet_pl.data.synth.traffic import (
    CAR,
    DT,
    TURN_ARC,
    TURN_RADIUS,
    TURN_SPEED,
    follow_lane,
    lane_poses,
    signal_phases,
    turn_start,
)

LINE = 100.0  # stop line (lane p of the front) of the hand-built lanes


def _queue_at_red(n_steps=800, red_until=500):
    """Five 4.5 m cars 15 m apart approaching a line at p = 100, red for the first 25 s."""
    p0 = 60.0 - 15.0 * np.arange(5)
    length = np.full(5, 4.5)
    red = np.arange(n_steps) < red_until
    p, v = follow_lane(p0, length, np.full(5, 10.0), [(LINE, red)], n_steps)
    return p, v, length, red


def test_the_stop_line_vehicle_stands_still_through_the_red_phase_and_goes_on_green():
    p, v, length, red = _queue_at_red()
    front = p[0] + length[0] / 2
    assert np.all(front[red] <= LINE + 1e-9)  # never past the line while red
    stopped = np.nonzero(v[0] == 0.0)[0]
    assert len(stopped) and stopped[0] * DT < 10.0  # 40 m at 10 m/s or less: stopped in 10 s
    # From the moment it stops to the end of the red phase: exactly zero speed, no creeping.
    assert np.all(v[0, stopped[0] : 500] == 0.0)
    assert LINE - CAR.gap - 0.5 <= front[499] <= LINE
    # Green: every car of the queue crosses the line, leader first.
    crossed = [int(np.argmax(p[i] + length[i] / 2 > LINE)) for i in range(5)]
    assert all(c >= 500 for c in crossed) and crossed == sorted(crossed)


def test_a_queued_follower_keeps_its_gap_to_the_leader_and_queues_stand_close():
    p, v, length, _ = _queue_at_red()
    bumper = p[:-1] - length[:-1, None] / 2 - (p[1:] + length[1:, None] / 2)  # [4, S]
    assert bumper.min() >= CAR.min_gap - 1e-9
    # At the end of the red phase the whole queue stands; a stopped driver only moves again
    # when the model asks for start_accel: gap > s0 / sqrt(1 - start_accel / accel).
    assert np.all(v[:, 499] == 0.0)
    most = CAR.gap / np.sqrt(1.0 - CAR.start_accel / CAR.accel)
    assert np.all((bumper[:, 499] >= CAR.min_gap) & (bumper[:, 499] <= most + 0.05))
    assert np.all(np.diff(v, axis=1) >= -CAR.max_decel * DT - 1e-9)  # no jumps in speed
    assert v.min() >= 0.0 and v.max() <= 10.0 + 1e-9


def test_a_driver_that_cannot_stop_any_more_goes_through_the_red():
    # 1 m before the line at 10 m/s when the light turns red: 50 m/s^2 to stop, so it goes on.
    p, v = follow_lane(np.array([LINE - 3.25]), np.array([4.5]), np.array([10.0]),
                       [(LINE, np.arange(100) >= 1)], 100)  # fmt: skip
    assert p[0, -1] > LINE + 40.0 and v[0].min() > 9.0


def test_a_turning_driver_slows_through_the_corner_and_its_follower_is_not_held_after():
    n = 600
    turn = 80.0
    p, v = follow_lane(np.array([40.0, 25.0]), np.array([4.5, 4.5]), np.array([12.0, 12.0]), [],
                       n, turn_at=np.array([turn, np.nan]))  # fmt: skip
    on_arc = (p[0] >= turn) & (p[0] <= turn + TURN_ARC)
    assert on_arc.any() and v[0, on_arc].max() <= TURN_SPEED + 0.05
    # Once the turner's back has cleared the arc, the follower drives at its own speed again.
    assert v[1, -1] == pytest.approx(12.0, abs=0.1)


def test_lane_poses_follow_the_arc_of_a_right_turn_by_hand():
    from motionnet_pl.data.synth.world import Road

    s = np.arange(-200.0, 200.5, 0.5)
    road = Road(s, s.copy(), np.zeros_like(s), np.zeros_like(s), intersections=[])
    # Lane at d = -5.25 towards +s (heading 0), turn starting at p = 10.
    p = np.array([[0.0, 10.0, 10.0 + TURN_ARC / 2, 10.0 + TURN_ARC, 10.0 + TURN_ARC + 3.0]])
    x, y, yaw = lane_poses(road, p, -5.25, 1, np.array([10.0]))
    r, c = TURN_RADIUS, np.cos(np.pi / 4)
    np.testing.assert_allclose(x[0], [0.0, 10.0, 10.0 + r * c, 10.0 + r, 10.0 + r], atol=1e-9)
    np.testing.assert_allclose(y[0], [-5.25, -5.25, -5.25 - r * (1 - c), -5.25 - r, -8.25 - r],
                               atol=1e-9)  # fmt: skip
    np.testing.assert_allclose(yaw[0], [0.0, 0.0, -np.pi / 4, -np.pi / 2, -np.pi / 2], atol=1e-9)
    # The other direction (heading pi at d = +5.25) turns to +d, into the street on its right.
    x, y, yaw = lane_poses(road, np.array([[10.0 + TURN_ARC]]), 5.25, -1, np.array([10.0]))
    np.testing.assert_allclose([x[0, 0], y[0, 0]], [-10.0 - r, 5.25 + r], atol=1e-9)
    assert np.cos(yaw[0, 0] - np.pi / 2) == pytest.approx(1.0)
    # The arc ends in the side street's outbound lane, 1.75 m before the axis at s = 30.
    assert turn_start(30.0, 1) + r == pytest.approx(30.0 - 1.75)


def test_a_driver_with_a_trip_end_stops_there_for_good():
    p, v = follow_lane(np.array([0.0]), np.array([4.5]), np.array([10.0]), [], 600,
                       end_at=np.array([80.0]))  # fmt: skip
    assert p[0, -1] + 2.25 <= 80.0 and v[0, -200:].max() == 0.0


def test_signal_phases_repeat_green_then_red():
    red = signal_phases(np.random.default_rng(0), 1200, green=(10.0, 10.0), red=(5.0, 5.0))
    assert red.mean() == pytest.approx(1 / 3, abs=0.01)  # 60 s of a 15 s cycle
    runs = np.diff(np.nonzero(np.diff(red.astype(int)))[0])
    assert set(np.round(runs * DT, 6)[1:-1]) <= {5.0, 10.0}
