"""OFFBOARD position/velocity setpoints as PX4 v1.15 flies them (mc_pos_control
PositionControl.cpp): position only -> smoothed toward it like an auto target; velocity only ->
the reference velocity follows it (acceleration limited); position and velocity -> PX4's
position loop (MPC_XY_P / MPC_Z_P) with the velocity as feedforward, limited to
MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_* (`trajectory.traj_step`, T_TRACK). A yaw angle is the yaw
setpoint; a yaw rate without one turns the yaw reference at that rate (PX4 holds the current
yaw and feeds the rate forward), limited to MC_YAWRATE_MAX. Attitude and actuator setpoints
bypass the references (the commander hands them to the attitude layer); the setpoint-loss
failsafe is the commander's."""

from __future__ import annotations

import math
from typing import Protocol

from octo_sitl.autopilot.flight_control import FlightControl, quaternion_to_euler
from octo_sitl.autopilot.interface import (
    ActuatorSetpoint,
    AttitudeSetpoint,
    OffboardSetpoint,
    PositionSetpoint,
)
from octo_sitl.autopilot.navigation.base import NavContext, NavigationMode
from octo_sitl.autopilot.navigation.trajectory import R_PSI, T_GOTO, T_TRACK, T_VELOCITY


class OffboardContext(NavContext, Protocol):
    offboard_sp: OffboardSetpoint | None
    yawrate_max: float  # rad/s
    _yaw_rate_sp: float | None  # rad/s, the yaw rate being flown (None: none)


class Offboard(NavigationMode):
    """Follow the latest position/velocity setpoint."""

    def step(self, ctx: OffboardContext, dt: float) -> bool:  # type: ignore[override]
        sp = ctx.offboard_sp
        ctx._yaw_rate_sp = None
        if not isinstance(sp, PositionSetpoint):
            return False
        if sp.yaw is not None:
            ctx.tpsi = sp.yaw
        elif sp.yaw_rate is not None:
            lim = ctx.yawrate_max
            rate = max(-lim, min(lim, sp.yaw_rate))
            ctx._yaw_rate_sp = rate
            psi = ctx.r[R_PSI] + rate * dt
            ctx.tpsi = math.pi - (math.pi - psi) % (2.0 * math.pi)
        if sp.position is not None and sp.velocity is not None:
            ctx.tmode = T_TRACK
            ctx.tp[:] = sp.position
            ctx.tv[:] = sp.velocity
            if sp.yaw is not None:
                ctx.r[R_PSI] = sp.yaw
        elif sp.position is not None:
            ctx.tmode = T_GOTO
            ctx.tp[:] = sp.position
        elif sp.velocity is not None:
            ctx.tmode = T_VELOCITY
            ctx.tv[:] = sp.velocity
        # on the ground, never push the reference into it
        ctx.z_floor = ctx.ground_z + 0.05 if ctx.landed else math.nan
        return False


def clean_setpoint(sp: OffboardSetpoint, fc: FlightControl
                   ) -> tuple[OffboardSetpoint | None, tuple | None]:
    """The setpoint with its non-finite components dropped (None: nothing usable left) and,
    for an attitude setpoint, what the attitude layer flies: (euler rad | None, body rates
    rad/s | None, thrust N)."""
    if isinstance(sp, PositionSetpoint):
        pos = sp.position if sp.position and all(map(math.isfinite, sp.position)) else None
        vel = sp.velocity if sp.velocity and all(map(math.isfinite, sp.velocity)) else None
        yaw = sp.yaw if sp.yaw is not None and math.isfinite(sp.yaw) else None
        rate = (sp.yaw_rate if sp.yaw_rate is not None and math.isfinite(sp.yaw_rate)
                else None)
        if pos is None and vel is None and yaw is None and rate is None:
            return None, None
        sp = PositionSetpoint(sp.time_usec, pos, vel, yaw, rate)
    elif isinstance(sp, AttitudeSetpoint):
        euler = None
        if sp.quaternion is not None:
            try:
                euler = quaternion_to_euler(sp.quaternion)
            except ValueError:
                euler = None
        rates = (sp.body_rates if sp.body_rates is not None
                 and all(map(math.isfinite, sp.body_rates)) else None)
        if euler is None and rates is None:
            return None, None
        return sp, (euler, rates, fc.thrust_from_normalised(sp.thrust))
    elif not isinstance(sp, ActuatorSetpoint):
        return None, None
    return sp, None
