"""Range finders: distances along body-fixed rays to the world's geometry (docs/positioning.md).

Four lasers (down, up, right, left in the body FRD frame) measure, at `rate_hz`, the distance
from the centre of gravity along their ray to the first surface of the world: the floor
(z = 0), the ceiling, the faces of the walls (boxes, from outside) and the inner surface of the
pipes (cylinders, from inside or outside). Gaussian noise `noise_m`; a distance outside
[min_m, max_m] (or no surface) is reported as max_m + 0.01 m with signal quality 0 (MAVLink's
"no object"). Served where the world declares `range`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.physics.sensors import Truth

# (name, body FRD direction, MAV_SENSOR_ORIENTATION): PX4's simulator_mavlink maps these to
# its downward / upward / right / left facing distance sensors (publish_distance_topic).
BEAMS = (("down", (0.0, 0.0, 1.0), 25), ("up", (0.0, 0.0, -1.0), 24),
         ("right", (0.0, 1.0, 0.0), 2), ("left", (0.0, -1.0, 0.0), 6))


@dataclass(frozen=True)
class RangeConfig:
    """The lasers' rate, range limits and noise (SI)."""

    rate_hz: float = 20.0
    min_m: float = 0.05
    max_m: float = 8.0
    noise_m: float = 0.01


@dataclass(frozen=True, slots=True)
class RangeSample:
    """One laser reading: time, sensor id (0..3), MAV_SENSOR_ORIENTATION, distance (m) or
    None (no object within range)."""

    time_usec: int
    sensor_id: int
    orientation: int
    distance: float | None
    config: RangeConfig


def ray_distance(world, origin, direction) -> float:
    """Distance (m) from `origin` along the unit `direction` (NED) to the first surface of
    `world` (physics.world.World); inf when none."""
    ox, oy, oz = origin
    dx, dy, dz = direction
    best = math.inf
    if dz > 1e-12:  # the floor z = 0 below
        best = min(best, -oz / dz if oz <= 0 else 0.0)
    if world.ceiling is not None and dz < -1e-12:
        zc = -world.ceiling
        if oz >= zc:
            best = min(best, (zc - oz) / dz)
    for w in world.walls:
        best = min(best, _ray_box(w, origin, direction))
    for p in world.pipes:
        best = min(best, _ray_pipe(p, origin, direction))
    return best


def _ray_box(w, o, d) -> float:
    c, s = math.cos(w.yaw), math.sin(w.yaw)
    rx, ry, rz = o[0] - w.centre[0], o[1] - w.centre[1], o[2] - w.centre[2]
    lo = (c * rx + s * ry, -s * rx + c * ry, rz)  # origin in the box frame
    ld = (c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2])
    t0, t1 = -math.inf, math.inf
    for k in range(3):
        h = w.size[k] / 2.0
        if abs(ld[k]) < 1e-12:
            if abs(lo[k]) > h:
                return math.inf
            continue
        a, b = (-h - lo[k]) / ld[k], (h - lo[k]) / ld[k]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    if t1 < max(t0, 0.0):
        return math.inf
    return max(t0, 0.0)


def _ray_pipe(p, o, d) -> float:
    ax = np.asarray(p.axis)
    r = np.asarray(o) - np.asarray(p.centre)
    dv = np.asarray(d)
    r_perp = r - ax * (r @ ax)
    d_perp = dv - ax * (dv @ ax)
    a = float(d_perp @ d_perp)
    if a < 1e-12:
        return math.inf
    b = 2.0 * float(r_perp @ d_perp)
    c = float(r_perp @ r_perp) - p.radius ** 2
    disc = b * b - 4 * a * c
    if disc < 0:
        return math.inf
    q = math.sqrt(disc)
    for t in sorted(((-b - q) / (2 * a), (-b + q) / (2 * a))):
        if t >= 0 and abs(float((r + t * dv) @ ax)) <= p.length / 2.0:
            return t
    return math.inf


class RangeFinders:
    """The four lasers, stepped once per lockstep step: `step` returns the readings due."""

    def __init__(self, world, config: RangeConfig | None = None, *, noise: bool = True,
                 seed: int = 0) -> None:
        self.world = world
        self.config = config or RangeConfig()
        self.noise = noise
        self.seed = seed
        self._period_us = 1e6 / self.config.rate_hz
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng([self.seed, 0x72616E6765])  # "range"
        self._next_us: float | None = None

    def step(self, time_usec: int, truth: Truth) -> list[RangeSample]:
        if self._next_us is None:
            self._next_us = float(time_usec)
        if time_usec < self._next_us:
            return []
        while self._next_us <= time_usec:
            self._next_us += self._period_us
        c = self.config
        qw, qx, qy, qz = truth.quaternion
        rot = ((1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
               (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
               (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)))
        out = []
        noise = self._rng.standard_normal(len(BEAMS)) if self.noise else np.zeros(len(BEAMS))
        for i, (_, b, orient) in enumerate(BEAMS):
            d = tuple(sum(rot[j][k] * b[k] for k in range(3)) for j in range(3))
            dist = ray_distance(self.world, truth.position, d)
            if math.isfinite(dist):
                dist += c.noise_m * float(noise[i])
            ok = c.min_m <= dist <= c.max_m
            out.append(RangeSample(time_usec, i, orient, dist if ok else None, c))
        return out
