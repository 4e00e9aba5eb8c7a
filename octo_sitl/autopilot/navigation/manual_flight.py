"""MANUAL, STABILIZED, ALTCTL, POSCTL with fresh manual input (`autopilot.manual`; PX4 v1.15
flight tasks ManualPosition / ManualAltitude and mc_att_control's stabilized mode): the sticks
command velocities in POSCTL/ALTCTL (centred: brake to a stop, then hold there, `Loiter`, as
PX4's StickAccelerationXY brakes and locks the position once still; a hold point predicted
at centring lay metres short of where a reference still accelerating could stop: at 10 m/s
full stick it overshot by 6 m and came back), attitude and thrust in MANUAL/STABILIZED
(ctx.manual_att: euler rad, None, thrust N)."""

from __future__ import annotations

from typing import Protocol

from octo_sitl.autopilot import manual
from octo_sitl.autopilot.interface import FlightMode
from octo_sitl.autopilot.navigation.base import NavContext, NavigationMode
from octo_sitl.autopilot.navigation.loiter import Loiter
from octo_sitl.autopilot.navigation.trajectory import L_VDN, L_VUP, R_A, R_V, T_VELOCITY

STILL = 0.1  # m/s and m/s^2: the braking reference is still (the position is locked)


class ManualContext(NavContext, Protocol):
    sticks: manual.Sticks
    man: tuple[float, float, float, float]  # MPC_VEL_MANUAL m/s, yaw rate, tilt rad, deadzone
    manual_att: tuple | None


class ManualFlight(NavigationMode):
    """The velocity or attitude command of the sticks."""

    def __init__(self) -> None:
        self._hold = Loiter()

    def step(self, ctx: ManualContext, dt: float) -> bool:  # type: ignore[override]
        """True when the attitude layer flies (MANUAL/STABILIZED)."""
        s = ctx.sticks
        v_xy, yaw_rate, tilt, dz = ctx.man
        ctx.tpsi = ctx.tpsi + manual.deadzone(s.r, dz) * yaw_rate * dt
        if ctx.mode in (FlightMode.MANUAL, FlightMode.STABILIZED):
            euler = manual.attitude_command(s, ctx.tpsi, tilt)
            ctx.manual_att = (euler, None, s.z * ctx.fc.thrust_max)
            return True
        ctx.manual_att = None
        vel = manual.velocity_command(s, ctx.tpsi, v_xy, ctx.lim[L_VUP], ctx.lim[L_VDN], dz)
        if any(abs(v) > 1e-9 for v in vel):
            ctx.tmode = T_VELOCITY
            ctx.tv[:] = vel
        elif ctx.tmode == T_VELOCITY:  # sticks centred: brake, then hold where still
            ctx.tv[:] = 0.0
            r = ctx.r
            if max(abs(r[R_V + i]) for i in range(3)) < STILL and \
                    max(abs(r[R_A + i]) for i in range(3)) < STILL:
                self._hold.on_activation(ctx)
        return False
