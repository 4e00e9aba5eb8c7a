"""AUTO.RTL as PX4 v1.15 (navigator rtl.cpp; the destination and cone in `autopilot.rtl`): to
the closest of home and the rally points, climbing to the return altitude (RTL_RETURN_ALT,
lowered by the RTL_CONE_ANG cone within RTL_MIN_DIST, never below the current altitude), then
down to RTL_DESCEND_ALT above it, then land. Phases: climb, return, descend, land, landed."""

from __future__ import annotations

import math
from typing import Protocol

from octo_sitl.autopilot import rtl
from octo_sitl.autopilot.navigation.base import (
    NavContext,
    NavigationMode,
    at,
    cruise_speed,
    reference_from_estimate,
)
from octo_sitl.autopilot.navigation.trajectory import L_VXY, R_P, R_V, T_DESCEND, T_GOTO


class RtlContext(NavContext, Protocol):
    rally_points: list[tuple[float, float, float]]  # NED from home, m
    rtl_target: tuple[float, float, float]  # the destination of the RTL in progress
    rtl_alt: float
    rtl_descend_alt: float
    rtl_min_dist: float
    rtl_cone: float


class Rtl(NavigationMode):
    """Return to the closest safe point and land there."""

    def on_activation(self, ctx: RtlContext) -> None:  # type: ignore[override]
        """Choose the destination and climb (never descend) to the return altitude."""
        ctx.phase = "climb"
        ctx.lim[L_VXY] = cruise_speed(ctx)
        r = ctx.r
        if ctx.landed or not ctx.armed:
            reference_from_estimate(ctx)
        p = ctx.est.position
        dest = ctx.rtl_target = rtl.destination(p, ctx.rally_points)
        alt = rtl.return_altitude(math.hypot(p[0] - dest[0], p[1] - dest[1]), dest[2] - p[2],
                                  ctx.rtl_alt, ctx.acc_rad, ctx.rtl_min_dist, ctx.rtl_cone)
        ctx.tp[0], ctx.tp[1] = r[R_P], r[R_P + 1]
        ctx.tp[2] = min(p[2], dest[2] - alt)
        ctx.tmode = T_GOTO
        ctx.z_floor = math.nan

    def step(self, ctx: RtlContext, dt: float) -> bool:  # type: ignore[override]
        """Climb -> return -> descend -> land; True once landed."""
        if ctx.phase == "climb":
            if ctx.r[R_P + 2] <= ctx.tp[2] + 0.05 and at(ctx, ctx.tp, 1e9, ctx.alt_rad):
                ctx.phase = "return"
                ctx.tp[0], ctx.tp[1] = ctx.rtl_target[0], ctx.rtl_target[1]
        elif ctx.phase == "return":
            if at(ctx, ctx.tp, ctx.acc_rad, ctx.alt_rad) and \
                    math.hypot(ctx.r[R_V], ctx.r[R_V + 1]) < 0.2:
                descend_z = ctx.rtl_target[2] - ctx.rtl_descend_alt
                if ctx.tp[2] < descend_z - ctx.alt_rad:  # above RTL_DESCEND_ALT: go down
                    ctx.phase = "descend"
                    ctx.tp[2] = descend_z
                else:
                    ctx.phase = "land"
                    ctx.tmode = T_DESCEND
        elif ctx.phase == "descend":
            if at(ctx, ctx.tp, ctx.acc_rad, ctx.alt_rad):
                ctx.phase = "land"
                ctx.tmode = T_DESCEND
        return ctx.landed and ctx.phase == "landed"
