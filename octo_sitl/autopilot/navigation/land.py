"""AUTO.LAND (PX4 v1.15 navigator land.cpp): hold horizontally and descend at MPC_Z_VEL_MAX_DN,
at MPC_LAND_SPEED below MPC_LAND_ALT2 above home (T_DESCEND; the speed is set each step by the
commander's reference step); the land detector then idles the motors and auto-disarms. Without
a position estimate the reference step flies PX4's Descend instead (`base.fly_reference`)."""

from __future__ import annotations

from octo_sitl.autopilot.navigation.base import NavContext, NavigationMode, reference_from_estimate
from octo_sitl.autopilot.navigation.trajectory import R_P, R_PSI, T_DESCEND


class Land(NavigationMode):
    """Descend over the current reference point."""

    def on_activation(self, ctx: NavContext) -> None:
        ctx.phase = "land"
        self.descend_here(ctx)

    @staticmethod
    def descend_here(ctx: NavContext) -> None:
        r = ctx.r
        if ctx.landed or not ctx.armed:
            reference_from_estimate(ctx)
        ctx.tp[0], ctx.tp[1] = r[R_P], r[R_P + 1]
        ctx.tpsi = r[R_PSI]
        ctx.tmode = T_DESCEND
