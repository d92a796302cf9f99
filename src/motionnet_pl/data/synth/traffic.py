"""Traffic of the synthetic world: signals, car following, stop lines and right turns.

A lane is one-dimensional: ``p`` is the distance along it in its direction of travel (``p =
direction * s`` in road coordinates, metres), positions are box centres. Vehicles follow the
Intelligent Driver Model (Treiber, Hennecke, Helbing 2000) stepped at ``DT``: each keeps a
standstill gap and a time headway to its leader and brakes for a red signal's stop line while it
can still stop at ``Driver.stop_decel``; a stopped driver starts again only when the model asks
for a real acceleration (so queues stand still, then creep up and start as the front leaves).

A right-turning vehicle leaves its lane at ``turn_at`` (lane p where the arc starts) on an arc of
``TURN_RADIUS`` through 90 degrees, then drives straight down the side street; ``lane_poses``
maps lane p to global poses, arc included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT = 0.05  # s between sweeps (20 Hz)
TURN_RADIUS = 6.5  # m, a right turn's arc
TURN_SPEED = 4.0  # m/s: a turning driver slows to this (about 2.5 m/s^2 sideways at the radius)
TURN_ARC = TURN_RADIUS * np.pi / 2  # m of path through the corner
SIDE_LANE = 1.75  # m from a side street's axis to the centre of its lanes
STOP_LINE = 12.5  # m from a side street's axis to the main road's stop line (crosswalk between)


@dataclass(frozen=True)
class Driver:
    """Car-following parameters: ``accel`` (m/s^2, the most a driver accelerates), ``decel``
    (comfortable braking, m/s^2), ``gap`` (standstill gap to the leader's back, m), ``headway``
    (s), ``max_decel`` (the hardest braking, m/s^2), ``min_gap`` (m, never closer than this to
    the leader), ``stop_decel`` (m/s^2: braking at most this much, a driver stops for a red
    light; otherwise it goes on through), ``start_accel`` (m/s^2 the model must ask for before
    a stopped driver moves)."""

    accel: float = 1.5
    decel: float = 2.5
    gap: float = 2.0
    headway: float = 1.2
    max_decel: float = 6.0
    min_gap: float = 1.0
    stop_decel: float = 3.5
    start_accel: float = 0.3


CAR = Driver()
CYCLIST = Driver(accel=1.0, decel=2.0, gap=1.0, headway=0.8, max_decel=4.0, min_gap=0.5,
                 stop_decel=2.5)  # fmt: skip


def signal_phases(
    rng: np.random.Generator,
    n_steps: int,
    green: tuple[float, float] = (12.0, 30.0),
    red: tuple[float, float] = (15.0, 25.0),
    red_at: float | None = None,
) -> np.ndarray:
    """bool [n_steps]: red for the main road at each step of a fixed-time signal.

    Green and red last ``green`` and ``red`` seconds (one draw each per signal); the cycle
    starts at a random point of its length, or so that a red phase begins at ``red_at`` (s).
    """
    g, r = rng.uniform(*green), rng.uniform(*red)
    shift = rng.uniform(0.0, g + r) if red_at is None else g - red_at
    t = np.arange(n_steps) * DT + shift
    return np.mod(t, g + r) >= g


def follow_lane(
    p0: np.ndarray,
    length: np.ndarray,
    v_des: np.ndarray,
    stops: list[tuple[float, np.ndarray]],
    n_steps: int,
    driver: Driver = CAR,
    turn_at: np.ndarray | None = None,
    end_at: np.ndarray | None = None,
    gap: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate one lane: positions and speeds [n, n_steps] (lane p of box centres, m/s).

    ``p0`` [n]: positions at step 0, leader first (decreasing); ``length`` [n] (m); ``v_des``
    [n] desired speeds (m/s); ``stops``: (stop line p, red bool [n_steps]) of each signal, where
    a front stops; ``turn_at`` [n]: lane p where a right turn's arc starts (nan: none): the
    driver brakes (at ``decel / 2``) to ``TURN_SPEED`` at it, keeps that through the arc, leaves
    the lane (its followers no longer see it) once its back has cleared the arc; ``end_at``
    [n]: a point (nan: none) where the driver stops for good (its front; the end of its trip);
    ``gap`` [n]: standstill gaps (m) where they differ from ``driver.gap``.
    Speeds never go below 0; bumper gaps to the leader never below ``driver.min_gap``.
    """
    n = len(p0)
    p = np.zeros((n, n_steps))
    v = np.zeros((n, n_steps))
    if n == 0:
        return p, v
    length = np.asarray(length, dtype=np.float64)
    half = length / 2
    v_des = np.maximum(np.asarray(v_des, dtype=np.float64), 0.1)
    turn_at = np.full(n, np.nan) if turn_at is None else np.asarray(turn_at, dtype=np.float64)
    end_at = np.full(n, np.nan) if end_at is None else np.asarray(end_at, dtype=np.float64)
    turner = np.isfinite(turn_at)
    s0 = np.full(n, driver.gap) if gap is None else np.asarray(gap, dtype=np.float64)
    a, b = driver.accel, driver.decel
    root_ab = 2.0 * np.sqrt(a * b)
    idx = np.arange(n)

    cur_p = np.asarray(p0, dtype=np.float64).copy()
    # Start at a speed the free road ahead allows (leader gap, red stop lines).
    gap0 = np.concatenate([[np.inf], cur_p[:-1] - half[:-1] - cur_p[1:] - half[1:]])
    room = gap0 - s0
    for line, red in stops:
        ahead = line - (cur_p + half)
        room = np.where(red[0] & (ahead > 0), np.minimum(room, ahead - s0), room)
    cur_v = np.minimum(v_des, np.sqrt(2.0 * b * np.maximum(room, 0.0)))
    for k in range(n_steps):
        p[:, k], v[:, k] = cur_p, cur_v
        if k == n_steps - 1:
            break
        front = cur_p + half
        # Turning: on the arc or beyond it, watching the (free) side street, not the lane.
        turning = turner & (cur_p > turn_at)
        in_lane = ~(turner & (cur_p - half > turn_at + TURN_ARC))
        # Leader of each vehicle: the nearest vehicle ahead that is still in the lane.
        lead = np.maximum.accumulate(np.where(in_lane, idx, -1))
        lead = np.concatenate([[-1], lead[:-1]])
        has = (lead >= 0) & ~turning
        li = np.where(has, lead, 0)
        gap = np.where(has, cur_p[li] - half[li] - front, np.inf)
        dv = np.where(has, cur_v - cur_v[li], 0.0)
        limit = np.full(n, np.inf)  # the farthest a centre may get this step (a line it holds at)
        for line, red in stops:
            ahead = line + s0 - front  # the model stops ``gap`` short of an obstacle
            can_stop = cur_v**2 <= 2.0 * driver.stop_decel * np.maximum(ahead - s0, 0.01)
            hold = red[k] & (front <= line + 0.05) & can_stop & (ahead < gap) & ~turning
            gap, dv = np.where(hold, ahead, gap), np.where(hold, cur_v, dv)
            limit = np.where(hold, np.minimum(limit, line - half), limit)
        ends = np.isfinite(end_at)
        ahead = np.where(ends, end_at + s0 - front, np.inf)
        hold = ends & (ahead < gap)
        gap, dv = np.where(hold, ahead, gap), np.where(hold, cur_v, dv)
        limit = np.where(ends, np.minimum(limit, end_at - half), limit)

        s_star = s0 + np.maximum(0.0, cur_v * driver.headway + cur_v * dv / root_ab)
        acc = a * (1.0 - (cur_v / v_des) ** 4 - (s_star / np.maximum(gap, 0.05)) ** 2)
        acc = np.clip(acc, -driver.max_decel, a)
        stopped = (cur_v == 0.0) & (acc < driver.start_accel)
        new_v = np.where(stopped, 0.0, np.maximum(cur_v + acc * DT, 0.0))
        # A driver whose speed would fall to a crawl while braking stops (no endless creeping).
        new_v = np.where((acc < 0) & (new_v < 0.05), 0.0, new_v)
        if turner.any():
            # Braking at decel / 2 into the corner, at most TURN_SPEED until the back is through.
            to_arc = np.clip(turn_at - cur_p, 0.0, None)
            cap = np.sqrt(TURN_SPEED**2 + b * to_arc)
            corner = turner & (cur_p - half < turn_at + TURN_ARC)
            new_v = np.where(corner, np.minimum(new_v, cap), new_v)
        new_p = np.minimum(cur_p + 0.5 * (cur_v + new_v) * DT, np.maximum(limit, cur_p))
        # Never closer than min_gap to the (already moved) leader: with offsets that turn the
        # chain of constraints into a running minimum over the vehicles still in the lane; a
        # turning vehicle starts a new chain (nothing ahead of it holds it back).
        if in_lane.sum() > 1:
            sel = np.nonzero(in_lane)[0]
            spacing = np.concatenate([[0.0], half[sel[:-1]] + half[sel[1:]] + driver.min_gap])
            offset = np.cumsum(spacing) - 1e7 * np.cumsum(turning[sel])
            new_p[sel] = np.minimum.accumulate(new_p[sel] + offset) - offset
        new_v = np.minimum(new_v, np.maximum(2.0 * (new_p - cur_p) / DT - cur_v, 0.0))
        cur_p, cur_v = new_p, new_v
    return p, v


def turn_start(s_int: float, direction: int) -> float:
    """Lane p where a right turn into the side street at ``s_int`` starts its arc (so that it
    ends in the side street's outbound lane, ``SIDE_LANE`` from the axis)."""
    return direction * s_int - TURN_RADIUS - SIDE_LANE


def lane_poses(road, p: np.ndarray, d: float, direction: int, turn_at: np.ndarray):
    """Global (x, y, yaw), each [n, S], of lane positions ``p`` [n, S] in the lane at offset
    ``d`` travelling ``direction`` (+1 / -1 along s), with right turns from ``turn_at`` [n]
    (lane p, nan = none): a circular arc of ``TURN_RADIUS`` through 90 degrees to the right,
    then straight on."""
    x, y, h = road.pose(direction * p, d)
    yaw = h if direction > 0 else h + np.pi
    turn_at = np.asarray(turn_at, dtype=np.float64)
    turner = np.isfinite(turn_at)
    if not turner.any():
        return x, y, yaw
    ta = np.where(turner, turn_at, 0.0)[:, None]
    x0, y0, h0 = road.pose(direction * ta, d)
    h0 = h0 if direction > 0 else h0 + np.pi
    u = np.clip(p - ta, 0.0, None)
    theta = np.minimum(u, TURN_ARC) / TURN_RADIUS
    # Centre of the arc on the right of the heading at its start.
    cx, cy = x0 + TURN_RADIUS * np.sin(h0), y0 - TURN_RADIUS * np.cos(h0)
    hh = h0 - theta
    ax, ay = cx - TURN_RADIUS * np.sin(hh), cy + TURN_RADIUS * np.cos(hh)
    beyond = np.maximum(u - TURN_ARC, 0.0)
    ax, ay = ax + beyond * np.cos(hh), ay + beyond * np.sin(hh)
    on_turn = turner[:, None] & (p > ta)
    return np.where(on_turn, ax, x), np.where(on_turn, ay, y), np.where(on_turn, hh, yaw)
