"""Optical flow: a downward camera's integrated image motion (docs/positioning.md).

A camera at the centre of gravity looks along the body's down axis (PX4's SENS_FLOW_ROT 0).
Over each integration interval T (1 / `rate_hz`) it reports, as PX4's sensor_optical_flow
takes HIL_OPTICAL_FLOW (src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp,
handle_message_optical_flow: pixel_flow = integrated_x, y; delta_angle = integrated_*gyro):

    integrated_x = int (p - v_y / d) dt,   integrated_y = int (q + v_x / d) dt   (rad)
    integrated_xgyro, _ygyro, _zgyro = int (p, q, r) dt                         (rad)

with (p, q, r) the body rates, (v_x, v_y) the body-frame velocity and d the distance along
the camera's ray to the first surface of the world (physics/rangefinder.py's rays: floor,
ceiling, walls, pipe shell), taken at the end of the interval. The sign convention is the
sensor's (MAVLink: a right-handed rotation about X gives positive flow, a motion along +Y
negative; +X positive); EKF2 reverses both flow and gyro (EKF2.cpp, UpdateFlowSample), so
its compensated flow is (v_y / d, -v_x / d). Flow noise: `noise_rad_s` (rate, 1 sigma).

Quality (0-255), the documented rule (the worlds carry no texture, so the geometry decides):
  - 0 when the ray meets no surface within [min_m, max_m] (nothing in focus);
  - 0 when it meets the surface at more than `max_incidence_deg` from its normal (a grazing
    view: no resolvable texture); between 0 and that angle the quality falls linearly from
    255 to 0 over the last 30 deg;
  - times 1 - |compensated flow rate| / `max_rate_rad_s` (motion blur; 0 above it).
A quality-0 sample still carries its integrals (PX4 discards it on EKF2_OF_QMIN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.physics.rangefinder import ray_distance
from octo_sitl.physics.sensors import Truth


@dataclass(frozen=True)
class FlowConfig:
    """The flow camera's rate, range, limits and noise (SI)."""

    rate_hz: float = 50.0
    min_m: float = 0.08
    max_m: float = 10.0
    max_incidence_deg: float = 70.0
    max_rate_rad_s: float = 8.0
    noise_rad_s: float = 0.02


@dataclass(frozen=True, slots=True)
class FlowSample:
    """One integration interval ending at `time_usec`: flow and gyro integrals (rad, sensor
    convention), the distance along the ray (m, -1: unknown) and the quality (0-255)."""

    time_usec: int
    integration_us: int
    flow: tuple[float, float]
    gyro: tuple[float, float, float]
    distance: float
    quality: int


def _rotation(q: tuple[float, float, float, float]) -> tuple[tuple[float, ...], ...]:
    qw, qx, qy, qz = q
    return ((1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
            (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
            (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)))


def _body_to_ned(rot, b) -> tuple[float, float, float]:
    return (rot[0][0] * b[0] + rot[0][1] * b[1] + rot[0][2] * b[2],
            rot[1][0] * b[0] + rot[1][1] * b[1] + rot[1][2] * b[2],
            rot[2][0] * b[0] + rot[2][1] * b[1] + rot[2][2] * b[2])


def incidence(world, origin, rot, d: float) -> float:
    """Angle (rad) between the camera's ray and the normal of the surface it meets at `d` m:
    the normal from two neighbouring rays (0.02 rad off about the body x and y axes)."""
    e = 0.02
    hits = []
    for b in ((0.0, 0.0, 1.0), (0.0, -math.sin(e), math.cos(e)), (math.sin(e), 0.0, math.cos(e))):
        u = _body_to_ned(rot, b)
        t = d if not hits else ray_distance(world, origin, u)
        if not math.isfinite(t):
            return math.pi / 2.0
        hits.append(np.array(origin) + t * np.array(u))
    n = np.cross(hits[1] - hits[0], hits[2] - hits[0])
    norm = float(np.linalg.norm(n))
    if norm < 1e-12:
        return math.pi / 2.0
    ray = np.array(_body_to_ned(rot, (0.0, 0.0, 1.0)))
    return math.acos(min(1.0, abs(float(n @ ray)) / norm))


class OpticalFlowSensor:
    """The flow camera, stepped once per lockstep step (`step_s`): returns a FlowSample at
    the end of each integration interval, else None."""

    def __init__(self, world, config: FlowConfig | None = None, *, step: float,
                 noise: bool = True, seed: int = 0) -> None:
        self.world = world
        self.config = config or FlowConfig()
        self.step_s = step
        self.noise = noise
        self.seed = seed
        self._period_us = 1e6 / self.config.rate_hz
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng([self.seed, 0x666C6F77])  # "flow"
        self._start_us: int | None = None
        self._next_us = 0.0
        self._acc = [0.0] * 5  # p dt, q dt, r dt, v_y dt, v_x dt (body)
        self.samples = 0

    def step(self, time_usec: int, truth: Truth) -> FlowSample | None:
        if self._start_us is None:
            self._start_us = time_usec
            self._next_us = time_usec + self._period_us
            return None
        dt = self.step_s
        rot = _rotation(truth.quaternion)
        vn, ve, vd = truth.velocity
        vxb = rot[0][0] * vn + rot[1][0] * ve + rot[2][0] * vd
        vyb = rot[0][1] * vn + rot[1][1] * ve + rot[2][1] * vd
        p, q, r = truth.body_rates
        a = self._acc
        a[0] += p * dt
        a[1] += q * dt
        a[2] += r * dt
        a[3] += vyb * dt
        a[4] += vxb * dt
        if time_usec < self._next_us:
            return None
        while self._next_us <= time_usec:
            self._next_us += self._period_us
        return self._sample(time_usec, truth, rot)

    def _sample(self, time_usec: int, truth: Truth, rot) -> FlowSample:
        c = self.config
        span_us = time_usec - self._start_us
        span = span_us * 1e-6
        self._start_us = time_usec
        a, self._acc = self._acc, [0.0] * 5
        ray = _body_to_ned(rot, (0.0, 0.0, 1.0))
        d = ray_distance(self.world, truth.position, ray)
        in_range = c.min_m <= d <= c.max_m
        dd = d if in_range else c.max_m
        fx = a[0] - a[3] / dd
        fy = a[1] + a[4] / dd
        if self.noise and span > 0.0:
            n = self._rng.standard_normal(2)
            fx += c.noise_rad_s * span * float(n[0])
            fy += c.noise_rad_s * span * float(n[1])
        quality = 0
        if in_range and span > 0.0:
            inc = math.degrees(incidence(self.world, truth.position, rot, d))
            q_inc = min(1.0, max(0.0, (c.max_incidence_deg - inc) / 30.0))
            rate = math.hypot(fx - a[0], fy - a[1]) / span
            q_rate = max(0.0, 1.0 - rate / c.max_rate_rad_s)
            quality = int(round(255.0 * q_inc * q_rate))
        self.samples += 1
        return FlowSample(time_usec, span_us, (fx, fy), (a[0], a[1], a[2]),
                          d if in_range else -1.0, quality)
