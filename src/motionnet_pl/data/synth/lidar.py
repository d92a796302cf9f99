"""A vectorised 32-beam spinning LiDAR (nuScenes HDL-32E-like) cast against vertical prisms.

Every firing (azimuth) sends 32 beams that share one vertical plane, so the scene is cut with
2D rays first: each ray against each object's footprint (oriented rectangle or circle) gives the
horizontal-range interval ``[t_in, t_out]`` of that (azimuth, object) pair, kept sparse. A beam
of elevation ``e`` is inside the object's height span ``[z_bottom, z_top]`` over a second
interval of horizontal range; a hit is the first range in both. The ground is a hit where the
beam meets the height field (bisection). Each beam returns its first hit (occlusion).

Ranges ``t`` are horizontal (metres in the xy plane); a point is ``(t cos a, t sin a, t tan e)``
in the sensor frame (x right, y forward, z up for nuScenes' LIDAR_TOP).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionnet_pl.data.synth.terrain import Terrain
from motionnet_pl.data.synth.world import CIRCLE, M_GROUND, M_ROOF, Scene

# Mean intensity (0..255) per material (world.M_*): road dark, retro-reflectors bright.
MATERIAL_INTENSITY = np.array([8.0, 28.0, 15.0, 35.0, 32.0, 18.0, 120.0, 25.0, 25.0, 22.0])
NO_HIT = -1  # owner of a beam without return
GROUND = -2  # owner of a ground return
ROOF = -3  # owner of an ego-roof return
STATIC = -4  # owner of a return from unannotated structure


@dataclass(frozen=True)
class LidarSpec:
    """Beam layout and error model. Angles in degrees, distances in metres."""

    n_azimuth: int = 1084
    elevation_min_deg: float = -30.67
    elevation_max_deg: float = 10.67
    n_rings: int = 32
    max_range: float = 100.0
    range_noise: float = 0.02
    dropout: float = 0.02
    # The ego roof, in the sensor frame: a plane ``roof_z`` below the sensor whose edge lies at
    # horizontal distance ``roof_edge[i]`` where the azimuth's share ``u`` (a triangle wave over
    # the turn, 0 straight back) is ``roof_share[i]``: the quantiles of the real roof outline.
    roof_z: float = -0.33
    roof_share: tuple[float, ...] = (0.0, 0.18, 0.48, 0.68, 0.74, 0.96, 1.0)
    roof_edge: tuple[float, ...] = (0.45, 0.556, 0.657, 0.741, 0.79, 0.845, 0.86)

    @property
    def elevations(self) -> np.ndarray:
        """[n_rings] beam elevations (rad), ring 0 the lowest."""
        return np.radians(np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.n_rings))


@dataclass
class Prisms:
    """Vertical prisms [K] in the global frame: footprint and height span (metres, rad).

    ``kind`` 0 = rectangle (centre ``cx, cy``, heading ``yaw``, half-sizes ``hx`` along the
    heading, ``hy`` across), 1 = circle of radius ``hx``; ``zb``, ``zt`` bottom and top (global z);
    ``material`` world.M_*; ``owner`` the agent index, or STATIC; ``porosity`` the mean depth
    (m, exponential) a beam goes into the prism before it returns, 0 for a solid surface; a beam
    whose depth would take it out of the prism passes through (foliage).
    """

    kind: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    yaw: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    zb: np.ndarray
    zt: np.ndarray
    material: np.ndarray
    owner: np.ndarray
    porosity: np.ndarray

    @staticmethod
    def concat(parts: list[Prisms]) -> Prisms:
        fields = Prisms.__dataclass_fields__
        return Prisms(**{f: np.concatenate([getattr(p, f) for p in parts]) for f in fields})


@dataclass
class Sweep:
    """One sweep: ``points`` float32 [n_azimuth * n_rings, 5] (x, y, z, intensity, ring) in the
    sensor frame, firing-major; ``owner`` int64 [N] (agent index or NO_HIT / GROUND / ROOF /
    STATIC); ``seen_agents`` int64 [K'] agent indices and ``unoccluded`` int64 [K'] the number
    of beams that would reach each of them without occlusion (for visibility levels)."""

    points: np.ndarray
    owner: np.ndarray
    seen_agents: np.ndarray
    unoccluded: np.ndarray


def _ground_range(spec, origin, zs, angles, tan_e, ground: Terrain, iters: int = 6,
                  coarse: int = 12):  # fmt: skip
    """Horizontal range [A, R] (inf: none within range) where downward beams first meet the
    ground.

    The beam's height above the ground is sampled at ``coarse`` ranges (denser near the
    sensor) to bracket its first crossing (a kerb or a crest may hide ground farther on), then
    bisected ``iters`` times and finished with one linear (regula falsi) step.
    """
    a = len(angles)
    t_max = spec.max_range * np.cos(np.arctan(tan_e))  # [R]
    ux, uy = np.cos(angles)[:, None], np.sin(angles)[:, None]

    def height_above(t):  # beam height above the ground at horizontal range t
        return zs + t * tan_e - ground.height(origin[0] + t * ux, origin[1] + t * uy)

    frac = (np.arange(coarse + 1) / coarse) ** 2
    samples = np.stack([height_above(np.broadcast_to(f * t_max, (a, len(tan_e))))
                        for f in frac])  # fmt: skip
    below = samples[1:] <= 0  # [coarse, A, R]
    reach = below.any(axis=0)
    first = np.argmax(below, axis=0)  # bracket [frac[first], frac[first + 1]] x t_max
    lo = frac[first] * t_max
    hi = frac[first + 1] * t_max
    f_lo = np.take_along_axis(samples, first[None], axis=0)[0]
    f_hi = np.take_along_axis(samples, first[None] + 1, axis=0)[0]
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        f_mid = height_above(mid)
        up = f_mid > 0
        lo, f_lo = np.where(up, mid, lo), np.where(up, f_mid, f_lo)
        hi, f_hi = np.where(up, hi, mid), np.where(up, f_hi, f_mid)
    t = lo + (hi - lo) * f_lo / np.maximum(f_lo - f_hi, 1e-12)
    return np.where(reach, t, np.inf)


def _pairs(spec, origin, angle0, prisms: Prisms):
    """Sparse (firing, prism) pairs whose 2D ray meets the footprint: (az, k, t_in, t_out)."""
    n_az = spec.n_azimuth
    step = 2 * np.pi / n_az
    rx, ry = prisms.cx - origin[0], prisms.cy - origin[1]
    dist = np.hypot(rx, ry)
    bound = np.where(prisms.kind == CIRCLE, prisms.hx, np.hypot(prisms.hx, prisms.hy))
    near = dist - bound < spec.max_range
    idx = np.nonzero(near)[0]
    rx, ry, dist, bound = rx[idx], ry[idx], dist[idx], bound[idx]
    bearing = np.arctan2(ry, rx)
    half = np.where(dist > bound, np.arcsin(np.minimum(1.0, bound / np.maximum(dist, 1e-9))), np.pi)
    k_lo = np.ceil((bearing - half - angle0) / step).astype(np.int64)
    k_hi = np.floor((bearing + half - angle0) / step).astype(np.int64)
    count = np.clip(k_hi - k_lo + 1, 0, n_az)
    obj = np.repeat(idx, count)
    first = np.repeat(np.cumsum(count) - count, count)
    az = (np.repeat(k_lo, count) + np.arange(len(obj)) - first) % n_az
    ang = angle0 + az * step
    ux, uy = np.cos(ang), np.sin(ang)
    ox, oy = origin[0] - prisms.cx[obj], origin[1] - prisms.cy[obj]
    circle = prisms.kind[obj] == CIRCLE
    # Circle: |o + t u|^2 = r^2.
    b = ox * ux + oy * uy
    disc = b * b - (ox * ox + oy * oy - prisms.hx[obj] ** 2)
    sq = np.sqrt(np.maximum(disc, 0.0))
    c_in, c_out = -b - sq, np.where(disc >= 0, -b + sq, -np.inf)
    # Rectangle: slabs in the box frame.
    cy_, sy_ = np.cos(prisms.yaw[obj]), np.sin(prisms.yaw[obj])
    lox, loy = ox * cy_ + oy * sy_, -ox * sy_ + oy * cy_
    ldx, ldy = ux * cy_ + uy * sy_, -ux * sy_ + uy * cy_
    with np.errstate(divide="ignore", invalid="ignore"):
        ldx = np.where(np.abs(ldx) < 1e-12, 1e-12, ldx)
        ldy = np.where(np.abs(ldy) < 1e-12, 1e-12, ldy)
        tx1, tx2 = (-prisms.hx[obj] - lox) / ldx, (prisms.hx[obj] - lox) / ldx
        ty1, ty2 = (-prisms.hy[obj] - loy) / ldy, (prisms.hy[obj] - loy) / ldy
    r_in = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
    r_out = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    t_in = np.maximum(np.where(circle, c_in, r_in), 0.0)
    t_out = np.where(circle, c_out, r_out)
    hit = (t_out >= t_in) & (t_in < spec.max_range)
    return az[hit], obj[hit], t_in[hit], t_out[hit]


def cast_sweep(
    spec: LidarSpec,
    sensor_xyz: np.ndarray,
    sensor_yaw: float,
    prisms: Prisms,
    ground: Terrain,
    rng: np.random.Generator,
) -> Sweep:
    """Cast one sweep from a sensor at global ``sensor_xyz`` [3] with heading ``sensor_yaw``.

    The sensor frame is the global frame turned by ``sensor_yaw`` about z (no pitch or roll).
    The first firing's azimuth is random; noise and dropout come from ``rng``.
    """
    n_az, n_r = spec.n_azimuth, spec.n_rings
    elev = spec.elevations
    tan_e = np.tan(elev)
    tan_e = np.where(np.abs(tan_e) < 1e-9, 1e-9, tan_e)  # a level beam: avoid 0 / 0
    az_sensor0 = rng.uniform(-np.pi, np.pi)
    az_sensor = az_sensor0 + np.arange(n_az) * (2 * np.pi / n_az)
    angle0 = sensor_yaw + az_sensor0
    origin = np.asarray(sensor_xyz[:2], dtype=np.float64)
    zs = float(sensor_xyz[2])

    best = np.full((n_az, n_r), np.inf)
    owner = np.full((n_az, n_r), NO_HIT, dtype=np.int64)
    material = np.full((n_az, n_r), M_GROUND, dtype=np.int64)
    down = np.nonzero(elev < 0)[0]
    best[:, down] = _ground_range(spec, origin, zs, angle0 + az_sensor - az_sensor0, tan_e[down],
                                  ground)  # fmt: skip
    owner[np.isfinite(best)] = GROUND

    az, obj, t_in, t_out = _pairs(spec, origin, angle0, prisms)
    # Horizontal-range interval over which each beam is inside the prism's height span.
    zb = (prisms.zb[obj] - zs)[:, None] / tan_e
    zt = (prisms.zt[obj] - zs)[:, None] / tan_e
    z_lo = np.where(tan_e > 0, zb, zt)
    z_hi = np.where(tan_e > 0, zt, zb)
    t_hit = np.maximum(t_in[:, None], z_lo)
    t_lim = np.minimum(t_out[:, None], z_hi)
    t_lim = np.minimum(t_lim, spec.max_range * np.cos(elev))
    valid = t_hit <= t_lim
    pi, ri = np.nonzero(valid)
    cand_t = t_hit[pi, ri]
    porous = prisms.porosity[obj[pi]] > 0
    if porous.any():
        # Foliage: the beam returns somewhere inside, or goes through and on.
        depth = rng.exponential(1.0, int(porous.sum())) * prisms.porosity[obj[pi[porous]]]
        cand_t[porous] += depth
        keep = cand_t <= t_lim[pi, ri]
        pi, ri, cand_t = pi[keep], ri[keep], cand_t[keep]
    cand_ray = az[pi] * n_r + ri
    cand_obj = obj[pi]
    flat_best = best.reshape(-1)
    np.minimum.at(flat_best, cand_ray, cand_t)
    won = cand_t <= flat_best[cand_ray]
    flat_owner, flat_mat = owner.reshape(-1), material.reshape(-1)
    flat_owner[cand_ray[won]] = prisms.owner[cand_obj[won]]
    flat_mat[cand_ray[won]] = prisms.material[cand_obj[won]]

    # Beams that would reach each agent without occlusion (unique rays per agent).
    agent_cand = prisms.owner[cand_obj] >= 0
    ray_agent = np.unique(np.stack([prisms.owner[cand_obj[agent_cand]], cand_ray[agent_cand]]),
                          axis=1)  # fmt: skip
    seen_agents, unoccluded = np.unique(ray_agent[0], return_counts=True)

    # The ego roof is closer than anything else: it wins where the beam meets it.
    roof_t = spec.roof_z / tan_e  # [R], negative for upward beams
    share = np.abs(np.mod((az_sensor + np.pi / 2) / np.pi, 2.0) - 1.0)
    edge = np.interp(share, spec.roof_share, spec.roof_edge)
    roof = (tan_e < 0)[None, :] & (roof_t[None, :] < edge[:, None])
    best = np.where(roof, roof_t[None, :], best)
    owner[roof] = ROOF
    material[roof] = M_ROOF

    # Errors: dropout, range noise along the beam.
    drop = rng.random((n_az, n_r)) < spec.dropout
    hit = np.isfinite(best) & ~drop
    owner[~hit] = NO_HIT
    cos_e = np.cos(elev)[None, :]
    t = np.where(hit, best, 0.0)
    t = t + rng.normal(0.0, spec.range_noise, t.shape) * cos_e * hit
    t = np.maximum(t, 0.0)
    ca, sa = np.cos(az_sensor)[:, None], np.sin(az_sensor)[:, None]
    x, y, z = t * ca, t * sa, t * tan_e[None, :]
    # No return: nuScenes keeps the record, a few centimetres from the origin on one line.
    u = rng.uniform(0.04, 0.45, (n_az, n_r))
    x = np.where(hit, x, -0.003 * u)
    y = np.where(hit, y, -u)
    z = np.where(hit, z, -0.032 * u)
    mean = np.where(hit, MATERIAL_INTENSITY[material], 20.0)
    intensity = np.clip(np.round(rng.gamma(2.0, 0.5, (n_az, n_r)) * mean), 0, 255)
    ring = np.broadcast_to(np.arange(n_r, dtype=np.float64), (n_az, n_r))
    points = np.stack([x, y, z, intensity, ring], axis=-1).reshape(-1, 5).astype(np.float32)
    return Sweep(points, owner.reshape(-1), seen_agents, unoccluded)


def static_prisms(scene: Scene) -> Prisms:
    """The scene's unannotated structure as prisms standing on the ground."""
    st = scene.static
    g = scene.ground.height(st.cx, st.cy)
    n = len(st.cx)
    return Prisms(
        kind=st.kind, cx=st.cx, cy=st.cy, yaw=st.yaw, hx=st.hx, hy=st.hy, zb=g + st.z0,
        zt=g + st.z1, material=st.material, owner=np.full(n, STATIC, dtype=np.int64),
        porosity=st.porosity,
    )  # fmt: skip


def agent_prisms(scene: Scene, k: int) -> Prisms:
    """The agents at sweep ``k`` as the LiDAR sees them: inside their boxes by ``shrink``."""
    a = scene.agents
    x, y = a.x[:, k], a.y[:, k]
    g = scene.ground.height(x, y)
    w, length, h = a.size.T
    circle = a.shape == CIRCLE
    hx = np.where(circle, np.minimum(w, length) / 2, length / 2) - a.shrink
    return Prisms(
        kind=a.shape, cx=x, cy=y, yaw=a.yaw[:, k], hx=hx, hy=w / 2 - a.shrink, zb=g + a.lift,
        zt=g + h - a.shrink, material=a.material, owner=np.arange(len(x), dtype=np.int64),
        porosity=np.zeros(len(x)),
    )  # fmt: skip
