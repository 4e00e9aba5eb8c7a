"""The parameters the commander and its navigation modes read, as attributes of the commander
(PX4 names; speeds m/s, accelerations m/s^2, angles converted to rad, times s). `TABLE` is
their one source: `params.define` defines them from it (in its order, the listing order) and
`read` reads the rows that name a commander attribute."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from octo_sitl.autopilot.failure_detector import CBRK_FLIGHTTERM_ENGAGED
from octo_sitl.autopilot.interface import PARAM_INT32, PARAM_REAL32, ParamStore
from octo_sitl.autopilot.navigation.trajectory import (
    L_ADN,
    L_AUP,
    L_AXY,
    L_JERK,
    L_PXY,
    L_PZ,
    L_VDN,
    L_VUP,
    L_VXY,
    L_YAWRATE,
)

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander

REAL, INT = PARAM_REAL32, PARAM_INT32
# (PX4 name, default, kind, minimum, maximum, (commander attribute, type) or None where another
# part reads it, description), in the listing order. A stand-in behaves like PX4: every default
# is the value PX4 v1.15.4 SITL runs with on the project's airframe (its *_params.c default, or
# the value ROMFS rc.mc_defaults / init.d-posix/rcS / our generated airframe file sets;
# test_commander_params.py lists each with its source). A value tighter for this vehicle goes
# into the airframe YAML, where the generated PX4 airframe gets it too, never here.
TABLE: tuple[tuple, ...] = (
    ("MIS_TAKEOFF_ALT", 2.5, REAL, 0.5, 100.0, ("takeoff_alt", float),
     "take-off altitude above home, m"),
    ("MPC_TKO_SPEED", 1.5, REAL, 0.2, 5.0, ("takeoff_speed", float),
     "take-off climb rate, m/s"),
    ("COM_SPOOLUP_TIME", 1.0, REAL, 0.0, 30.0, ("spoolup_time", float),
     "motor spool-up after arming before a take-off may start, s"),
    ("MPC_TKO_RAMP_T", 3.0, REAL, 0.1, 10.0, ("tko_ramp_t", float),
     "take-off ramp: the climb-rate limit ramps to MPC_TKO_SPEED in this time, s"),
    ("MPC_Z_VEL_P_ACC", 12.1, REAL, 2.0, 15.0, ("z_vel_p_acc", float),
     "here only the take-off ramp's start, -g / this value, m/s (PX4's vertical velocity gain, "
     "12.1 in the project's PX4 airframe; also the offboard velocity response, 1/s)"),
    ("MPC_XY_VEL_P_ACC", 2.52, REAL, 1.2, 5.0, ("xy_vel_p_acc", float),
     "here only the offboard velocity response, 1/s (PX4's horizontal velocity gain, 2.52 in "
     "the project's PX4 airframe)"),
    ("MPC_XY_P", 0.835, REAL, 0.0, 2.0, None,
     "horizontal position gain of offboard position + velocity setpoints, 1/s (0.835 in the "
     "project's PX4 airframe)"),
    ("MPC_Z_P", 1.5, REAL, 0.1, 1.5, None,
     "vertical position gain of offboard position + velocity setpoints, 1/s (1.5 in the "
     "project's PX4 airframe)"),
    ("MPC_THR_MIN", 0.12, REAL, 0.05, 0.5, ("thr_min", float),
     "minimum collective thrust in flight (normalised): bounds the offboard velocity "
     "response's downward acceleration"),
    ("MPC_THR_MAX", 1.0, REAL, 0.0, 1.0, ("thr_max", float),
     "maximum collective thrust (normalised): bounds its upward acceleration"),
    ("MPC_TILTMAX_AIR", 45.0, REAL, 20.0, 89.0, ("tiltmax_air", float),
     "tilt limit in flight, deg: bounds its horizontal acceleration (with OCT_TILT_MAX)"),
    ("SYS_FAILURE_EN", 1, INT, 0, 1, None,
     "accept MAV_CMD_INJECT_FAILURE (failure injection for testing; PX4's SITL rcS sets 1)"),
    ("COM_OF_LOSS_T", 1.0, REAL, 0.0, 60.0, ("of_loss_t", float),
     "offboard setpoint loss timeout, s (sim time)"),
    ("COM_OBL_RC_ACT", 0, INT, 0, 7, ("obl_action", int),
     "offboard loss action: 0 Position, 1 Altitude, 2 Stabilized (no RC: Hold), 3 Return, 4 "
     "Land, 5 Hold, 6 Terminate, 7 Disarm"),
    ("COM_DISARM_LAND", 2.0, REAL, -1.0, 20.0, ("disarm_land", float),
     "auto-disarm after landing, s (<= 0: off)"),
    ("COM_DISARM_PRFLT", 10.0, REAL, -1.0, 60.0, ("disarm_preflight", float),
     "auto-disarm when not taking off after arming, s (<= 0: off)"),
    ("MIS_DIST_1WP", 900.0, REAL, -1.0, 10000.0, ("dist_1wp", float),
     "maximum horizontal distance of the first waypoint from home, m (<= 0: off)"),
    ("MIS_TKO_LAND_REQ", 0, INT, 0, 4, ("takeoff_land_req", int),
     "mission take-off/land items required: 0 none, 1 take-off, 2 land, 3 both, 4 both or "
     "neither"),
    ("COM_RC_LOSS_T", 0.5, REAL, 0.0, 35.0, ("rc_loss_t", float),
     "manual control loss timeout, s (sim time)"),
    ("NAV_RCL_ACT", 2, INT, 0, 6, ("rcl_action", int),
     "manual control loss action in a manual mode: 0 none, 1 Hold, 2 Return, 3 Land, 5 "
     "Terminate, 6 Disarm"),
    ("COM_FAIL_ACT_T", 5.0, REAL, 0.0, 25.0, ("fail_act_t", float),
     "delay of the manual control loss action after the loss, s"),
    ("COM_RCL_EXCEPT", 0, INT, 0, 7, ("rcl_except", int),
     "modes without the manual control loss failsafe: bit 0 Mission, 1 Hold, 2 Offboard"),
    ("MPC_VEL_MANUAL", 10.0, REAL, 0.5, 20.0, None,
     "horizontal speed at full stick in POSCTL, m/s"),
    ("MPC_MAN_Y_MAX", 150.0, REAL, 0.0, 400.0, None,
     "yaw rate at full stick, deg/s"),
    ("MPC_MAN_TILT_MAX", 35.0, REAL, 0.0, 90.0, None,
     "tilt at full stick in MANUAL/STABILIZED, deg"),
    ("MAN_DEADZONE", 0.1, REAL, 0.0, 0.5, None,
     "stick dead zone around the centres, fraction (ours only: PX4 v1.15 has no such "
     "parameter)"),
    ("GF_ACTION", 2, INT, 0, 5, ("gf_action", int),
     "geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land"),
    ("NAV_ACC_RAD", 2.0, REAL, 0.05, 200.0, ("acc_rad", float),
     "mission acceptance radius, m (PX4's rc.mc_defaults: 2)"),
    ("NAV_MC_ALT_RAD", 0.8, REAL, 0.05, 10.0, ("alt_rad", float),
     "mission altitude acceptance, m"),
    ("MPC_XY_VEL_MAX", 12.0, REAL, 0.1, 20.0, None,
     "horizontal speed limit of the references, m/s"),
    ("MPC_XY_CRUISE", 5.0, REAL, 0.1, 20.0, None,
     "horizontal speed of a reposition without a ground speed of its own, m/s"),
    ("MPC_Z_VEL_MAX_UP", 3.0, REAL, 0.1, 8.0, None,
     "climb rate limit, m/s"),
    ("MPC_Z_VEL_MAX_DN", 1.5, REAL, 0.1, 4.0, None,
     "descent rate limit, m/s"),
    ("MPC_ACC_HOR", 3.0, REAL, 0.2, 10.0, None,
     "horizontal acceleration limit of the references, m/s^2"),
    ("MPC_ACC_UP_MAX", 4.0, REAL, 0.2, 10.0, None,
     "upward acceleration limit, m/s^2"),
    ("MPC_ACC_DOWN_MAX", 3.0, REAL, 0.2, 10.0, None,
     "downward acceleration limit, m/s^2"),
    ("MPC_JERK_AUTO", 4.0, REAL, 0.5, 80.0, None,
     "jerk limit of the references, m/s^3"),
    ("MC_ORBIT_RAD_MAX", 1000.0, REAL, 1.0, 10000.0, None,
     "maximum radius of an orbit (MAV_CMD_DO_ORBIT), m"),
    # follow-me (PX4 v1.15 tasks/AutoFollowTarget/follow_target_params.yaml; PX4's bounds,
    # none above FLW_TGT_HT and FLW_TGT_DST; read by navigation/follow_target.py)
    ("FLW_TGT_HT", 8.0, REAL, 8.0, math.inf, None,
     "follow-me height above home (FLW_TGT_ALT_M 0, 1) or above the target (2), m"),
    ("FLW_TGT_DST", 8.0, REAL, 1.0, math.inf, None,
     "follow-me horizontal distance to the target, m"),
    ("FLW_TGT_FA", 180.0, REAL, -180.0, 180.0, None,
     "follow-me angle from the target's course, deg (0 in front, clockwise; 180 behind)"),
    ("FLW_TGT_ALT_M", 0, INT, 0, 2, None,
     "follow-me altitude mode: 0 constant above home, 1 above terrain, 2 track the target"),
    ("FLW_TGT_MAX_VEL", 5.0, REAL, 0.0, 20.0, None,
     "follow-me tangential speed limit when the orbit angle changes, m/s"),
    ("FLW_TGT_RS", 0.1, REAL, 0.0, 1.0, None,
     "follow-me target estimator responsiveness (lower: follows fixes faster)"),
    ("MPC_YAWRAUTO_MAX", 45.0, REAL, 5.0, 360.0, None,
     "yaw rate limit of the references, deg/s"),
    ("MPC_LAND_SPEED", 0.7, REAL, 0.1, 2.0, ("land_speed", float),
     "final descent rate when landing, m/s"),
    ("MPC_LAND_ALT2", 5.0, REAL, 0.0, 100.0, ("land_alt2", float),
     "height above home below which landing descends at MPC_LAND_SPEED, m"),
    ("RTL_RETURN_ALT", 30.0, REAL, 0.0, 500.0, ("rtl_alt", float),
     "return altitude above the destination, m (PX4's rc.mc_defaults: 30)"),
    ("RTL_DESCEND_ALT", 10.0, REAL, 0.0, 500.0, ("rtl_descend_alt", float),
     "altitude above the destination to descend to before landing, m (rc.mc_defaults: 10)"),
    ("RTL_MIN_DIST", 10.0, REAL, 0.0, 500.0, ("rtl_min_dist", float),
     "horizontal distance from the destination within which the return altitude follows the "
     "cone RTL_CONE_ANG, m"),
    ("RTL_CONE_ANG", 45, INT, 0, 90, ("rtl_cone", float),
     "half angle of the return cone, deg (0: always RTL_RETURN_ALT)"),
    ("FD_FAIL_R", 60, INT, 0, 180, None,
     "roll failure threshold, deg (0: off)"),
    ("FD_FAIL_P", 60, INT, 0, 180, None,
     "pitch failure threshold, deg (0: off)"),
    ("FD_FAIL_R_TTRI", 0.3, REAL, 0.02, 5.0, None,
     "roll failure trigger time, s"),
    ("FD_FAIL_P_TTRI", 0.3, REAL, 0.02, 5.0, None,
     "pitch failure trigger time, s"),
    ("COM_LKDOWN_TKO", 3.0, REAL, -1.0, 5.0, ("lockdown_after_takeoff", float),
     "after take-off, an attitude failure within this time locks the motors down, s"),
    ("CBRK_FLIGHTTERM", 121212, INT, 0, 121212, None,
     "flight termination circuit breaker: 121212 engaged (an attitude failure is only "
     "reported), other values terminate (motors off)"),
)


def define(params: ParamStore) -> None:
    """Define the parameters of `TABLE` in its order."""
    for name, default, kind, lo, hi, _, text in TABLE:
        params.define(name, default, kind=kind, minimum=lo, maximum=hi, description=text)


def read(c: Commander) -> None:
    """Read the reference limits and the mode and failsafe parameters (after any change)."""
    g = c.p.get
    for name, _, _, _, _, attr, _ in TABLE:
        if attr is not None:
            setattr(c, attr[0], attr[1](g(name)))
    lim = c.lim
    lim[L_VXY] = g("MPC_XY_VEL_MAX")
    lim[L_VUP] = g("MPC_Z_VEL_MAX_UP")
    lim[L_VDN] = g("MPC_Z_VEL_MAX_DN")
    lim[L_AXY] = g("MPC_ACC_HOR")
    lim[L_AUP] = g("MPC_ACC_UP_MAX")
    lim[L_ADN] = g("MPC_ACC_DOWN_MAX")
    lim[L_JERK] = g("MPC_JERK_AUTO")
    lim[L_YAWRATE] = math.radians(g("MPC_YAWRAUTO_MAX"))
    lim[L_PXY], lim[L_PZ] = g("MPC_XY_P"), g("MPC_Z_P")
    # horizontal acceleration at the tilt limit (OCT_TILT_MAX), m/s^2
    tilt = g("OCT_TILT_MAX") if "OCT_TILT_MAX" in c.p.params else 35.0
    c.acc_tilt = 9.81 * math.tan(math.radians(min(tilt, 60.0)))
    # the rate controller's yaw limit (PX4 mc_rate_control); absent: no limit
    c.yawrate_max = (math.radians(g("MC_YAWRATE_MAX")) if "MC_YAWRATE_MAX" in
                        c.p.params else math.inf)
    c.has_gps = int(g("SYS_HAS_GPS")) != 0 if "SYS_HAS_GPS" in c.p.params else True
    c.man = (g("MPC_VEL_MANUAL"), math.radians(g("MPC_MAN_Y_MAX")),
                math.radians(g("MPC_MAN_TILT_MAX")), g("MAN_DEADZONE"))
    c.fd = (g("FD_FAIL_R"), g("FD_FAIL_R_TTRI"), g("FD_FAIL_P"), g("FD_FAIL_P_TTRI"))
    c.flight_termination = int(g("CBRK_FLIGHTTERM")) != CBRK_FLIGHTTERM_ENGAGED
