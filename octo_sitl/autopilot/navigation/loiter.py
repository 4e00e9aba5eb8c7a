"""AUTO.LOITER, Hold (PX4 v1.15 navigator loiter.cpp): hold the braking point of the reference
(the estimate when not flying), or the point a reposition (MAV_CMD_DO_REPOSITION) gives, flown
at its ground speed (param1) or, without one, MPC_XY_CRUISE, either at most MPC_XY_VEL_MAX
(navigator_main.cpp sets the triplet's cruising_speed; FlightTaskAuto.cpp flies it)."""

from __future__ import annotations

import math

from octo_sitl.autopilot.navigation.base import (
    NavContext,
    NavigationMode,
    cruise_speed,
    reference_from_estimate,
)
from octo_sitl.autopilot.navigation.trajectory import (
    BRAKE,
    L_ADN,
    L_AUP,
    L_VXY,
    R_P,
    R_PSI,
    R_V,
    T_GOTO,
)

STOP_DELAY = 0.6  # s: PX4's accel_delay_max / jerk (0.6 MPC_JERK_AUTO / MPC_JERK_AUTO)


class Loiter(NavigationMode):
    """Hold position; also the manual modes' hold when their input is centred or lost."""

    def on_activation(self, ctx: NavContext) -> None:
        """Target = the stop point (the estimate when not flying): horizontally PX4's
        (navigator_main.cpp preproject_stop_point: the estimate plus, along its velocity v,
        math::trajectory::computeBrakingDistanceFromVelocity(v, MPC_JERK_AUTO, MPC_ACC_HOR,
        0.6 MPC_JERK_AUTO) = v^2 / (2 MPC_ACC_HOR) + 0.6 s * v); vertically the reference's
        braking point."""
        r = ctx.r
        if ctx.landed or not ctx.armed:
            reference_from_estimate(ctx)
            ctx.tp[0], ctx.tp[1] = r[R_P], r[R_P + 1]
        else:
            p, v = ctx.est.position, ctx.est.velocity
            speed = math.hypot(v[0], v[1])
            reach = speed / (2.0 * max(ctx.p.get("MPC_ACC_HOR"), 0.1)) + STOP_DELAY
            ctx.tp[0], ctx.tp[1] = p[0] + v[0] * reach, p[1] + v[1] * reach
        vz = r[R_V + 2]
        a = ctx.lim[L_ADN] if vz > 0 else ctx.lim[L_AUP]
        ctx.tp[2] = r[R_P + 2] + vz * abs(vz) / (2.0 * BRAKE * max(a, 0.1))
        ctx.tpsi = r[R_PSI]
        ctx.tmode = T_GOTO
        ctx.z_floor = math.nan
        ctx.lim[L_VXY] = ctx.p.get("MPC_XY_VEL_MAX")

    @staticmethod
    def reposition(ctx: NavContext, ne: tuple[float, float] | None, alt: float | None,
                   yaw: float | None, speed: float | None = None) -> None:
        """Hold at (north, east) m from home, `alt` m above home, heading `yaw` rad (None:
        keep each), flown at `speed` m/s horizontally (None or <= 0: MPC_XY_CRUISE), at most
        MPC_XY_VEL_MAX."""
        ctx.lim[L_VXY] = cruise_speed(ctx, speed)
        if ne is not None:
            ctx.tp[0], ctx.tp[1] = ne
        if alt is not None:
            ctx.tp[2] = -alt
        if yaw is not None:
            ctx.tpsi = yaw
