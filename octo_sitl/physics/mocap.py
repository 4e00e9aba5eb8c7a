"""Motion capture: the vehicle's pose as an external tracker measures it (docs/positioning.md).

A motion-capture system (Vicon, OptiTrack) sees markers on the vehicle and reports its pose in
the room's frame. The model: at `rate_hz` the true position (local NED, m), attitude
(body->local quaternion) and body-frame velocity (FRD, m/s) are measured with white Gaussian
noise (`position_noise_m` per axis; `attitude_noise_deg` per body axis, as a small rotation;
`velocity_noise_m_s` per body axis) and delivered `latency_s` later, rounded up to the
lockstep step, as PX4 sees it: PX4 stamps an ODOMETRY with its clock on receipt, and the plant
sends it before the step's HIL_SENSOR, when PX4's clock still reads the previous step; so a
sample measured at t is sent with the first step at or after t + latency + one step, and PX4
stamps it t + latency (10 ms on the 4 ms grid: 12 ms, EKF2_EV_DELAY 12). Samples
measured inside a dropout window [t0, t1) (sim s) are lost: nothing is delivered for them.

The room's frame is the flight's local NED frame (origin on the floor at the start point), so
the plant reports the pose as MAV_FRAME_LOCAL_FRD with an FRD frame aligned with north (the
mocap frame of a real room is arbitrary; PX4 aligns its heading to the reported yaw).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from octo_sitl.errors import ConfigError
from octo_sitl.physics.sensors import Truth


@dataclass(frozen=True)
class MocapConfig:
    """The tracker's rate, noise, latency and dropout windows (SI; noise as 1-sigma)."""

    rate_hz: float = 100.0
    position_noise_m: float = 0.001
    attitude_noise_deg: float = 0.5
    velocity_noise_m_s: float = 0.01
    latency_s: float = 0.010
    dropouts: tuple[tuple[float, float], ...] = ()  # sim s windows [t0, t1) without samples
    estimator: str = "vision"  # ODOMETRY estimator_type: vision (EKF2 v1.15 fuses) | mocap

    def validate(self) -> None:
        """ConfigError for values out of range."""
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= 250):
            raise ConfigError(f"--mocap-rate must be in (0, 250] Hz (at most one sample per "
                              f"4 ms step), got {self.rate_hz}")
        for name, v in (("position", self.position_noise_m),
                        ("attitude", self.attitude_noise_deg),
                        ("velocity", self.velocity_noise_m_s)):
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"--mocap-noise: the {name} noise must be >= 0, got {v}")
        if not (math.isfinite(self.latency_s) and 0 <= self.latency_s <= 0.3):
            raise ConfigError(f"--mocap-latency must be in [0, 0.3] s (PX4's EKF2_EV_DELAY "
                              f"range), got {self.latency_s}")
        for t0, t1 in self.dropouts:
            if not (math.isfinite(t0) and math.isfinite(t1) and 0 <= t0 < t1):
                raise ConfigError(f"--mocap-dropout must be T0:T1 with 0 <= T0 < T1 (sim s), "
                                  f"got {t0:g}:{t1:g}")
        if self.estimator not in ("vision", "mocap"):
            raise ConfigError(f"--mocap-estimator must be vision or mocap, got "
                              f"{self.estimator!r}")

    def delivered_latency(self, step_s: float) -> float:
        """The latency as delivered on a lockstep grid of `step_s` (rounded up), s."""
        steps = math.ceil(self.latency_s / step_s - 1e-9)
        return steps * step_s


def parse_dropout(text: str) -> tuple[float, float]:
    """'T0:T1' (sim s) -> (t0, t1); ConfigError when malformed."""
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        t0, t1 = float(parts[0]), float(parts[1])
    except ValueError:
        raise ConfigError(f"--mocap-dropout must be T0:T1 in sim seconds (e.g. 20:22), got "
                          f"{text!r}") from None
    return t0, t1


@dataclass(frozen=True, slots=True)
class MocapSample:
    """One delivered pose: measured at `time_usec` (the plant's sample time); NED position,
    body->local quaternion (w, x, y, z), FRD body velocity, 1-sigma noise of each."""

    time_usec: int
    position: tuple[float, float, float]  # m, local NED
    quaternion: tuple[float, float, float, float]
    velocity_body: tuple[float, float, float]  # m/s, FRD
    position_sigma: float  # m
    attitude_sigma: float  # rad
    velocity_sigma: float  # m/s


def _quat_mul(a: tuple, b: tuple) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _small_rotation(r: tuple[float, float, float]) -> tuple[float, float, float, float]:
    angle = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if angle < 1e-12:
        return (1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2])
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), r[0] * s, r[1] * s, r[2] * s)


class MocapSensor:
    """The tracker, stepped once per lockstep step: `step(time_usec, truth)` measures when a
    sample is due and returns the sample whose delivery is due now (or None)."""

    def __init__(self, config: MocapConfig, *, step: float, noise: bool = True,
                 seed: int = 0) -> None:
        config.validate()
        self.config = config
        self.step_s = step
        self.noise = noise
        self.seed = seed
        self._period_us = 1e6 / config.rate_hz
        # the delivered latency plus the one step PX4's clock lags behind on receipt
        self._latency_us = round((config.delivered_latency(step) + step) * 1e6)
        self.reset()

    def reset(self) -> None:
        """Back to the seeded initial state."""
        self._rng = np.random.default_rng([self.seed, 0x6D6F636170])  # "mocap"
        self._next_us: float | None = None
        self._queue: deque[MocapSample] = deque()
        self.measured = 0
        self.delivered = 0
        self.dropped = 0

    def in_dropout(self, t_s: float) -> bool:
        """Whether a sample measured at sim time `t_s` is lost."""
        return any(t0 <= t_s < t1 for t0, t1 in self.config.dropouts)

    def step(self, time_usec: int, sim_t: float, truth: Truth) -> MocapSample | None:
        """Measure (when due) at `time_usec` / `sim_t` (s) and return the sample due now."""
        if self._next_us is None:
            self._next_us = float(time_usec)
        if time_usec >= self._next_us:
            while self._next_us <= time_usec:
                self._next_us += self._period_us
            self.measured += 1
            if self.in_dropout(sim_t):
                self.dropped += 1
            else:
                self._queue.append(self._measure(time_usec, truth))
        q = self._queue
        if q and q[0].time_usec + self._latency_us <= time_usec:
            out = q.popleft()
            while q and q[0].time_usec + self._latency_us <= time_usec:  # send the newest
                out = q.popleft()
            self.delivered += 1
            return out
        return None

    def _measure(self, time_usec: int, tr: Truth) -> MocapSample:
        c = self.config
        sp, sa, sv = c.position_noise_m, math.radians(c.attitude_noise_deg), c.velocity_noise_m_s
        qw, qx, qy, qz = tr.quaternion
        vn, ve, vd = tr.velocity
        # body velocity = R^T v (R: body -> NED of q)
        vb = ((1 - 2 * (qy * qy + qz * qz)) * vn + 2 * (qx * qy + qw * qz) * ve
              + 2 * (qx * qz - qw * qy) * vd,
              2 * (qx * qy - qw * qz) * vn + (1 - 2 * (qx * qx + qz * qz)) * ve
              + 2 * (qy * qz + qw * qx) * vd,
              2 * (qx * qz + qw * qy) * vn + 2 * (qy * qz - qw * qx) * ve
              + (1 - 2 * (qx * qx + qy * qy)) * vd)
        p = tr.position
        q = tr.quaternion
        if self.noise:
            n = self._rng.standard_normal(9).tolist()
            p = (p[0] + sp * n[0], p[1] + sp * n[1], p[2] + sp * n[2])
            q = _quat_mul(q, _small_rotation((sa * n[3], sa * n[4], sa * n[5])))
            norm = math.sqrt(sum(v * v for v in q))
            q = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
            vb = (vb[0] + sv * n[6], vb[1] + sv * n[7], vb[2] + sv * n[8])
        return MocapSample(time_usec, (p[0], p[1], p[2]), q, vb, sp, sa, sv)
