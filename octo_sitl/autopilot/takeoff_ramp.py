"""Spool-up and take-off ramp, as PX4 v1.15's position controller takes off
(src/modules/mc_pos_control/Takeoff/Takeoff.cpp, TakeoffHandling): after arming the motors
spool up for COM_SPOOLUP_TIME s, and only then may a take-off start; it starts with the
climb-rate limit at -g / MPC_Z_VEL_P_ACC (pressing the vehicle down) and ramps it linearly to
MPC_TKO_SPEED over MPC_TKO_RAMP_T s, so the vehicle lifts off once the limit turns upward
(measured on PX4 v1.15.4 with our plant and tools/liftoff_timing.py: lift-off 2.4 s after the
arm). Until then the motors idle; in the air the limit keeps ramping until the ramp ends.
In OFFBOARD the ramp ends at MPC_Z_VEL_MAX_UP instead (MulticopterPositionControl.cpp
overrides the vehicle constraints' speed_up with it when offboard control is enabled)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from octo_sitl.autopilot.interface import FlightMode

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander

G = 9.80665  # m/s^2


def spooled_up(c: Commander) -> bool:
    """COM_SPOOLUP_TIME s have passed since the arm (sim time)."""
    return (c.now_us - c.armed_since_us) * 1e-6 >= c.spoolup_time


def climb_limit(c: Commander) -> float | None:
    """The take-off's climb-rate limit now, m/s (inf: no ramp running); None: stay on the
    ground idle (spooling up, or the ramp still presses down). Call while the mode wants to
    fly the reference; `reset` when it does not."""
    if c.landed and c.ramp_start_us is None:
        if not spooled_up(c):
            return None
        c.ramp_start_us = c.now_us
    if c.ramp_start_us is None:
        return math.inf
    progress = (c.now_us - c.ramp_start_us) * 1e-6 / c.tko_ramp_t
    if progress >= 1.0:
        c.ramp_start_us = None
        return math.inf
    v0 = -G / c.z_vel_p_acc
    limit = v0 + progress * (ramp_end(c) - v0)
    if limit <= 0.0 and c.landed:
        return None
    return max(limit, 0.0)


def ramp_end(c: Commander) -> float:
    """The climb-rate limit the ramp ends at, m/s: MPC_Z_VEL_MAX_UP in OFFBOARD, else
    MPC_TKO_SPEED."""
    if c.mode == FlightMode.OFFBOARD:
        return float(c.p.get("MPC_Z_VEL_MAX_UP"))
    return c.takeoff_speed


def reset(c: Commander) -> None:
    """On the ground without a take-off wanted: no ramp."""
    c.ramp_start_us = None
