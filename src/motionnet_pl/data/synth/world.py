"""Scene simulation for the synthetic world: a curved road, the ego car, agents, static structure.

Everything is in the global frame, metres, radians, and sampled at the 20 Hz sweep times
(``DT`` apart). A scene comes from one ``numpy.random.Generator``, so a scene seed fixes it.

Road coordinates: ``s`` is arc length along the centreline, ``d`` the lateral offset (positive to
the left of the direction of increasing ``s``). Traffic drives on the right: lanes with ``d < 0``
run towards increasing ``s``.

The cross-section, in metres of ``|d|``:
lanes at 1.75 and 5.25, bike lane 6.9, parking 8.6, kerb 9.8, sidewalk to 13.8, buildings
from 15.0 on (farther in open streets). The ground (``terrain``) is crowned, kerbed and rolling.

Behaviour: lane queues stop, creep and start again (``speed_profile``), some outer-lane vehicles
turn into side streets at walking pace, cyclists ride the bike lanes, pedestrians walk the
sidewalks, stand in groups and cross at side streets. ``WorldConfig.class_mix`` scales how often
each category is placed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from motionnet_pl.data.synth.config import WorldConfig
from motionnet_pl.data.synth.terrain import Terrain, make_terrain

DT = 0.05  # s between sweeps (20 Hz)
SWEEPS_PER_KEYFRAME = 10  # keyframes at 2 Hz

# Shapes that the LiDAR sees (see lidar.Prisms).
RECT, CIRCLE = 0, 1
# Materials: index into lidar.MATERIAL_INTENSITY.
(
    M_GROUND,
    M_BUILDING,
    M_VEGETATION,
    M_POLE,
    M_VEHICLE,
    M_PERSON,
    M_REFLECTIVE,
    M_CYCLE,
    M_ROOF,
    M_MISC,
) = range(10)

LANES = ((-1.75, 1), (-5.25, 1), (1.75, -1), (5.25, -1))  # (d, direction of travel along s)
EGO_LANE = 0
BIKE_D, PARK_D, KERB_D, SIDEWALK_END_D, BUILDING_D = 6.9, 8.6, 9.8, 13.8, 15.0
PED_SUBLANES = ((10.6, 1), (11.35, 1), (12.1, -1), (12.85, -1))  # (|d|, direction on right side)
STANDING_D = 13.35
TREE_D, POLE_D = 10.0, 9.95
TURN_RADIUS = 6.5
TURN_SPEED = 4.0  # m/s: a turning driver slows to this (about 2.5 m/s^2 sideways at the radius)
INTERSECTION_WIDTH = 16.0
# Margin of road beyond the ego's first and last position: more than the LiDAR range.
ROAD_MARGIN = 150.0

# Category -> mean size (w, l, h) in metres (typical nuScenes boxes).
SIZES: dict[str, tuple[float, float, float]] = {
    "vehicle.car": (1.95, 4.6, 1.73),
    "vehicle.truck": (2.5, 6.9, 2.9),
    "vehicle.bus.rigid": (2.95, 11.2, 3.45),
    "vehicle.bus.bendy": (2.95, 17.0, 3.5),
    "vehicle.trailer": (2.9, 11.0, 3.8),
    "vehicle.construction": (2.8, 6.4, 3.2),
    "vehicle.emergency.police": (2.0, 5.0, 1.8),
    "vehicle.emergency.ambulance": (2.3, 6.0, 2.6),
    "vehicle.motorcycle": (0.77, 2.1, 1.47),
    "vehicle.bicycle": (0.6, 1.7, 1.3),
    "human.pedestrian.adult": (0.67, 0.73, 1.77),
    "human.pedestrian.child": (0.5, 0.52, 1.35),
    "human.pedestrian.construction_worker": (0.7, 0.72, 1.78),
    "human.pedestrian.police_officer": (0.7, 0.72, 1.8),
    "movable_object.barrier": (2.5, 0.5, 0.98),
    "movable_object.trafficcone": (0.41, 0.41, 1.07),
    "movable_object.pushable_pullable": (0.6, 0.7, 1.1),
    "static_object.bicycle_rack": (2.5, 0.8, 1.0),
    "animal": (0.36, 0.73, 0.51),
}

LANE_MIX = {
    "vehicle.car": 0.86,
    "vehicle.truck": 0.04,
    "vehicle.bus.rigid": 0.02,
    "vehicle.bus.bendy": 0.005,
    "vehicle.motorcycle": 0.02,
    "vehicle.emergency.police": 0.01,
    "vehicle.emergency.ambulance": 0.005,
    "vehicle.construction": 0.01,
}
PARKED_MIX = {
    "vehicle.car": 0.86,
    "vehicle.truck": 0.07,
    "vehicle.trailer": 0.03,
    "vehicle.construction": 0.02,
    "vehicle.motorcycle": 0.02,
}
PED_MIX = {
    "human.pedestrian.adult": 0.9,
    "human.pedestrian.child": 0.05,
    "human.pedestrian.construction_worker": 0.04,
    "human.pedestrian.police_officer": 0.01,
}

# Attribute families (writer.py maps them to nuScenes attribute names at each keyframe).
ATTR_NONE, ATTR_VEHICLE, ATTR_CYCLE, ATTR_PEDESTRIAN = range(4)


@dataclass
class Road:
    """Centreline samples: arc length ``s`` [M], position ``x``, ``y`` [M], heading [M] (rad)."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    intersections: list[tuple[float, int]]  # (s of the side street's axis, side +1 left / -1 right)

    def pose(self, s, d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Global (x, y, heading of +s) at road coordinates (s, d), extrapolated straight."""
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        sc = np.clip(s, self.s[0], self.s[-1])
        h = np.interp(sc, self.s, self.heading)
        x = np.interp(sc, self.s, self.x) + (s - sc) * np.cos(h)
        y = np.interp(sc, self.s, self.y) + (s - sc) * np.sin(h)
        return x - d * np.sin(h), y + d * np.cos(h), h

    def in_intersection(self, s, side: int, margin: float = 0.0) -> np.ndarray:
        """bool: road coordinate ``s`` lies in a side street opening on ``side`` (+1 / -1)."""
        s = np.asarray(s, dtype=np.float64)
        out = np.zeros(s.shape, dtype=bool)
        for s_int, int_side in self.intersections:
            if int_side in (side, 0):
                out |= np.abs(s - s_int) < INTERSECTION_WIDTH / 2 + margin
        return out


@dataclass
class Agents:
    """Annotated objects over the scene's S sweep times.

    ``x``, ``y``, ``yaw``, ``speed``: [A, S] (m, rad, m/s); ``size``: [A, 3] (w, l, h);
    ``category``: [A] nuScenes names; ``attr_family``: [A] ATTR_*; ``parked``: [A] bool (never
    moves in the scene); ``shape``, ``material``: [A] for the LiDAR; ``shrink``: [A] metres by
    which the seen shape is inside the box on each side (so noisy returns stay in the box);
    ``lift``: [A] metres between the ground and the seen shape's bottom (a car's clearance).
    """

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    size: np.ndarray
    category: list[str]
    attr_family: np.ndarray
    parked: np.ndarray
    shape: np.ndarray
    material: np.ndarray
    shrink: np.ndarray
    lift: np.ndarray


@dataclass
class Static:
    """Unannotated structure as vertical prisms [K] (see lidar.Prisms), z relative to ground."""

    kind: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    yaw: np.ndarray
    hx: np.ndarray  # half-length along the local x (rect) or radius (circle), m
    hy: np.ndarray  # half-width along the local y (rect), m
    z0: np.ndarray  # bottom above the ground at the centre, m
    z1: np.ndarray  # top above the ground at the centre, m
    material: np.ndarray
    porosity: np.ndarray  # mean depth (m) a beam enters before it returns; 0 = solid


@dataclass
class Scene:
    """One simulated scene: ``S`` sweeps at ``t = k * DT``; ego pose [S] (x, y, z, yaw)."""

    times: np.ndarray
    ego_x: np.ndarray
    ego_y: np.ndarray
    ego_z: np.ndarray
    ego_yaw: np.ndarray
    ego_speed: np.ndarray
    road: Road
    ground: Terrain
    agents: Agents
    static: Static
    meta: dict = field(default_factory=dict)


class _AgentList:
    """Collects agent groups (each [n, S]) before they are stacked into ``Agents``."""

    def __init__(self, n_steps: int) -> None:
        self.n_steps = n_steps
        self.groups: list[dict] = []

    def add(self, category, x, y, yaw, speed, size, parked, rng) -> None:
        n = len(category)
        if n == 0:
            return
        full = (n, self.n_steps)
        fam, shape, mat, shrink, lift = zip(*(_appearance(c, rng) for c in category), strict=True)
        self.groups.append(
            dict(
                x=_per_step(x, full),
                y=_per_step(y, full),
                yaw=_per_step(yaw, full),
                speed=_per_step(speed, full),
                size=np.asarray(size, dtype=np.float64).reshape(n, 3),
                category=list(category),
                attr_family=np.array(fam),
                parked=np.broadcast_to(np.asarray(parked, dtype=bool), (n,)),
                shape=np.array(shape),
                material=np.array(mat),
                shrink=np.array(shrink),
                lift=np.array(lift),
            )
        )

    def build(self) -> Agents:
        if not self.groups:
            e2 = np.zeros((0, self.n_steps))
            return Agents(e2, e2, e2, e2, np.zeros((0, 3)), [], *(np.zeros(0, int),) * 4,
                          np.zeros(0), np.zeros(0))  # fmt: skip
        cat = lambda k: np.concatenate([np.asarray(g[k]) for g in self.groups])  # noqa: E731
        return Agents(
            x=cat("x"),
            y=cat("y"),
            yaw=cat("yaw"),
            speed=cat("speed"),
            size=cat("size"),
            category=[c for g in self.groups for c in g["category"]],
            attr_family=cat("attr_family"),
            parked=cat("parked"),
            shape=cat("shape"),
            material=cat("material"),
            shrink=cat("shrink"),
            lift=cat("lift"),
        )


def _per_step(v, shape: tuple[int, int]) -> np.ndarray:
    """A scalar, [n] (constant over time) or [n, S] array as [n, S]."""
    a = np.asarray(v, dtype=np.float64)
    a = a.reshape(1, 1) if a.size == 1 else a.reshape(shape[0], -1)
    return np.broadcast_to(a, shape)


def _appearance(category: str, rng: np.random.Generator) -> tuple[int, int, int, float, float]:
    """(attribute family, LiDAR shape, material, shrink m, lift m) of one category."""
    if category.startswith("human.pedestrian"):
        return ATTR_PEDESTRIAN, CIRCLE, M_PERSON, 0.06, 0.0
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return ATTR_CYCLE, RECT, M_CYCLE, 0.04, 0.1
    if category.startswith("vehicle."):
        return ATTR_VEHICLE, RECT, M_VEHICLE, 0.05, float(rng.uniform(0.2, 0.35))
    if category in ("movable_object.trafficcone",):
        return ATTR_NONE, CIRCLE, M_REFLECTIVE, 0.05, 0.0
    if category == "movable_object.barrier":
        return ATTR_NONE, RECT, M_REFLECTIVE, 0.04, 0.0
    if category == "animal":
        return ATTR_NONE, RECT, M_MISC, 0.05, 0.1
    return ATTR_NONE, RECT, M_MISC, 0.04, 0.0


def _pick(rng: np.random.Generator, mix: dict[str, float], n: int) -> list[str]:
    names = list(mix)
    p = np.array([mix[k] for k in names])
    return [names[i] for i in rng.choice(len(names), size=n, p=p / p.sum())]


def weighted_mix(mix: dict[str, float], world: WorldConfig) -> dict[str, float]:
    """``mix`` with each category's frequency times its class-mix weight; a mix whose weights
    are all 0 keeps its defaults (its places must hold something)."""
    out = {k: v * world.weight(k) for k, v in mix.items()}
    return out if sum(out.values()) > 0 else dict(mix)


def _sizes(rng: np.random.Generator, categories: list[str]) -> np.ndarray:
    """[n, 3] sizes (w, l, h): the class mean times a few percent of per-object variation."""
    mean = np.array([SIZES[c] for c in categories]).reshape(-1, 3)
    return mean * rng.uniform(0.9, 1.1, size=mean.shape)


def speed_profile(
    rng: np.random.Generator,
    n_steps: int,
    v_range: tuple[float, float],
    p_stop: float,
    accel: float = 1.5,
    decel: float = 2.5,
    p_creep: float = 0.5,
) -> np.ndarray:
    """Speed [n_steps] (m/s) of a driver: cruise at random targets, sometimes stop and wait.

    A small state machine stepped at ``DT`` (accelerations in m/s^2): each ``hold`` period ends
    with a new target speed or, with probability ``p_stop``, a stop of 2 to 8 s (a red light,
    the end of a queue). With probability ``p_creep`` a stopped driver creeps up the queue
    (0.3-1.2 m/s) until the last second of the wait.
    """
    v = np.empty(n_steps)
    target = rng.uniform(*v_range)
    cur = rng.uniform(0.0, target) if rng.random() < 0.8 else 0.0
    hold = rng.uniform(2.0, 8.0)
    stopping, wait, creep, halted = False, 0.0, 0.0, False
    for k in range(n_steps):
        if stopping:
            if cur > creep and not halted:
                cur = max(creep, cur - decel * DT)
            else:
                halted = True
                wait -= DT
                goal = creep if wait > 1.0 else 0.0
                cur += float(np.clip(goal - cur, -decel * DT, 0.5 * accel * DT))
                if wait <= 0.0:
                    stopping = False
                    target, hold = rng.uniform(*v_range), rng.uniform(2.0, 8.0)
        else:
            cur += float(np.clip(target - cur, -decel * DT, accel * DT))
            hold -= DT
            if hold <= 0.0:
                if rng.random() < p_stop:
                    stopping, wait, halted = True, rng.uniform(2.0, 8.0), False
                    creep = rng.uniform(0.3, 1.2) if rng.random() < p_creep else 0.0
                else:
                    target, hold = rng.uniform(*v_range), rng.uniform(2.0, 8.0)
        v[k] = cur
    return v


def _travel(v: np.ndarray) -> np.ndarray:
    """Distance [S] covered by step k, integrating speed [S] at DT (0 at step 0)."""
    return DT * np.concatenate([[0.0], np.cumsum(v[:-1])])


def make_road(rng: np.random.Generator, s_lo: float, s_hi: float, ds: float = 0.5) -> Road:
    """A smooth random curvature profile (|kappa| <= ~1/90 m^-1) integrated into a centreline."""
    s = np.arange(s_lo, s_hi + ds, ds)
    amp = rng.uniform(-1.0, 1.0, 3) * np.array([1 / 200, 1 / 300, 1 / 400])
    lam = rng.uniform([60.0, 150.0, 300.0], [150.0, 300.0, 600.0])
    phase = rng.uniform(0.0, 2 * np.pi, 3)
    kappa = np.sum(amp * np.sin(2 * np.pi * s[:, None] / lam + phase), axis=1)
    i0 = int(np.argmin(np.abs(s)))
    # Heading and position from the curvature, anchored at s = 0 (a random global origin).
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    heading += rng.uniform(-np.pi, np.pi) - heading[i0]
    x = np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * ds)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * ds)])
    origin = rng.uniform(300.0, 2000.0, 2)
    x += origin[0] - x[i0]
    y += origin[1] - y[i0]
    intersections = []
    s_int = s_lo + rng.uniform(10.0, 90.0)
    while s_int < s_hi - 10.0:
        intersections.append((float(s_int), int(rng.choice([-1, 1, 0]))))
        s_int += rng.uniform(50.0, 130.0)
    return Road(s, x, y, heading, intersections)


def _runs(rng, s_lo, s_hi, length, gap) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive segments along s: (start [n], length [n]); ``length``, ``gap`` are ranges."""
    starts, lengths = [], []
    s = s_lo + rng.uniform(0.0, gap[1])
    while s < s_hi:
        ln = rng.uniform(*length)
        starts.append(s)
        lengths.append(ln)
        s += ln + rng.uniform(*gap)
    return np.array(starts), np.array(lengths)


def make_static(rng: np.random.Generator, road: Road, density: float) -> Static:
    """Buildings, walls, trees (trunk + canopy), poles and bushes along both sides of the road."""
    s_lo, s_hi = road.s[0], road.s[-1]
    # (kind, s, d, yaw offset, hx, hy, z0, z1, material, porosity) rows
    parts: list[tuple] = []

    def add(kind, s, d, hx, hy, z0, z1, mat, yaw_off=0.0, porosity=0.0):
        n = len(s)
        parts.append(
            tuple(np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()
                  for v in (kind, s, d, yaw_off, hx, hy, z0, z1, mat, porosity))
        )  # fmt: skip

    # Open streets (parks, car parks, wide verges) have fewer, farther buildings.
    openness = rng.uniform(1.0, 3.5)
    for side in (-1, 1):
        # Buildings: a near row of mixed heights and a taller row behind it.
        for setback, height, gap in (
            (
                (BUILDING_D, 22.0 + 12.0 * (openness - 1.0)),
                ((4.0, 12.0), (12.0, 35.0)),
                (1.0, 25.0 * openness),
            ),
            (
                (26.0 + 6.0 * openness, 45.0 + 6.0 * openness),
                ((6.0, 16.0), (16.0, 40.0)),
                (3.0, 20.0),
            ),
        ):
            st, ln = _runs(rng, s_lo, s_hi, (8.0, 25.0), gap)
            mid = st + ln / 2
            keep = ~road.in_intersection(mid, side, margin=ln / 2)
            st, ln, mid = st[keep], ln[keep], mid[keep]
            n = len(st)
            depth = rng.uniform(8.0, 25.0, n)
            front = rng.uniform(*setback, n)
            tall = rng.random(n) < 0.2
            h = np.where(tall, rng.uniform(*height[1], n), rng.uniform(*height[0], n))
            # Foundations go below the ground so that a building on a slope has no gap under it.
            add(RECT, mid, side * (front + depth / 2), ln / 2, depth / 2, -1.5, h, M_BUILDING)
        # Low walls and fences in front of some buildings.
        st, ln = _runs(rng, s_lo, s_hi, (5.0, 20.0), (10.0, 60.0))
        mid = st + ln / 2
        keep = ~road.in_intersection(mid, side, margin=ln / 2)
        n = int(keep.sum())
        add(RECT, mid[keep], side * 14.3, ln[keep] / 2, 0.15, 0.0, rng.uniform(0.8, 2.5, n),
            M_BUILDING)  # fmt: skip
        # Trees on the kerb side of the sidewalk, in runs.
        st, ln = _runs(rng, s_lo, s_hi, (20.0, 80.0), (5.0, 35.0))
        s_tree = np.concatenate([a + np.arange(0.0, b, rng.uniform(6.0, 12.0)) for a, b in
                                 zip(st, ln, strict=True)] or [np.zeros(0)])  # fmt: skip
        s_tree = s_tree[~road.in_intersection(s_tree, side, margin=2.0)]
        s_tree = s_tree[rng.random(len(s_tree)) < density]
        d_tree = side * (TREE_D + rng.uniform(-0.1, 0.1, len(s_tree)))
        # Park and yard trees behind the sidewalk, more of them in open streets (buildings
        # standing there hide them).
        n_yard = int(density * (openness - 0.5) * (s_hi - s_lo) / 15.0)
        s_tree = np.concatenate([s_tree, rng.uniform(s_lo, s_hi, n_yard)])
        d_tree = np.concatenate([d_tree, side * rng.uniform(16.5, 16.5 + 8.0 * openness, n_yard)])
        n = len(s_tree)
        trunk_h = rng.uniform(2.4, 3.6, n)
        add(CIRCLE, s_tree, d_tree, rng.uniform(0.15, 0.3, n), 0.0, 0.0, trunk_h, M_VEGETATION)
        # The canopy: several porous blobs per tree, so its returns form an irregular cloud; it
        # leans over the sidewalk, clear of the outer lane's trucks and buses.
        for _ in range(3):
            off = rng.uniform(-1.2, 1.2, n)
            lean = side * rng.uniform(-0.3, 1.5, n)
            add(CIRCLE, s_tree + off, d_tree + lean, rng.uniform(1.2, 2.8, n),
                0.0, trunk_h - 0.3 + rng.uniform(0.0, 1.5, n), trunk_h + rng.uniform(2.0, 6.5, n),
                M_VEGETATION, porosity=rng.uniform(0.5, 1.5, n))  # fmt: skip
        # Street lights and sign poles.
        s_pole = np.arange(s_lo + rng.uniform(0.0, 30.0), s_hi, 30.0) + rng.uniform(-5, 5)
        s_pole = s_pole[~road.in_intersection(s_pole, side, margin=1.0)]
        n = len(s_pole)
        add(CIRCLE, s_pole, side * POLE_D, 0.12, 0.0, 0.0, rng.uniform(4.0, 9.0, n), M_POLE)
        # Bushes and hedges at the back of the sidewalk.
        st, ln = _runs(rng, s_lo, s_hi, (3.0, 15.0), (10.0, 50.0))
        mid = st + ln / 2
        keep = ~road.in_intersection(mid, side, margin=ln / 2)
        n = int(keep.sum())
        add(RECT, mid[keep], side * 14.6, ln[keep] / 2, 0.4, 0.0, rng.uniform(0.6, 1.6, n),
            M_VEGETATION, porosity=rng.uniform(0.15, 0.4, n))  # fmt: skip
        # Kerbside clutter: bollards, hydrants, bins, sign posts, low planters.
        s_clut = np.sort(rng.uniform(s_lo, s_hi, int((s_hi - s_lo) / 12.0)))
        s_clut = s_clut[~road.in_intersection(s_clut, side, margin=1.0)]
        n = len(s_clut)
        # On the kerb line with the trees and poles, clear of the sidewalk's walkers.
        add(CIRCLE, s_clut, side * rng.uniform(9.95, 10.05, n), rng.uniform(0.08, 0.22, n), 0.0,
            0.0, rng.uniform(0.4, 1.2, n), M_MISC)  # fmt: skip
        # Grass verges and shrubs beyond the sidewalk in the gaps between buildings.
        s_shrub = rng.uniform(s_lo, s_hi, int(openness * (s_hi - s_lo) / 3.0))
        n = len(s_shrub)
        add(
            CIRCLE,
            s_shrub,
            side * rng.uniform(14.8, 14.8 + 10.0 * openness, n),
            rng.uniform(0.3, 1.2, n),
            0.0,
            -0.2,
            rng.uniform(0.2, 1.4, n),
            M_VEGETATION,
            porosity=rng.uniform(0.2, 0.8, n),
        )

    kind, s, d, yaw_off, hx, hy, z0, z1, mat, por = (
        np.concatenate(c) for c in zip(*parts, strict=True)
    )
    cx, cy, heading = road.pose(s, d)
    return Static(
        kind=kind.astype(np.int64), cx=cx, cy=cy, yaw=heading + yaw_off, hx=hx, hy=hy, z0=z0,
        z1=z1, material=mat.astype(np.int64), porosity=por,
    )  # fmt: skip


def _platoon(rng, s_lo, s_hi, lengths_fn, gap, exclude=None):
    """Positions along s of a queue in [s_lo, s_hi]: centres [n] and lengths [n].

    ``lengths_fn(n)`` draws n lengths; ``gap`` is the (min, max) of the free space between
    consecutive objects; ``exclude`` (centre, half-length) keeps that stretch free.
    """
    centres, lengths, names = [], [], []
    s = s_lo + rng.uniform(0.0, gap[1])
    while s < s_hi:
        name, ln = lengths_fn()
        c = s + ln / 2
        if exclude is None or abs(c - exclude[0]) > exclude[1] + ln / 2 + gap[0]:
            centres.append(c)
            lengths.append(ln)
            names.append(name)
        s += ln + rng.uniform(*gap)
    return np.array(centres), np.array(lengths), names


def simulate_scene(
    rng: np.random.Generator, duration_s: float, world: WorldConfig | None = None
) -> Scene:
    """Simulate one scene of ``duration_s`` seconds (sweeps at 0, DT, ..., up to duration_s).

    ``world`` (default ``WorldConfig()``): class mix and terrain settings.
    """
    world = world or WorldConfig()
    n_steps = int(np.floor(duration_s / DT + 1e-9)) + 1
    times = np.arange(n_steps) * DT
    busy = rng.uniform(0.5, 1.2)  # scene-level traffic density

    # Ego: most scenes drive (0-15 m/s with stops at lights), some wait the whole scene.
    if rng.random() < 0.1:
        ego_v = np.zeros(n_steps)
    else:
        ego_v = speed_profile(rng, n_steps, (4.0, 14.0), p_stop=0.3)
    ego_s = _travel(ego_v)
    s_lo, s_hi = -ROAD_MARGIN, ego_s[-1] + ROAD_MARGIN
    road = make_road(rng, s_lo, s_hi)
    ground = make_terrain(rng, road, INTERSECTION_WIDTH, KERB_D, SIDEWALK_END_D, world.max_slope)
    static = make_static(rng, road, density=rng.uniform(0.5, 1.0))
    agents = _AgentList(n_steps)
    ego_d = LANES[EGO_LANE][0]

    lane_mix = weighted_mix(LANE_MIX, world)
    parked_mix = weighted_mix(PARKED_MIX, world)
    ped_mix = weighted_mix(PED_MIX, world)

    def lane_vehicle():
        name = _pick(rng, lane_mix, 1)[0]
        return name, SIZES[name][1] * rng.uniform(0.9, 1.1)

    # Moving traffic: each lane is a queue that moves with the lane's speed profile, so the
    # gaps between its vehicles stay constant (no collisions); the ego lane moves with the ego.
    for lane, (d, direction) in enumerate(LANES):
        v = ego_v if lane == EGO_LANE else speed_profile(rng, n_steps, (3.0, 13.0), p_stop=0.35)
        travel = direction * _travel(v)
        span = abs(travel[-1])
        exclude = (0.0, 2.4 + 1.0) if lane == EGO_LANE else None
        centres, lengths, names = _platoon(
            rng, s_lo - span, s_hi + span, lane_vehicle, (5.0, 80.0 / busy), exclude
        )
        if len(centres) == 0:
            continue
        s_t = centres[:, None] + travel[None, :]
        on_road = np.any((s_t > s_lo) & (s_t < s_hi), axis=1)
        s_t, lengths, names = (
            s_t[on_road],
            lengths[on_road],
            [n for n, k in zip(names, on_road, strict=True) if k],
        )
        size = _sizes(rng, names)
        size[:, 1] = lengths
        x, y, h = road.pose(s_t, d)
        yaw = h if direction > 0 else h + np.pi
        speed = np.broadcast_to(v, s_t.shape).copy()
        if abs(d) > 3.0:
            x, y, yaw, speed = _turns(rng, road, s_t, x, y, yaw, v, direction, lengths)
        agents.add(names, x, y, yaw, speed, size, False, rng)

    # Cyclists in the bike lanes at 2.5-6.5 m/s (rarer than cars; class_mix scales them).
    w_bike = world.weight("vehicle.bicycle")
    for side in (-1, 1):
        if w_bike <= 0:
            break
        direction = -side
        v = rng.uniform(2.5, 6.5)
        travel = direction * v * times
        centres, lengths, names = _platoon(
            rng, s_lo - v * duration_s, s_hi + v * duration_s,
            lambda: ("vehicle.bicycle", 1.7), (30.0 / w_bike, 400.0 / w_bike),
        )  # fmt: skip
        if len(centres) == 0:
            continue
        s_t = centres[:, None] + travel[None, :]
        x, y, h = road.pose(s_t, side * BIKE_D)
        agents.add(names, x, y, h if direction > 0 else h + np.pi, np.full(s_t.shape, v),
                   _sizes(rng, names), False, rng)  # fmt: skip

    # Parked vehicles in the parking lanes and construction zones with cones and barriers.
    for side in (-1, 1):
        zones_st, zones_ln = _runs(rng, s_lo, s_hi, (15.0, 40.0), (150.0, 600.0))
        in_zone = lambda s, a=zones_st, b=zones_ln: np.any(  # noqa: E731
            (s[:, None] > a - 3.0) & (s[:, None] < a + b + 3.0), axis=1
        )
        st, ln = _runs(rng, s_lo, s_hi, (10.0, 60.0), (5.0, 40.0 / busy))
        s_car, names = [], []
        for a, b in zip(st, ln, strict=True):
            s = a
            while s < a + b:
                name = _pick(rng, parked_mix, 1)[0]
                length = SIZES[name][1] * rng.uniform(0.9, 1.1)
                s_car.append(s + length / 2)
                names.append(name)
                s += length + rng.uniform(0.8, 4.0)
        s_car = np.array(s_car)
        if len(s_car):
            keep = ~(road.in_intersection(s_car, side, margin=4.0) | in_zone(s_car))
            s_car, names = s_car[keep], [n for n, k in zip(names, keep, strict=True) if k]
            x, y, h = road.pose(s_car, side * PARK_D + rng.uniform(-0.15, 0.15, len(s_car)))
            yaw = (h if side < 0 else h + np.pi) + rng.normal(0.0, 0.03, len(s_car))
            agents.add(names, x, y, yaw, 0.0, _sizes(rng, names), True, rng)
        for a, b in zip(zones_st, zones_ln, strict=True):
            _construction_zone(rng, road, agents, side, a, b)

    # Pedestrians: sidewalk sub-lanes at constant walking speed, and people standing.
    for side in (-1, 1):
        for d_abs, direction in PED_SUBLANES:
            direction = direction * -side
            v = rng.uniform(1.1, 1.7)
            centres, _, names = _platoon(
                rng, s_lo - v * duration_s, s_hi + v * duration_s,
                lambda: (_pick(rng, ped_mix, 1)[0] if rng.random() > 0.01 else "animal", 0.8),
                (2.0, 220.0 / busy / max(world.weight("human.pedestrian.adult"), 1e-3)),
            )  # fmt: skip
            if len(centres) == 0:
                continue
            s_t = centres[:, None] + direction * v * times[None, :]
            x, y, h = road.pose(s_t, side * d_abs)
            agents.add(names, x, y, h if direction > 0 else h + np.pi, np.full(s_t.shape, v),
                       _sizes(rng, names), False, rng)  # fmt: skip
        # Standing people (groups), bins and parked bicycles at the back of the sidewalk.
        standing = weighted_mix({"human.pedestrian.adult": 0.6,
                                 "movable_object.pushable_pullable": 0.25,
                                 "vehicle.bicycle": 0.05, "static_object.bicycle_rack": 0.05},
                                world)  # fmt: skip
        centres, _, names = _platoon(
            rng, s_lo, s_hi, lambda m=standing: (_pick(rng, m, 1)[0], 0.8), (0.5, 120.0 / busy)
        )
        if len(centres):
            x, y, h = road.pose(centres, side * STANDING_D)
            yaw = h + rng.uniform(-np.pi, np.pi, len(centres))
            rack = np.array([n == "static_object.bicycle_rack" for n in names])
            yaw = np.where(rack, h + np.pi / 2, yaw)
            agents.add(names, x, y, yaw, 0.0, _sizes(rng, names), True, rng)

    crossing = _crossings(rng, road, agents, times, busy, ped_mix,
                          world.weight("human.pedestrian.adult"))  # fmt: skip

    ex, ey, eh = road.pose(ego_s, ego_d)
    return Scene(
        times=times, ego_x=ex, ego_y=ey, ego_z=ground.height(ex, ey), ego_yaw=eh,
        ego_speed=ego_v, road=road, ground=ground, agents=agents.build(), static=static,
        meta={"busy": busy, "crossing": crossing},
    )  # fmt: skip


def _crossings(rng, road: Road, agents: _AgentList, times, busy, ped_mix, weight: float) -> int:
    """Groups of pedestrians that wait at the kerb beside a side street, then cross the road.

    Each group (1-4 people) waits until a random time, walks across at 0.9-1.6 m/s, and stands
    on the far sidewalk; positions [n, S] follow the crosswalk just outside the opening.
    Returns the number of people placed.
    """
    placed = 0
    for s_int, _ in road.intersections:
        for _ in range(rng.poisson(1.5 * busy * weight)):
            size = int(rng.integers(1, 5))
            start_side = int(rng.choice([-1, 1]))
            s_c = s_int + rng.choice([-1, 1]) * (INTERSECTION_WIDTH / 2 + 2.0)
            t0 = rng.uniform(-5.0, times[-1])
            v = rng.uniform(0.9, 1.6)
            d0, d1 = start_side * (KERB_D + 1.0), -start_side * (KERB_D + 1.0)
            names = _pick(rng, ped_mix, size)
            s_off = rng.uniform(-1.2, 1.2, size)
            d_off = rng.uniform(-0.6, 0.6, size)
            walked = np.clip(v * (times - t0), 0.0, abs(d1 - d0))
            d_t = d0 - start_side * walked[None, :] + d_off[:, None]
            s_t = np.broadcast_to(s_c + s_off[:, None], d_t.shape)
            x, y, h = road.pose(s_t, d_t)
            walking = (times > t0) & (walked < abs(d1 - d0))
            speed = np.broadcast_to(np.where(walking, v, 0.0), d_t.shape)
            yaw = h - start_side * np.pi / 2
            agents.add(names, x, y, yaw, speed, _sizes(rng, names), False, rng)
            placed += size
    return placed


def _construction_zone(rng, road: Road, agents: _AgentList, side: int, start: float, length: float):
    """Cones along the lane edge, barriers along the kerb, maybe a construction vehicle."""
    if road.in_intersection(np.array([start + length / 2]), side, margin=length / 2)[0]:
        return
    free = None
    if rng.random() < 0.5:
        name = "vehicle.construction" if rng.random() < 0.7 else "vehicle.truck"
        size = _sizes(rng, [name])
        c = start + length / 2
        free = (c, size[0, 1] / 2 + 1.0)
        x, y, h = road.pose(np.array([c]), side * PARK_D)
        agents.add([name], x, y, h if side < 0 else h + np.pi, 0.0, size, True, rng)
    for name, d_abs, step in (
        ("movable_object.trafficcone", 7.45, 3.0),
        ("movable_object.barrier", 9.4, 2.7),
    ):
        s = start + np.arange(0.0, length, step)
        if free is not None:
            s = s[np.abs(s - free[0]) > free[1]]
        n = len(s)
        if n == 0:
            continue
        x, y, h = road.pose(s, side * d_abs)
        # A barrier's long side is its width (box y): turn it to lie along the road.
        yaw = h + (np.pi / 2 if name == "movable_object.barrier" else rng.uniform(-np.pi, np.pi, n))
        agents.add([name] * n, x, y, yaw, 0.0, _sizes(rng, [name] * n), True, rng)


def _turns(rng, road: Road, s_t, x, y, yaw, v, direction: int, lengths):
    """Let some vehicles of an outer lane turn right into side streets (unicycle at DT).

    ``s_t``, ``x``, ``y``, ``yaw``: [n, S] lane-following states; ``v``: [S] lane speed.
    A turner follows its lane until ``TURN_RADIUS`` before the side street's axis, then turns at
    ``TURN_SPEED`` at most and yaw rate ``-v / TURN_RADIUS`` through 90 degrees and drives
    straight on.
    Returns (x, y, yaw, speed), each [n, S].
    """
    speed = np.broadcast_to(v, s_t.shape).copy()
    side = -direction  # a right turn goes to the side on the driver's right
    streets = [s for s, sd in road.intersections if sd in (side, 0)]
    if not streets:
        return x, y, yaw, speed
    x, y, yaw = x.copy(), y.copy(), yaw.copy()
    order = np.argsort(s_t[:, 0])
    for i in range(len(s_t)):
        k0 = None
        for s_int in streets:
            start = s_int - direction * TURN_RADIUS
            crossed = np.nonzero(direction * (s_t[i] - start) >= 0)[0]
            if len(crossed) and crossed[0] > 0 and rng.random() < 0.35:
                k0 = int(crossed[0])
                break
        if k0 is None:
            continue
        # The vehicle behind must be far enough back not to touch it while it slows along s.
        rank = int(np.nonzero(order == i)[0][0])
        behind = rank - direction
        if 0 <= behind < len(s_t):
            j = order[behind]
            gap = abs(s_t[i, 0] - s_t[j, 0]) - (lengths[i] + lengths[j]) / 2
            if gap < 6.0:
                continue
        turned = 0.0
        for k in range(k0, s_t.shape[1] - 1):
            # Slow through the corner (and on the new street's first metres), then lane speed.
            vk = min(v[k], TURN_SPEED) if turned < np.pi / 2 or k - k0 < 40 else v[k]
            speed[i, k] = vk
            step = vk * DT
            dpsi = -min(step / TURN_RADIUS, np.pi / 2 - turned)
            mid = yaw[i, k] + dpsi / 2
            x[i, k + 1] = x[i, k] + step * np.cos(mid)
            y[i, k + 1] = y[i, k] + step * np.sin(mid)
            yaw[i, k + 1] = yaw[i, k] + dpsi
            turned -= dpsi
    return x, y, yaw, speed


def boxes_at(scene: Scene, k: int) -> np.ndarray:
    """[A, 10] true boxes of all agents at sweep ``k``: centre xyz, size wlh, quaternion wxyz."""
    from motionnet_pl.data.geometry import yaw_to_quat

    a = scene.agents
    x, y = a.x[:, k], a.y[:, k]
    z = scene.ground.height(x, y) + a.size[:, 2] / 2
    return np.concatenate([np.stack([x, y, z], 1), a.size, yaw_to_quat(a.yaw[:, k])], axis=1)
