"""ORBIT (MAV_CMD_DO_ORBIT 34) for a multicopter as PX4 v1.15 flies it (commander switches to
NAVIGATION_STATE_ORBIT, HEARTBEAT custom mode POSCTL main 3 sub-mode ORBIT 1; the flight task
src/modules/flight_mode_manager/tasks/Orbit/FlightTaskOrbit.cpp flies it):

- param1 radius m (sign: direction, > 0 clockwise seen from above; NaN: keep), clipped to
  [1, MC_ORBIT_RAD_MAX]; param2 tangential speed m/s (NaN: keep; limited to 10 m/s and to
  the centripetal acceleration v^2 / r < 2 m/s^2 by lowering the speed); param3 yaw
  behaviour (ORBIT_YAW_BEHAVIOUR: 0 front to the centre (default), 1 initial heading,
  2 uncontrolled, 3 front tangent to the circle, 4 RC controlled (kept here)); param5/6 centre
  lat/lon deg (NaN: keep, at activation the current position); param7 altitude AMSL m (NaN:
  keep, at activation the current altitude). Activated with r = 1 m, v = 1 m/s.
- Off the circle (more than 2 m from the radius or NAV_MC_ALT_RAD from the altitude) the
  vehicle approaches the closest circle point like an auto target, facing the centre; on it,
  the reference flies the tangential velocity plus the radial correction (r - distance) 1/s
  and the centripetal acceleration v^2 / r (FlightTaskOrbit::_generate_circle_setpoints).
Local NED from home (m), yaw rad."""

from __future__ import annotations

import math
from dataclasses import dataclass

from octo_sitl.autopilot.navigation.base import NavContext, NavigationMode
from octo_sitl.autopilot.navigation.trajectory import (
    K_VEL,
    R_P,
    R_PSI,
    T_GOTO,
    T_VELOCITY,
)

RADIUS_MIN = 1.0  # m (FlightTaskOrbit _radius_min)
VELOCITY_MAX = 10.0  # m/s (_velocity_max)
ACCELERATION_MAX = 2.0  # m/s^2, centripetal (_acceleration_max)
ON_CIRCLE = 2.0  # m (_horizontal_acceptance_radius)
Z_GAIN = 1.0  # 1/s, altitude hold on the circle
YAW_TO_CENTER, YAW_INITIAL, YAW_UNCONTROLLED, YAW_TANGENT, YAW_RC = range(5)


def sanitise(radius: float, velocity: float, radius_max: float) -> tuple[float, float]:
    """Radius clipped to [RADIUS_MIN, radius_max] m, |velocity| to VELOCITY_MAX m/s and then
    to the centripetal limit sqrt(ACCELERATION_MAX r) (FlightTaskOrbit::_sanitizeParams)."""
    r = min(max(radius, RADIUS_MIN), max(radius_max, RADIUS_MIN))
    v = min(max(velocity, -VELOCITY_MAX), VELOCITY_MAX)
    if v * v >= ACCELERATION_MAX * r:
        v = math.copysign(math.sqrt(ACCELERATION_MAX * r), v)
    return r, v


@dataclass
class OrbitStatus:
    """What ORBIT_EXECUTION_STATUS reports: signed radius m (+ clockwise), centre NED m."""

    radius: float
    center: tuple[float, float, float]
    yaw_behaviour: int


class Orbit(NavigationMode):
    """Circle a centre at a radius and tangential speed."""

    def __init__(self) -> None:
        self.radius = RADIUS_MIN  # m
        self.velocity = 1.0  # m/s, + clockwise
        self.center = (0.0, 0.0, 0.0)  # NED m
        self.yaw_behaviour = YAW_TO_CENTER
        self.initial_heading = 0.0  # rad
        self.approach = True

    def on_activation(self, ctx: NavContext) -> None:
        p = ctx.est.position
        self.radius, self.velocity = sanitise(RADIUS_MIN, 1.0, ctx.p.get("MC_ORBIT_RAD_MAX"))
        self.center = (float(p[0]), float(p[1]), float(p[2]))
        self.initial_heading = ctx.r[R_PSI]
        self.yaw_behaviour = YAW_TO_CENTER
        self.approach = True

    def command(self, ctx: NavContext, radius: float, velocity: float, yaw_behaviour: float,
                center_ne: tuple[float, float] | None, down: float | None) -> None:
        """Apply DO_ORBIT's parameters (NaN / None: keep); centre (north, east) m, `down` m."""
        clockwise = self.velocity > 0
        r, v = self.radius, abs(self.velocity)
        if math.isfinite(radius):
            clockwise = radius > 0
            r = abs(radius)
        if math.isfinite(velocity):
            v = velocity
        self.radius, self.velocity = sanitise(r, v if clockwise else -v,
                                              ctx.p.get("MC_ORBIT_RAD_MAX"))
        if math.isfinite(yaw_behaviour) and int(yaw_behaviour) in range(5):
            self.yaw_behaviour = int(yaw_behaviour)
        self.initial_heading = ctx.est.euler[2]
        n, e, d = self.center
        if center_ne is not None:
            n, e = center_ne
        if down is not None:
            d = down
        self.center = (n, e, d)
        self.approach = not self._on_circle(ctx)

    def status(self) -> OrbitStatus:
        return OrbitStatus(math.copysign(self.radius, self.velocity), self.center,
                           self.yaw_behaviour)

    def _on_circle(self, ctx: NavContext) -> bool:
        p = ctx.est.position
        dist = math.hypot(p[0] - self.center[0], p[1] - self.center[1])
        return abs(dist - self.radius) < ON_CIRCLE and abs(p[2] - self.center[2]) < ctx.alt_rad

    def step(self, ctx: NavContext, dt: float) -> bool:
        """Approach or fly the circle; never done (the user leaves the mode)."""
        on = self._on_circle(ctx)
        if on:
            self.approach = False
        elif not self.approach:
            self.approach = True
        cn, ce, cd = self.center
        r, p = ctx.r, ctx.est.position
        pn, pe = p[0] - cn, p[1] - ce  # centre to the position (PX4: the estimate)
        dist = math.hypot(pn, pe)
        un, ue = (pn / dist, pe / dist) if dist > 1e-6 else (1.0, 0.0)
        if self.approach:
            ctx.tmode = T_GOTO
            ctx.tp[0] = cn + un * self.radius
            ctx.tp[1] = ce + ue * self.radius
            ctx.tp[2] = cd
            ctx.tpsi = math.atan2(-ue, -un)
            return False
        v, rad = self.velocity, self.radius
        ctx.tmode = T_VELOCITY
        ctx.tv[0] = -ue * v + un * (rad - dist) - un * v * v / rad / K_VEL
        ctx.tv[1] = un * v + ue * (rad - dist) - ue * v * v / rad / K_VEL
        ctx.tv[2] = Z_GAIN * (cd - r[R_P + 2])
        if self.yaw_behaviour == YAW_TO_CENTER:
            ctx.tpsi = math.atan2(-ue, -un)
        elif self.yaw_behaviour == YAW_INITIAL:
            ctx.tpsi = self.initial_heading
        elif self.yaw_behaviour == YAW_TANGENT:
            s = 1.0 if v >= 0 else -1.0
            ctx.tpsi = math.atan2(s * un, -s * ue)
        return False
