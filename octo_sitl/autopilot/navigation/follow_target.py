"""FOLLOW_TARGET (follow-me) for a multicopter as PX4 v1.15 flies it: commander mode
NAVIGATION_STATE_AUTO_FOLLOW_TARGET (HEARTBEAT custom mode AUTO main 4, sub-mode 8), flown by
the flight task src/modules/flight_mode_manager/tasks/AutoFollowTarget/
FlightTaskAutoFollowTarget.cpp from the target estimate of follow_target_estimator/
TargetEstimator.cpp, which fuses the FOLLOW_TARGET messages (mavlink_receiver.cpp
handle_message_follow_target -> uORB follow_target).

- `TargetEstimator`: the target's position and velocity (local NED from home, m, m/s), each
  FOLLOW_TARGET fix blended into the prediction with weight 1 - FLW_TGT_RS (lower
  responsiveness value: faster; a simplification of PX4's gains); stale (no valid fix for
  GNSS_MESSAGE_STALE_TIMEOUT_MS 3 s, sim time) -> no estimate.
- `FollowTarget`: the vehicle keeps FLW_TGT_DST m from the target at the orbit angle
  target course + FLW_TGT_FA (0 in front, clockwise; the course is frozen below 1 m/s target
  speed), the orbit angle turning at most FLW_TGT_MAX_VEL / FLW_TGT_DST rad/s; height
  FLW_TGT_HT above home (FLW_TGT_ALT_M 0, and 1: the ground here is flat at home) or above the
  target (2: 3D tracking); horizontal following only within ALT_ACCEPTANCE_THRESHOLD 3 m of
  that height (else climb/descend in place first); position setpoint plus the target's
  velocity as feedforward (velocity-limited by MPC_XY_VEL_MAX); yaw toward the target when it
  is more than 1 m away; never below 1 m above the ground (PX4's emergency ascent; a
  3D-tracked target lower than FLW_TGT_HT, as MAVSDK's follow_me example asks). No estimate
  (never one, or lost): PX4 holds the position where the vehicle is and stays in the mode (no
  failsafe).
Local NED from home (m), yaw rad."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.autopilot.navigation.base import NavContext, NavigationMode
from octo_sitl.autopilot.navigation.trajectory import R_PSI, T_GOTO, T_TRACK

STALE_US = 3_000_000  # TargetEstimator GNSS_MESSAGE_STALE_TIMEOUT_MS
ALT_ACCEPTANCE = 3.0  # m, ALT_ACCEPTANCE_THRESHOLD
YAW_MIN_DISTANCE = 1.0  # m, MINIMUM_DISTANCE_TO_TARGET_FOR_YAW_CONTROL
SAFETY_HEIGHT = 1.0  # m above the ground, MINIMUM_SAFETY_ALTITUDE
COURSE_MIN_SPEED = 1.0  # m/s, TARGET_VELOCITY_DEADZONE_FOR_ORIENTATION_TRACKING
ALT_2D, ALT_2D_TERRAIN, ALT_3D = 0, 1, 2  # FLW_TGT_ALT_M


@dataclass(frozen=True)
class TargetFix:
    """One FOLLOW_TARGET sample in the local frame: position NED m from home, velocity NED
    m/s (None: not given), its arrival in sim time us."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float] | None
    time_us: int


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class TargetEstimator:
    """Position and velocity of the followed target from its fixes (constant velocity
    prediction between them)."""

    def __init__(self) -> None:
        self.pos: np.ndarray | None = None  # NED m at `time_us`
        self.vel = np.zeros(3)  # NED m/s
        self.time_us = 0
        self.last_fix_us = -(10**15)

    def fuse(self, fix: TargetFix, responsiveness: float) -> None:
        """Blend a fix into the estimate (first fix, or one after a loss: taken as is)."""
        meas = np.array(fix.position, dtype=float)
        vel = None if fix.velocity is None else np.array(fix.velocity, dtype=float)
        if self.pos is None or fix.time_us - self.last_fix_us > STALE_US:
            self.pos, self.vel = meas, (np.zeros(3) if vel is None else vel)
        else:
            k = 1.0 - min(max(responsiveness, 0.0), 1.0)
            pred = self.pos + self.vel * (fix.time_us - self.time_us) * 1e-6
            self.pos = pred + k * (meas - pred)
            if vel is not None:
                self.vel = self.vel + k * (vel - self.vel)
        self.time_us = self.last_fix_us = fix.time_us

    def estimate(self, now_us: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(position NED m, velocity NED m/s) predicted to now; None: none or stale."""
        if self.pos is None or now_us - self.last_fix_us > STALE_US:
            return None
        return self.pos + self.vel * (now_us - self.time_us) * 1e-6, self.vel.copy()


class FollowTarget(NavigationMode):
    """Follow the target estimate at a distance, angle and height; hold without one."""

    def __init__(self) -> None:
        self.target = TargetEstimator()
        self.course = 0.0  # rad, the target's course (frozen at low speed)
        self.orbit_angle: float | None = None  # rad, bearing target -> vehicle being flown
        self.hold: tuple[float, float] | None = None  # NE m held without horizontal control

    def on_activation(self, ctx: NavContext) -> None:
        """Start at the current position (PX4 activate: position setpoint = position)."""
        p = ctx.est.position
        ctx.tmode = T_GOTO
        ctx.tp[:] = p
        ctx.tv[:] = 0.0
        ctx.tpsi = ctx.r[R_PSI]
        self.orbit_angle = None
        self.hold = None

    def fix(self, ctx: NavContext, fix: TargetFix) -> None:
        """A FOLLOW_TARGET fix (any mode: PX4's estimator runs while the task exists)."""
        self.target.fuse(fix, ctx.p.get("FLW_TGT_RS"))

    def _hold_here(self, ctx: NavContext) -> None:
        if self.hold is None:
            p = ctx.est.position
            self.hold = (float(p[0]), float(p[1]))
        ctx.tmode = T_GOTO
        ctx.tp[0], ctx.tp[1] = self.hold
        ctx.tv[:] = 0.0

    def step(self, ctx: NavContext, dt: float) -> bool:
        """Follow (or hold); never done (the user leaves the mode)."""
        g = ctx.p.get
        est = self.target.estimate(ctx.now_us)
        if est is None:
            self._hold_here(ctx)  # PX4: xy setpoint NaN, velocity 0 -> brake and hold
            return False
        tpos, tvel = est
        dist = max(g("FLW_TGT_DST"), 1.0)
        if math.hypot(tvel[0], tvel[1]) >= COURSE_MIN_SPEED:
            self.course = math.atan2(tvel[1], tvel[0])
        want = _wrap(self.course + math.radians(g("FLW_TGT_FA")))
        p = ctx.est.position
        if self.orbit_angle is None:
            self.orbit_angle = math.atan2(p[1] - tpos[1], p[0] - tpos[0])
        err = _wrap(want - self.orbit_angle)
        step = g("FLW_TGT_MAX_VEL") / dist * dt
        self.orbit_angle = want if abs(err) < step else \
            _wrap(self.orbit_angle + math.copysign(step, err))
        height = g("FLW_TGT_HT")
        track_3d = int(g("FLW_TGT_ALT_M")) == ALT_3D
        z = tpos[2] - height if track_3d else -height
        if abs(z - p[2]) < ALT_ACCEPTANCE:
            self.hold = None
            ctx.tp[0] = tpos[0] + dist * math.cos(self.orbit_angle)
            ctx.tp[1] = tpos[1] + dist * math.sin(self.orbit_angle)
        else:
            self._hold_here(ctx)  # reach the height first
        # the emergency ascent below SAFETY_HEIGHT, as PX4 v1.15.4 flies it (measured, MAVSDK's
        # follow_me example: 0.7-1.0 m above the ground, still following horizontally)
        ctx.tp[2] = min(z, ctx.ground_z - SAFETY_HEIGHT)
        if self.hold is None:
            # PX4's position controller on the setpoint and the target's velocity as
            # feedforward (PositionControl::_positionControl: P error + feedforward, the
            # position part first within MPC_XY_VEL_MAX), as offboard position + velocity
            ctx.tmode = T_TRACK
            ctx.tv[0], ctx.tv[1] = tvel[0], tvel[1]
            ctx.tv[2] = tvel[2] if track_3d else 0.0
        dn, de = tpos[0] - p[0], tpos[1] - p[1]
        if math.hypot(dn, de) > YAW_MIN_DISTANCE:
            ctx.tpsi = math.atan2(de, dn)
        return False
