"""Scene simulation for the synthetic world: a curved road, the ego car, agents, static structure.

Everything is in the global frame, metres, radians, and sampled at the 20 Hz sweep times
(``DT`` apart). A scene comes from one ``numpy.random.Generator``, so a scene seed fixes it.

Road coordinates: ``s`` is arc length along the centreline, ``d`` the lateral offset (positive to
the left of the direction of increasing ``s``). Traffic drives on the right: lanes with ``d < 0``
run towards increasing ``s``.

The cross-section, in metres of ``|d|``:
lanes at 1.75 and 5.25, bike lane 6.9, parking 8.6, kerb 9.8, sidewalk to 13.8, buildings
from 15.0 on (farther in open streets). The ground (``terrain``) is crowned, kerbed and rolling.

Behaviour (``traffic``): the drivers of a scene keep a city street's or an arterial's speed,
follow each other, stop at the stop lines of red traffic lights and queue behind them, creep up
and start again on green; some outer-lane drivers, and the ego in some scenes, turn right into
side streets; cyclists ride the bike lanes and stop at red too; pedestrians walk the sidewalks,
stand in groups, and wait at crosswalks to cross on the main road's red.
``WorldConfig.class_mix`` scales how often each category is placed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from motionnet_pl.data.synth.config import WorldConfig
from motionnet_pl.data.synth.terrain import PROFILE_HALF_WIDTH as PROFILE_D
from motionnet_pl.data.synth.terrain import Terrain, make_terrain
from motionnet_pl.data.synth.traffic import (
    CAR,
    CYCLIST,
    DT,
    STOP_LINE,
    TURN_ARC,
    TURN_RADIUS,
    follow_lane,
    lane_poses,
    signal_phases,
    turn_start,
)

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
INTERSECTION_WIDTH = 16.0
ARTERIAL_SHARE = 0.3  # scenes on an arterial (faster drivers) rather than a city street
SIGNAL_SHARE = 0.7  # side streets with traffic lights
EGO_TURN_SHARE = 0.4  # scenes whose ego drives the outer lane and turns right
EGO_RED_SHARE = 0.5  # scenes whose ego reaches a light as it turns red (it brakes and waits)
TURN_SHARE = 0.3  # outer-lane drivers that turn right at the next side street
EGO_SIDE_STREET = 28.0  # m down the side street where a turned ego stops (its trip's end)
EGO_LENGTH = 4.6  # m, the ego car (not annotated)
EGO_GAP = 3.5  # m the ego stops behind its leader (a careful driver; the data car)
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


def make_road(
    rng: np.random.Generator,
    s_lo: float,
    s_hi: float,
    intersections: list[tuple[float, int]],
    ds: float = 0.5,
) -> Road:
    """A smooth random curvature profile (|kappa| <= ~1/90 m^-1) integrated into a centreline
    over [s_lo, s_hi]; ``intersections`` (s, side) as ``Road.intersections``."""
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
    inside = [(s_i, side) for s_i, side in intersections if s_lo + 10.0 < s_i < s_hi - 10.0]
    return Road(s, x, y, heading, inside)


def _intersections(rng, s_lo: float, s_hi: float) -> list[tuple[float, int]]:
    """Side streets every 50-130 m along [s_lo, s_hi]: (s of the axis, side +1 / -1 / 0 both)."""
    out = []
    s_int = s_lo + rng.uniform(10.0, 90.0)
    while s_int < s_hi - 10.0:
        out.append((float(s_int), int(rng.choice([-1, 1, 0]))))
        s_int += rng.uniform(50.0, 130.0)
    return out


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
        # Buildings along the side streets, behind a sidewalk on each side of the opening.
        for s_int, int_side in road.intersections:
            if int_side not in (side, 0):
                continue
            for edge in (-1, 1):
                st, ln = _runs(rng, 0.0, 70.0, (8.0, 25.0), (1.0, 5.0 * openness))
                n = len(st)
                depth = rng.uniform(8.0, 20.0, n)
                h = np.where(rng.random(n) < 0.2, rng.uniform(12.0, 35.0, n),
                             rng.uniform(4.0, 12.0, n))  # fmt: skip
                s_b = s_int + edge * (INTERSECTION_WIDTH / 2 + 2.5 + depth / 2)
                add(RECT, s_b, side * (BUILDING_D + 2.0 + st + ln / 2), ln / 2, depth / 2, -1.5, h,
                    M_BUILDING, yaw_off=np.pi / 2)  # fmt: skip
                # Street trees on its kerb line, a trunk and a porous canopy each.
                d_t = side * np.arange(BUILDING_D + rng.uniform(0.0, 8.0), PROFILE_D, 9.0)
                d_t = d_t[rng.random(len(d_t)) < density]
                n = len(d_t)
                s_t = np.full(n, s_int + edge * (INTERSECTION_WIDTH / 2 + 1.0))
                trunk = rng.uniform(2.4, 3.6, n)
                add(CIRCLE, s_t, d_t, rng.uniform(0.15, 0.3, n), 0.0, 0.0, trunk, M_VEGETATION)
                add(CIRCLE, s_t + edge * rng.uniform(0.0, 1.0, n), d_t, rng.uniform(1.5, 2.8, n),
                    0.0, trunk - 0.3, trunk + rng.uniform(2.0, 6.0, n), M_VEGETATION,
                    porosity=rng.uniform(0.5, 1.5, n))  # fmt: skip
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

    ``world`` (default ``WorldConfig()``): class mix and terrain settings. ``Scene.meta``
    names what the scene holds: ``busy``, ``v_road`` (the drivers' speed, m/s), ``signals``
    ((s of the side street, red bool [S]) of each traffic light), ``ego_turn`` (lane p where the
    ego's right turn starts, nan: none) and ``crossing`` (people placed at crosswalks).
    """
    world = world or WorldConfig()
    n_steps = int(np.floor(duration_s / DT + 1e-9)) + 1
    times = np.arange(n_steps) * DT
    busy = rng.uniform(0.5, 1.2)  # scene-level traffic density
    # A city street or an arterial: the desired speed of the scene's drivers (m/s).
    v_road = rng.uniform(10.5, 13.5) if rng.random() < ARTERIAL_SHARE else rng.uniform(7.0, 10.5)
    # Traffic is simulated over a stretch that anything reaching the road in the scene starts in.
    span = 2.0 * (1.15 * v_road * duration_s + ROAD_MARGIN)
    streets = _intersections(rng, -1.5 * span, 1.5 * span)
    # The ego drives the outer lane in some scenes and turns right at the first side street on
    # the right that it reaches in the middle of the scene (one is opened there when none is).
    ego_lane = 1 if rng.random() < EGO_TURN_SHARE else 0
    ego_turn = np.nan
    if ego_lane == 1:
        # Late enough that most of the scene is on the main road, early enough to get there.
        reach = (0.45 * v_road * duration_s, 0.75 * v_road * duration_s)
        order = [i for i, (s, _) in enumerate(streets) if reach[0] < turn_start(s, 1) < reach[1]]
        right = [i for i in order if streets[i][1] in (-1, 0)]
        if order and not right:
            streets[order[0]] = (streets[order[0]][0], 0)
            right = order[:1]
        ego_turn = turn_start(streets[right[0]][0], 1) if right else np.nan
    ego_end = ego_turn + TURN_ARC + EGO_SIDE_STREET
    # Traffic lights; in some scenes the first one ahead of the ego turns red as it comes.
    signals = []
    catch = rng.random() < EGO_RED_SHARE
    for s, _ in streets:
        if rng.random() < SIGNAL_SHARE:
            red_at = None
            if catch and s - STOP_LINE > 10.0:
                red_at, catch = (s - STOP_LINE) / v_road - rng.uniform(1.0, 5.0), False
            signals.append((s, signal_phases(rng, n_steps, red_at=red_at)))

    lane_mix = weighted_mix(LANE_MIX, world)
    parked_mix = weighted_mix(PARKED_MIX, world)
    ped_mix = weighted_mix(PED_MIX, world)

    def lane_vehicle():
        name = _pick(rng, lane_mix, 1)[0]
        return name, SIZES[name][1] * rng.uniform(0.9, 1.1)

    # Moving traffic: each lane's drivers follow each other and stop for red lights.
    traffic = []  # (d, direction, p [n, S], v [n, S], lengths [n], names, turn_at [n])
    for lane, (d, direction) in enumerate(LANES):
        ego_here = lane == ego_lane
        exclude = (0.0, EGO_LENGTH / 2 + 1.0) if ego_here else None
        # The ego at lane p = s = 0 at the start, the others around it.
        p0, lengths, names = _platoon(rng, -span, span, lane_vehicle, (5.0, 80.0 / busy), exclude)
        n = len(p0)
        heavy = np.array([SIZES[c][1] > 6.0 for c in names], dtype=bool)
        v_des = v_road * rng.uniform(0.8, 1.1, n) * np.where(heavy, 0.85, 1.0)
        turn_at = np.full(n, np.nan)
        if abs(d) > 3.0:  # the outer lane: right turns into the side streets on the right
            starts = np.sort([turn_start(s, direction) for s, side in streets
                              if side in (-direction, 0)])  # fmt: skip
            for i in np.nonzero(rng.random(n) < TURN_SHARE)[0]:
                nxt = starts[starts > p0[i] + 10.0]
                turn_at[i] = nxt[0] if len(nxt) else np.nan
        end_at, gap = np.full(n, np.nan), np.full(n, CAR.gap)
        if ego_here:
            p0, lengths = np.append(p0, 0.0), np.append(lengths, EGO_LENGTH)
            v_des = np.append(v_des, v_road * rng.uniform(0.85, 1.0))
            turn_at, end_at = np.append(turn_at, ego_turn), np.append(end_at, ego_end)
            gap = np.append(gap, EGO_GAP)
        p, v = _drive(p0, lengths, v_des, direction, signals, n_steps, CAR, turn_at, end_at, gap)
        if ego_here:
            ego_p, ego_v = p[-1], v[-1]
            p, v, lengths, turn_at = p[:-1], v[:-1], lengths[:-1], turn_at[:-1]
        traffic.append((d, direction, p, v, lengths, names, turn_at))

    # Cyclists in the bike lanes at 3-6.5 m/s, stopping at red lights too (rarer than cars;
    # class_mix scales them).
    w_bike = world.weight("vehicle.bicycle")
    for side in (-1, 1):
        if w_bike <= 0:
            break
        p0, lengths, names = _platoon(rng, -span, span, lambda: ("vehicle.bicycle", 1.7),
                                      (30.0 / w_bike, 400.0 / w_bike))  # fmt: skip
        p, v = _drive(p0, lengths, rng.uniform(3.0, 6.5, len(p0)), -side, signals, n_steps,
                      CYCLIST)  # fmt: skip
        traffic.append((side * BIKE_D, -side, p, v, lengths, names, np.full(len(p0), np.nan)))

    # The road runs from well behind the ego's start to well beyond where it leaves it.
    ego_s = np.where(ego_p > ego_turn, ego_turn + TURN_RADIUS, ego_p)
    s_lo, s_hi = float(ego_s[0]) - ROAD_MARGIN, float(ego_s[-1]) + ROAD_MARGIN
    road = make_road(rng, s_lo, s_hi, streets)
    ground = make_terrain(rng, road, INTERSECTION_WIDTH, KERB_D, SIDEWALK_END_D, world.max_slope)
    static = make_static(rng, road, density=rng.uniform(0.5, 1.0))
    agents = _AgentList(n_steps)

    for d, direction, p, v, lengths, names, turn_at in traffic:
        turned = np.isfinite(turn_at)[:, None] & (p > turn_at[:, None])
        s_main = direction * np.where(turned, turn_at[:, None] + TURN_RADIUS, p)
        keep = np.any((s_main > s_lo) & (s_main < s_hi), axis=1)
        if not keep.any():
            continue
        kept = [c for c, k in zip(names, keep, strict=True) if k]
        size = _sizes(rng, kept)
        size[:, 1] = lengths[keep]
        x, y, yaw = lane_poses(road, p[keep], d, direction, turn_at[keep])
        agents.add(kept, x, y, yaw, v[keep], size, False, rng)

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
        # Standing groups of 1-4 people, bins and parked bicycles at the back of the sidewalk.
        standing = weighted_mix({"human.pedestrian.adult": 0.6,
                                 "movable_object.pushable_pullable": 0.25,
                                 "vehicle.bicycle": 0.05, "static_object.bicycle_rack": 0.05},
                                world)  # fmt: skip
        centres, _, names = _platoon(
            rng, s_lo, s_hi, lambda m=standing: (_pick(rng, m, 1)[0], 2.0), (0.5, 120.0 / busy)
        )
        if len(centres):
            ped = np.array([n.startswith("human.pedestrian") for n in names])
            count = np.where(ped, rng.integers(1, 5, len(names)), 1)
            group = np.repeat(np.arange(len(names)), count)
            names = [_pick(rng, ped_mix, 1)[0] if ped[g] else names[g] for g in group]
            # People of a group within a metre of its centre, facing it.
            s_off = np.where(ped[group], rng.uniform(-0.8, 0.8, len(group)), 0.0)
            d_off = np.where(ped[group], rng.uniform(-0.35, 0.35, len(group)), 0.0)
            x, y, h = road.pose(centres[group] + s_off, side * (STANDING_D + d_off))
            face = np.arctan2(-d_off, -s_off)
            yaw = np.where(ped[group], h + face, h + rng.uniform(-np.pi, np.pi, len(group)))
            rack = np.array([n == "static_object.bicycle_rack" for n in names])
            yaw = np.where(rack, h + np.pi / 2, yaw)
            # People standing are never quite still: each sways about its place (amplitude
            # 0.05-0.4 m, period 4-12 s, in any direction).
            who = ped[group]
            amp = np.where(who, rng.uniform(0.05, 0.4, len(group)), 0.0)[:, None]
            omega = (2 * np.pi / rng.uniform(4.0, 12.0, len(group)))[:, None]
            phase = omega * times[None, :] + rng.uniform(0.0, 2 * np.pi, len(group))[:, None]
            way = rng.uniform(-np.pi, np.pi, len(group))[:, None]
            x = x[:, None] + amp * np.sin(phase) * np.cos(way)
            y = y[:, None] + amp * np.sin(phase) * np.sin(way)
            speed = np.abs(amp * omega * np.cos(phase))
            agents.add(names, x, y, yaw, speed, _sizes(rng, names), ~who, rng)

    crossing = _crossings(rng, road, agents, times, busy, ped_mix,
                          world.weight("human.pedestrian.adult"), signals)  # fmt: skip

    ex, ey, eh = (a[0] for a in lane_poses(road, ego_p[None], LANES[ego_lane][0], 1,
                                           np.array([ego_turn])))  # fmt: skip
    return Scene(
        times=times, ego_x=ex, ego_y=ey, ego_z=ground.height(ex, ey), ego_yaw=eh,
        ego_speed=ego_v, road=road, ground=ground, agents=agents.build(), static=static,
        meta={"busy": busy, "v_road": v_road, "signals": signals,
              "ego_turn": float(ego_turn), "crossing": crossing},
    )  # fmt: skip


def _drive(
    p0, length, v_des, direction, signals, n_steps, driver, turn_at=None, end_at=None, gap=None
):
    """``traffic.follow_lane`` for vehicles given in any order, stopping at the red phases of
    ``signals`` [(s, red [S])]: positions and speeds [n, S] in the order given."""
    p0 = np.asarray(p0, dtype=np.float64)
    order = np.argsort(-p0, kind="stable")
    pick = lambda a: None if a is None else np.asarray(a)[order]  # noqa: E731
    stops = [(direction * s - STOP_LINE, red) for s, red in signals]
    p, v = follow_lane(p0[order], pick(length), pick(v_des), stops, n_steps, driver,
                       pick(turn_at), pick(end_at), pick(gap))  # fmt: skip
    back = np.empty_like(order)
    back[order] = np.arange(len(order))
    return p[back], v[back]


def _crossings(rng, road: Road, agents: _AgentList, times, busy, ped_mix, weight: float,
               signals) -> int:  # fmt: skip
    """Groups of pedestrians at the crosswalks of the signalised side streets.

    Each group (1-4 people) stands at the kerb until the main road's next red phase, crosses
    after a reaction time at a pace that reaches the far kerb before the green (0.9-1.6 m/s or
    faster), and stands on the far sidewalk; a group whose red does not come in the scene waits
    throughout. Positions [n, S] follow the crosswalk between the stop line and the opening.
    Returns the number of people placed.
    """
    placed = 0
    n_steps = len(times)
    width = 2 * (KERB_D + 0.8)  # kerb to kerb, plus a step onto each sidewalk
    for s_int, red in signals:
        if not road.s[0] + 20.0 < s_int < road.s[-1] - 20.0:
            continue
        onsets = np.nonzero(red[1:] & ~red[:-1])[0] + 1
        ends = np.nonzero(~red[1:] & red[:-1])[0] + 1
        for _ in range(rng.poisson(2.0 * busy * weight)):
            size = int(rng.integers(1, 5))
            start_side = int(rng.choice([-1, 1]))
            s_c = s_int + rng.choice([-1, 1]) * (STOP_LINE + INTERSECTION_WIDTH / 2) / 2
            reaction = rng.uniform(0.5, 2.5)
            k0 = int(onsets[0]) if len(onsets) else n_steps
            t0 = k0 * DT + reaction
            later = ends[ends > k0]
            t_green = later[0] * DT if len(later) else t0 + 20.0
            v = max(rng.uniform(0.9, 1.6), width / max(t_green - t0 - 0.5, 1.0))
            names = _pick(rng, ped_mix, size)
            s_off = rng.uniform(-1.0, 1.0, size)
            d_off = rng.uniform(-0.5, 0.5, size)
            walked = np.clip(v * (times - t0), 0.0, width)
            d_t = start_side * width / 2 - start_side * walked[None, :] + d_off[:, None]
            s_t = np.broadcast_to(s_c + s_off[:, None], d_t.shape)
            x, y, h = road.pose(s_t, d_t)
            walking = (times > t0) & (walked < width)
            speed = np.broadcast_to(np.where(walking, v, 0.0), d_t.shape)
            agents.add(names, x, y, h - start_side * np.pi / 2, speed, _sizes(rng, names), False,
                       rng)  # fmt: skip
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


def boxes_at(scene: Scene, k: int) -> np.ndarray:
    """[A, 10] true boxes of all agents at sweep ``k``: centre xyz, size wlh, quaternion wxyz."""
    from motionnet_pl.data.geometry import yaw_to_quat

    a = scene.agents
    x, y = a.x[:, k], a.y[:, k]
    z = scene.ground.height(x, y) + a.size[:, 2] / 2
    return np.concatenate([np.stack([x, y, z], 1), a.size, yaw_to_quat(a.yaw[:, k])], axis=1)
