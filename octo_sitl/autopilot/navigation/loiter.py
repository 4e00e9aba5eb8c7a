"""AUTO.LOITER, Hold (PX4 v1.15 navigator loiter.cpp): hold the braking point of the reference
(the estimate when not flying), or the point a reposition (MAV_CMD_DO_REPOSITION) gives."""

from __future__ import annotations

import math

from octo_sitl.autopilot.navigation.base import NavContext, NavigationMode, reference_from_estimate
from octo_sitl.autopilot.navigation.trajectory import (
    BRAKE,
    L_ADN,
    L_AUP,
    L_AXY,
    R_P,
    R_PSI,
    R_V,
    T_GOTO,
)


class Loiter(NavigationMode):
    """Hold position; also the manual modes' hold when their input is centred or lost."""

    def on_activation(self, ctx: NavContext) -> None:
        """Target = the braking point of the reference (the estimate when not flying)."""
        r = ctx.r
        if ctx.landed or not ctx.armed:
            reference_from_estimate(ctx)
        for i in range(3):
            v = r[R_V + i]
            a = ctx.lim[L_AXY] if i < 2 else (ctx.lim[L_ADN] if v > 0 else ctx.lim[L_AUP])
            ctx.tp[i] = r[R_P + i] + v * abs(v) / (2.0 * BRAKE * max(a, 0.1))
        ctx.tpsi = r[R_PSI]
        ctx.tmode = T_GOTO
        ctx.z_floor = math.nan

    @staticmethod
    def reposition(ctx: NavContext, ne: tuple[float, float] | None, alt: float | None,
                   yaw: float | None) -> None:
        """Hold at (north, east) m from home, `alt` m above home, heading `yaw` rad (None:
        keep each)."""
        if ne is not None:
            ctx.tp[0], ctx.tp[1] = ne
        if alt is not None:
            ctx.tp[2] = -alt
        if yaw is not None:
            ctx.tpsi = yaw
