"""AUTO.TAKEOFF (PX4 v1.15 navigator takeoff.cpp): climb at MPC_TKO_SPEED to MIS_TAKEOFF_ALT (or
the command's altitude) above home over the take-off point; done there (the commander then
holds it in AUTO.LOITER)."""

from __future__ import annotations

import math

from octo_sitl.autopilot.navigation.base import (
    NavContext,
    NavigationMode,
    at,
    reference_from_estimate,
)
from octo_sitl.autopilot.navigation.trajectory import R_P, R_PSI, T_GOTO


class Takeoff(NavigationMode):
    """Vertical climb to the take-off altitude (ctx.takeoff_altitude m, None: MIS_TAKEOFF_ALT)."""

    def on_activation(self, ctx: NavContext) -> None:
        alt = ctx.takeoff_alt if ctx.takeoff_altitude is None else ctx.takeoff_altitude
        reference_from_estimate(ctx)
        p = ctx.est.position
        ctx.tp[0], ctx.tp[1] = p[0], p[1]
        ctx.tp[2] = -alt
        ctx.tpsi = ctx.r[R_PSI]
        ctx.tmode = T_GOTO
        ctx.z_floor = math.nan
        ctx.phase = "takeoff"

    def step(self, ctx: NavContext, dt: float) -> bool:
        """True once the estimate is within 0.1 m and the reference within 0.01 m of the
        take-off altitude."""
        return ctx.phase == "takeoff" and at(ctx, ctx.tp, 1e9, 0.1) and \
            abs(ctx.r[R_P + 2] - ctx.tp[2]) < 0.01
