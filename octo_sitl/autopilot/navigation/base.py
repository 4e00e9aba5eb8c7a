"""The one interface every navigation mode has (PX4 v1.15 navigator_mode.h: on_activation,
on_active) and what a mode may read and write: `NavContext`, which the commander provides.

A mode steers the reference generator (`trajectory.traj_step`) through the target: `tp`
(position, local NED from home, m), `tv` (velocity, m/s), `tpsi` (yaw, rad), `tmode` (T_GOTO,
T_VELOCITY, T_TRACK, T_DESCEND) and `z_floor` (m, NaN: none), from the estimate `est`, the
reference state `r` and the limits `lim`; `phase` names its sub-state (takeoff, climb, return,
descend, land, landed, approach, waypoint)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from octo_sitl.autopilot.estimator import Estimator
from octo_sitl.autopilot.flight_control import FlightControl
from octo_sitl.autopilot.interface import FlightMode, MissionReached, ParamStore, StatusText
from octo_sitl.autopilot.navigation.trajectory import (
    L_ADN,
    L_AUP,
    L_AXY,
    L_JERK,
    L_KXY,
    L_KZ,
    L_VDN,
    L_VUP,
    L_VXY,
    L_YAWRATE,
    R_A,
    R_P,
    R_PSI,
    R_V,
    T_DESCEND,
    T_TRACK,
    T_VELOCITY,
    traj_step,
)

G = 9.81  # m/s^2
LAND_LEAD = 0.5  # m: the descending reference stays at most this far below the estimate

# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6


class NavContext(Protocol):
    """What a navigation mode reads and writes (the commander's state)."""

    p: ParamStore
    est: Estimator
    fc: FlightControl
    emit: Callable[[StatusText | MissionReached], None]
    r: np.ndarray  # reference state (trajectory.R_*)
    lim: np.ndarray  # reference limits (trajectory.L_*)
    tp: np.ndarray  # target position, NED m
    tv: np.ndarray  # target velocity, NED m/s
    tpsi: float  # target yaw, rad
    tmode: int
    z_floor: float
    phase: str
    mode: FlightMode
    armed: bool
    landed: bool
    now_us: int
    ground_z: float
    takeoff_altitude: float | None
    takeoff_alt: float
    acc_rad: float
    alt_rad: float


class NavigationMode:
    """A navigation mode: `on_activation` when the mode is entered (armed), `step` once per
    control step while it is active; `step` returns True when the mode's task is done."""

    def on_activation(self, ctx: NavContext) -> None:
        """Set the target for the mode's start."""

    def step(self, ctx: NavContext, dt: float) -> bool:
        """Advance the mode's sub-state by dt s; True when done."""
        return False


OVER_LIMIT = 0.5  # m/s over a speed limit from which the reference position follows the
# vehicle on that axis (`fly_reference`)


def cruise_speed(ctx: NavContext, speed: float | None = None) -> float:
    """The horizontal speed an auto leg is flown at, m/s: `speed` where given (> 0), else
    MPC_XY_CRUISE, at most MPC_XY_VEL_MAX (FlightTaskAuto.cpp: the triplet's cruising speed,
    or MPC_XY_CRUISE where it has none; navigator's missions, RTL and repositions set none
    unless a DO_CHANGE_SPEED or param1 asks)."""
    cruise = speed if speed is not None and speed > 0 else ctx.p.get("MPC_XY_CRUISE")
    return min(cruise, ctx.p.get("MPC_XY_VEL_MAX"))


def reference_from_estimate(ctx: NavContext) -> None:
    """Restart the reference at the estimate (at rest when landed)."""
    r = ctx.r
    p, v = ctx.est.position, ctx.est.velocity
    still = ctx.landed or not ctx.armed
    for i in range(3):
        r[R_P + i] = p[i]
        r[R_V + i] = 0.0 if still else v[i]
        r[R_A + i] = 0.0
    r[R_PSI] = ctx.est.euler[2]


def at(ctx: NavContext, target: np.ndarray, radius: float, alt_radius: float) -> bool:
    """The estimate is within `radius` (horizontal) and `alt_radius` of target, m."""
    p = ctx.est.position
    dn, de = target[0] - p[0], target[1] - p[1]
    return dn * dn + de * de <= radius * radius and abs(target[2] - p[2]) <= alt_radius


class ReferenceContext(NavContext, Protocol):
    acc_tilt: float  # m/s^2, horizontal acceleration at the tilt limit
    takeoff_speed: float  # m/s, MPC_TKO_SPEED
    land_speed: float  # m/s, MPC_LAND_SPEED
    land_alt2: float  # m, MPC_LAND_ALT2
    _yaw_rate_sp: float | None  # rad/s, an offboard yaw rate being flown
    climb_limit: float  # m/s, the take-off ramp's climb-rate limit (inf: none)
    xy_vel_p_acc: float  # 1/s, MPC_XY_VEL_P_ACC
    z_vel_p_acc: float  # 1/s, MPC_Z_VEL_P_ACC
    thr_min: float  # MPC_THR_MIN, normalised
    thr_max: float  # MPC_THR_MAX, normalised
    tiltmax_air: float  # deg, MPC_TILTMAX_AIR


def offboard_velocity_limits(ctx: ReferenceContext, lim: np.ndarray) -> None:
    """The reference limits under an offboard velocity setpoint, written into `lim`: PX4 v1.15
    hands it raw to its velocity loop (mavlink_receiver.cpp publishes trajectory_setpoint,
    MulticopterPositionControl.cpp feeds it to PositionControl, no flight task, no jerk or
    acceleration limit), so the reference velocity closes on it at PX4's velocity gains
    (MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC, 1/s) with no jerk limit, its acceleration bounded
    where PX4's output is: the thrust limits MPC_THR_MIN / MPC_THR_MAX about the hover thrust
    (vertically, g (1 - THR_MIN / hover) down, g (THR_MAX / hover - 1) up) and the tilt limit
    MPC_TILTMAX_AIR (horizontally g tan, at most our cascade's OCT_TILT_MAX)."""
    hover = ctx.fc.hover_thrust / ctx.fc.thrust_max  # normalised, PX4's MPC_THR_HOVER
    lim[L_KXY], lim[L_KZ] = ctx.xy_vel_p_acc, ctx.z_vel_p_acc
    lim[L_JERK] = math.inf
    lim[L_ADN] = G * max(1.0 - ctx.thr_min / hover, 0.1)
    lim[L_AUP] = G * max(ctx.thr_max / hover - 1.0, 0.1)
    lim[L_AXY] = min(G * math.tan(math.radians(min(ctx.tiltmax_air, 80.0))), ctx.acc_tilt)


def fly_reference(ctx: ReferenceContext, dt: float, offboard: bool) -> None:
    """Advance the reference by dt s toward the mode's target (`traj_step`) with the limits of
    the phase (take-off speed and ramp, landing speed below MPC_LAND_ALT2, offboard yaw rate and
    velocity-loop acceleration); writes fc.ref and fc.acc. `offboard`: OFFBOARD was the mode
    at the start of the step."""
    # vertical speed limits of the phase
    lim = ctx.lim
    saved = lim.copy()
    if offboard and ctx._yaw_rate_sp is not None:
        lim[L_YAWRATE] = abs(ctx._yaw_rate_sp)  # the companion's rate, not the slew's
    if ctx.tmode == T_TRACK or (offboard and ctx.tmode == T_VELOCITY):
        # setpoints PX4 gives its position controller without an auto trajectory (offboard;
        # follow-target, FlightTaskAutoFollowTarget deriving from FlightTask) are flown by its
        # velocity loop, bounded by the tilt limit, not by MPC_ACC_HOR (which shapes its auto
        # trajectories)
        lim[L_AXY] = max(lim[L_AXY], ctx.acc_tilt)
    if offboard and ctx.tmode == T_VELOCITY:
        offboard_velocity_limits(ctx, lim)
    if ctx.phase == "takeoff":
        lim[L_VUP] = min(lim[L_VUP], ctx.takeoff_speed)
    lim[L_VUP] = min(lim[L_VUP], ctx.climb_limit)
    descending = ctx.tmode == T_DESCEND
    # no horizontal position: PX4's failsafe flies Descend (FlightTaskDescend.cpp) instead
    blind = descending and not ctx.est.position_valid
    if descending:
        height = -ctx.est.position[2]
        ctx.tv[2] = ctx.land_speed if blind or height < ctx.land_alt2 else lim[L_VDN]
        ctx.z_floor = ctx.est.position[2] + LAND_LEAD
    elif ctx.mode != FlightMode.OFFBOARD:
        ctx.z_floor = math.nan
    traj_step(ctx.r, ctx.tmode, ctx.tp, ctx.tv, ctx.tpsi, lim, dt, ctx.z_floor,
              ctx.fc.ref, ctx.fc.acc)
    v = ctx.est.velocity
    if blind:
        # Descend: MPC_LAND_SPEED down, zero horizontal acceleration ("stay level to minimize
        # horizontal drift"), no horizontal position or velocity control: the horizontal
        # reference travels with the (dead-reckoned) estimate, so the loops see no error
        p, r, ref = ctx.est.position, ctx.r, ctx.fc.ref
        r[R_P], r[R_P + 1], r[R_V], r[R_V + 1] = p[0], p[1], v[0], v[1]
        r[R_A] = r[R_A + 1] = ctx.fc.acc[0] = ctx.fc.acc[1] = 0.0
        ref[0], ref[1], ref[4], ref[5] = p[0], p[1], v[0], v[1]
    if v[2] < -lim[L_VUP] - OVER_LIMIT or v[2] > lim[L_VDN] + OVER_LIMIT:
        # faster than the climb / descent limit (traj_step holds the reference velocity at
        # it): PX4 brakes with its velocity loop alone, its position setpoint travelling
        # with the vehicle, so the reference altitude does too until the limit is reached
        ctx.r[R_P + 2] = ctx.fc.ref[2] = ctx.est.position[2]
    if v[0] * v[0] + v[1] * v[1] > (lim[L_VXY] + OVER_LIMIT) ** 2:
        # horizontally alike (MPC_XY_VEL_MAX; PX4's PositionSmoothing stops integrating its
        # trajectory while the vehicle is more than MPC_XY_ERR_MAX away from it)
        p = ctx.est.position
        ctx.r[R_P], ctx.r[R_P + 1] = p[0], p[1]
        ctx.fc.ref[0], ctx.fc.ref[1] = p[0], p[1]
    lim[:] = saved
