"""Terrain of a synthetic scene: rolling ground, a crowned road, kerbs, sidewalks and ramps.

The height (metres, global frame) is ``GroundField`` (long waves: slopes, crests and dips of the
whole area) plus a street profile that depends on the road coordinates ``(s, d)``
(``world.Road``): the carriageway falls from the centreline to the gutters by ``crown`` per metre
of ``|d|``; the sidewalk starts a kerb of ``kerb_height`` above the gutter at ``|d| = kerb_d``
and rises gently away from the road; at driveways and kerb ramps the kerb sinks to road level
over a few metres; in the opening of a side street the road surface goes on without kerb.

Both are rasterised once per scene on a square grid (``cell`` metres), the street profile by
mapping a finer lattice of road coordinates into it, so a height query is one bilinear lookup
(vectorised, no projection onto the curved centreline per query); outside the raster the
height keeps its edge value.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# How far from the centreline the street profile is resolved (m of |d|); beyond it, yards.
PROFILE_HALF_WIDTH = 42.0


@dataclass
class GroundField:
    """Gently varying ground height: ``z = sum_i a_i sin(k_i . (x, y) + phi_i)`` (metres)."""

    amplitude: np.ndarray  # [n] m
    wavevector: np.ndarray  # [n, 2] rad/m
    phase: np.ndarray  # [n] rad

    def height(self, x, y) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)[..., None]
        y = np.asarray(y, dtype=np.float64)[..., None]
        arg = x * self.wavevector[:, 0] + y * self.wavevector[:, 1] + self.phase
        return np.sum(self.amplitude * np.sin(arg), axis=-1)


def make_ground(rng: np.random.Generator, max_slope: float = 0.04) -> GroundField:
    """Two long waves (100-300 m: hills) and a short one (40-100 m: dips and crests), each of
    slope ``0.25 * max_slope`` to ``max_slope``."""
    n = 3
    lam = np.concatenate([rng.uniform(100.0, 300.0, 2), rng.uniform(40.0, 100.0, 1)])
    direction = rng.uniform(0.0, 2 * np.pi, n)
    k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(direction), np.sin(direction)], 1)
    amp = rng.uniform(0.25 * max_slope, max_slope, n) * lam / (2 * np.pi)
    return GroundField(amp, k, rng.uniform(0.0, 2 * np.pi, n))


@dataclass(frozen=True)
class StreetProfile:
    """Cross-section of the street (metres): see the module docstring."""

    crown: float = 0.02  # fall of the carriageway per metre of |d|
    kerb_d: float = 9.8  # |d| of the kerb face
    kerb_height: float = 0.15
    sidewalk_rise: float = 0.015  # rise of the sidewalk per metre away from the kerb
    sidewalk_end: float = 13.8  # |d| where the sidewalk (and its rise) ends
    ramp_length: float = 3.0  # m along s where a driveway has sunk the kerb fully
    ramp_transition: float = 1.5  # m along s of each sloping side of a driveway
    yard_rise: float = 0.4  # verges and yards behind the sidewalk: this much above it
    yard_start: float = 15.0  # |d| where the rise to the yards begins (over yard_ramp m)
    yard_ramp: float = 3.0

    def height(self, s, d, ramps: np.ndarray, openings: list[tuple[float, int, float]]):
        """Profile height [same shape as s, d] at road coordinates.

        ``ramps`` [R, 2]: (s centre, side +1 / -1) of driveways and kerb ramps;
        ``openings``: (s centre, side (0 = both), half width) of side-street openings.
        """
        a = np.abs(d)
        side = np.where(d >= 0, 1, -1)
        gutter = -self.crown * self.kerb_d
        road = -self.crown * np.minimum(a, self.kerb_d)
        kerb = np.ones_like(a)
        for s_c, r_side in ramps:
            dist = np.abs(s - s_c) - self.ramp_length / 2
            sunk = np.clip(1.0 - dist / self.ramp_transition, 0.0, 1.0)
            kerb = np.where(side == r_side, np.minimum(kerb, 1.0 - sunk), kerb)
        walk = gutter + self.kerb_height * kerb
        walk = walk + self.sidewalk_rise * np.clip(a - self.kerb_d, 0.0, self.sidewalk_end)
        walk = walk + self.yard_rise * np.clip((a - self.yard_start) / self.yard_ramp, 0.0, 1.0)
        out = np.where(a < self.kerb_d, road, walk)
        for s_c, o_side, half in openings:
            inside = (np.abs(s - s_c) < half) & (a >= self.kerb_d)
            if o_side != 0:
                inside &= side == o_side
            out = np.where(inside, gutter, out)
        return out


@dataclass
class Terrain:
    """Ground height of a scene, rasterised: ``heights`` float32 [nx, ny] (m) on cells of
    ``cell`` metres whose first centre is at (``x0``, ``y0``), interpolated bilinearly.

    ``street`` and ``ramps`` [R, 2] (s, side) are what the street part was drawn from.
    """

    x0: float
    y0: float
    cell: float
    heights: np.ndarray
    street: StreetProfile = field(default_factory=StreetProfile)
    ramps: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def height(self, x, y) -> np.ndarray:
        """Ground height (m) at global (x, y), any matching shapes."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        nx, ny = self.heights.shape
        u = np.clip((x - self.x0) * (1.0 / self.cell), 0.0, nx - 1.0001)
        v = np.clip((y - self.y0) * (1.0 / self.cell), 0.0, ny - 1.0001)
        i, j = u.astype(np.int32), v.astype(np.int32)
        fu, fv = u - i, v - j
        flat = self.heights.reshape(-1)
        k = i * ny + j
        top = flat[k] + (flat[k + 1] - flat[k]) * fv
        k += ny
        bottom = flat[k] + (flat[k + 1] - flat[k]) * fv
        return top + (bottom - top) * fu


def make_terrain(
    rng: np.random.Generator,
    road,
    intersection_width: float,
    kerb_d: float,
    sidewalk_end: float,
    max_slope: float = 0.04,
    cell: float = 0.25,
) -> Terrain:
    """Random ground waves and street profile for ``road`` (a ``world.Road``), rasterised.

    Crown 1.5-3 %, kerbs 0.10-0.20 m, a driveway or kerb ramp every 20-80 m on each side,
    verges and yards 0.1-1.2 m above the sidewalk.
    """
    base = make_ground(rng, max_slope)
    street = StreetProfile(
        crown=float(rng.uniform(0.015, 0.03)),
        kerb_d=kerb_d,
        kerb_height=float(rng.uniform(0.10, 0.20)),
        sidewalk_end=sidewalk_end,
        yard_rise=float(rng.uniform(0.1, 1.2)),
        yard_start=sidewalk_end + 1.2,
    )
    ramps = []
    for side in (-1, 1):
        s = road.s[0] + rng.uniform(0.0, 40.0)
        while s < road.s[-1]:
            ramps.append((s, side))
            s += rng.uniform(20.0, 80.0)
    ramps = np.array(ramps, dtype=np.float64).reshape(-1, 2)
    openings = [(s, side, intersection_width / 2) for s, side in road.intersections]

    # A lattice of road coordinates finer than the raster (so every cell near the road is hit
    # on the outside of a curve too), mapped to xy and written into the cells it falls in.
    step = cell * 0.5
    s_lat = np.arange(road.s[0], road.s[-1] + step, step)
    d_lat = np.arange(-PROFILE_HALF_WIDTH, PROFILE_HALF_WIDTH + step, step)
    x_c, y_c = road.x, road.y
    margin = PROFILE_HALF_WIDTH + 2 * cell
    x0, y0 = float(x_c.min() - margin), float(y_c.min() - margin)
    nx = int(np.ceil((x_c.max() + margin - x0) / cell)) + 1
    ny = int(np.ceil((y_c.max() + margin - y0) / cell)) + 1
    yard = street.height(np.zeros(1), np.full(1, PROFILE_HALF_WIDTH), ramps[:0], [])[0]
    profile = np.full((nx, ny), yard, dtype=np.float32)
    # Rows of the lattice in chunks of s: [n_s, n_d] at a time keeps memory small.
    chunk = max(1, 400_000 // len(d_lat))
    for k in range(0, len(s_lat), chunk):
        s = np.repeat(s_lat[k : k + chunk], len(d_lat))
        d = np.tile(d_lat, len(s_lat[k : k + chunk]))
        x, y, heading = road.pose(s, d)
        i = np.round((x - x0) / cell).astype(np.int64)
        j = np.round((y - y0) / cell).astype(np.int64)
        ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        i, j, s, d, heading = i[ok], j[ok], s[ok], d[ok], heading[ok]
        # Road coordinates of the cell centre itself: the lattice point's plus the offset in
        # the local road frame (exact on straight stretches, second order on curves).
        dx, dy = x0 + i * cell - x[ok], y0 + j * cell - y[ok]
        c, sn = np.cos(heading), np.sin(heading)
        s, d = s + dx * c + dy * sn, d - dx * sn + dy * c
        # Only the ramps near this chunk can touch it.
        local = ramps[np.abs(ramps[:, 0] - s_lat[k]) < chunk * step + 10.0]
        profile[i, j] = street.height(s, d, local, openings)
    gx = x0 + cell * np.arange(nx)
    for r in range(nx):  # row by row: the base waves over the whole raster at once are large
        profile[r] += base.height(np.full(ny, gx[r]), y0 + cell * np.arange(ny))
    return Terrain(x0, y0, cell, profile, street, ramps)
