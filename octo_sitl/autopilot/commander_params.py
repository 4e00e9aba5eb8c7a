"""The parameters the commander and its navigation modes read, as attributes of the commander
(PX4 names; speeds m/s, accelerations m/s^2, angles converted to rad, times s)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from octo_sitl.autopilot.failure_detector import CBRK_FLIGHTTERM_ENGAGED
from octo_sitl.autopilot.navigation.trajectory import (
    L_ADN,
    L_AUP,
    L_AXY,
    L_JERK,
    L_VDN,
    L_VUP,
    L_VXY,
    L_YAWRATE,
)

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander


def read(c: Commander) -> None:
    """Read the reference limits and the mode and failsafe parameters (after any change)."""
    g = c.p.get
    lim = c.lim
    lim[L_VXY] = g("MPC_XY_VEL_MAX")
    lim[L_VUP] = g("MPC_Z_VEL_MAX_UP")
    lim[L_VDN] = g("MPC_Z_VEL_MAX_DN")
    lim[L_AXY] = g("MPC_ACC_HOR")
    lim[L_AUP] = g("MPC_ACC_UP_MAX")
    lim[L_ADN] = g("MPC_ACC_DOWN_MAX")
    lim[L_JERK] = g("MPC_JERK_AUTO")
    lim[L_YAWRATE] = math.radians(g("MPC_YAWRAUTO_MAX"))
    # horizontal acceleration at the tilt limit (OCT_TILT_MAX), m/s^2
    tilt = g("OCT_TILT_MAX") if "OCT_TILT_MAX" in c.p.params else 35.0
    c.acc_tilt = 9.81 * math.tan(math.radians(min(tilt, 60.0)))
    # the rate controller's yaw limit (PX4 mc_rate_control); absent: no limit
    c.yawrate_max = (math.radians(g("MC_YAWRATE_MAX")) if "MC_YAWRATE_MAX" in
                        c.p.params else math.inf)
    c.of_loss_t = g("COM_OF_LOSS_T")
    c.has_gps = int(g("SYS_HAS_GPS")) != 0 if "SYS_HAS_GPS" in c.p.params else True
    c.obl_action = int(g("COM_OBL_RC_ACT"))
    c.disarm_land = g("COM_DISARM_LAND")
    c.disarm_preflight = g("COM_DISARM_PRFLT")
    c.dist_1wp = g("MIS_DIST_1WP")
    c.takeoff_land_req = int(g("MIS_TKO_LAND_REQ"))
    c.gf_action = int(g("GF_ACTION"))
    c.rc_loss_t = g("COM_RC_LOSS_T")
    c.rcl_action = int(g("NAV_RCL_ACT"))
    c.rcl_except = int(g("COM_RCL_EXCEPT"))
    c.fail_act_t = g("COM_FAIL_ACT_T")
    c.man = (g("MPC_VEL_MANUAL"), math.radians(g("MPC_MAN_Y_MAX")),
                math.radians(g("MPC_MAN_TILT_MAX")), g("MAN_DEADZONE"))
    c.takeoff_alt = g("MIS_TAKEOFF_ALT")
    c.takeoff_speed = g("MPC_TKO_SPEED")
    c.spoolup_time = g("COM_SPOOLUP_TIME")
    c.tko_ramp_t = g("MPC_TKO_RAMP_T")
    c.z_vel_p_acc = g("MPC_Z_VEL_P_ACC")
    c.land_speed = g("MPC_LAND_SPEED")
    c.land_alt2 = g("MPC_LAND_ALT2")
    c.acc_rad = g("NAV_ACC_RAD")
    c.alt_rad = g("NAV_MC_ALT_RAD")
    c.rtl_alt = g("RTL_RETURN_ALT")
    c.rtl_descend_alt = g("RTL_DESCEND_ALT")
    c.rtl_min_dist = g("RTL_MIN_DIST")
    c.rtl_cone = g("RTL_CONE_ANG")
    c.fd = (g("FD_FAIL_R"), g("FD_FAIL_R_TTRI"), g("FD_FAIL_P"), g("FD_FAIL_P_TTRI"))
    c.lockdown_after_takeoff = g("COM_LKDOWN_TKO")
    c.flight_termination = int(g("CBRK_FLIGHTTERM")) != CBRK_FLIGHTTERM_ENGAGED
