"""The commander's failsafes (PX4 v1.15 src/modules/commander/failsafe/, failure_detector/,
HealthAndArmingChecks/checks/offboardCheck.cpp; navigator geofence breach reaction):

- attitude failure (FD_FAIL_R/P, `failure_detector.py`): lockdown within COM_LKDOWN_TKO s of
  take-off, else flight termination unless CBRK_FLIGHTTERM; on the ground: arming denied;
- offboard loss: after COM_OF_LOSS_T s (sim time) without a setpoint the COM_OBL_RC_ACT
  action runs (PX4's values: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold,
  6 Terminate, 7 Disarm; without RC 0-2 map to Hold; 6 and 7 stop the motors);
- geofence breach (`navigation/fence.py`): GF_ACTION once (0 none, 1 warning, 2 Hold,
  3 Return, 4 Terminate, 5 Land);
- position loss in a position mode: AUTO.LAND;
- manual control loss (input older than COM_RC_LOSS_T, sim time) in any mode but those
  COM_RCL_EXCEPT excepts; not when there was none at arming, as PX4's Failsafe.cpp
  `_manual_control_lost_at_arming`: the NAV_RCL_ACT action once (1 Hold, 2 Return, 3 Land,
  5 Terminate, 6 Disarm; 0 none), COM_FAIL_ACT_T s after the loss.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from octo_sitl.autopilot import geofence
from octo_sitl.autopilot.interface import FlightMode, PositionSetpoint, StatusText
from octo_sitl.autopilot.navigation.base import SEV_CRITICAL, SEV_WARNING, reference_from_estimate
from octo_sitl.autopilot.navigation.fence import breached

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander

# COM_OBL_RC_ACT
OBL_POSITION, OBL_ALTITUDE, OBL_STABILIZED, OBL_RETURN, OBL_LAND, OBL_HOLD = range(6)
OBL_TERMINATE, OBL_DISARM = 6, 7
OBL_NAMES = ("Position (no RC: Hold)", "Altitude (no RC: Hold)", "Stabilized (no RC: Hold)",
             "Return", "Land", "Hold", "Terminate", "Disarm")


def attitude_failure(c: Commander) -> None:
    """PX4's attitude failure check and reaction (failure_detector.py)."""
    e = c.est.euler
    fd = c.attitude_failure
    if not fd.update(c.now_us, e[0], e[1], *c.fd):
        return
    what = fd.describe(e[0], e[1])
    if not c.armed:
        c.emit(StatusText(SEV_CRITICAL, f"Attitude failure ({what}): arming denied"))
        return
    just_up = not c.landed and (c.now_us - c.takeoff_us) * 1e-6 < \
        c.lockdown_after_takeoff
    if just_up:
        c.emit(StatusText(0, f"Critical failure detected ({what}): lockdown"))
        c.disarm(True, "lockdown")
    elif c.flight_termination:
        c.emit(StatusText(0, f"Critical failure detected ({what}): terminate flight"))
        c.disarm(True, "flight termination")
    else:
        c.emit(StatusText(0, f"Critical failure detected ({what}); flight termination "
                                f"disabled (CBRK_FLIGHTTERM)"))


def offboard_loss(c: Commander) -> None:
    last = c._last_arrival_us if c.offboard_sp is not None else None
    if last is not None and (c.now_us - last) * 1e-6 <= c.of_loss_t:
        return
    act = c.obl_action if 0 <= c.obl_action < len(OBL_NAMES) else OBL_LAND
    lost = (c.now_us - last) * 1e-6 if last is not None else math.inf
    c.emit(StatusText(SEV_CRITICAL if act >= OBL_TERMINATE else SEV_WARNING,
                         f"Offboard setpoints lost ({lost:.1f} s > COM_OF_LOSS_T "
                         f"{c.of_loss_t:g} s): {OBL_NAMES[act]}"))
    c._kind_prev = -1 if not isinstance(c.offboard_sp, PositionSetpoint) \
        else c._kind_prev
    if act in (OBL_TERMINATE, OBL_DISARM):
        c.disarm(True, "offboard loss: " + OBL_NAMES[act].lower())
        c.mode = FlightMode.AUTO_LOITER
    elif act == OBL_RETURN and c.est.home is not None:
        _enter_after_offboard(c, FlightMode.AUTO_RTL)
    elif act == OBL_LAND:
        _enter_after_offboard(c, FlightMode.AUTO_LAND)
    else:
        _enter_after_offboard(c, FlightMode.AUTO_LOITER)


def _enter_after_offboard(c: Commander, mode: FlightMode) -> None:
    if not isinstance(c.offboard_sp, PositionSetpoint):
        reference_from_estimate(c)  # the reference was not driven
    c._enter(mode)


# NAV_RCL_ACT
RCL_NONE, RCL_HOLD, RCL_RETURN, RCL_LAND, RCL_TERMINATE, RCL_DISARM = 0, 1, 2, 3, 5, 6
RCL_NAMES = {RCL_NONE: "none", RCL_HOLD: "Hold", RCL_RETURN: "Return", RCL_LAND: "Land",
             RCL_TERMINATE: "Terminate", RCL_DISARM: "Disarm"}


def rc_loss_applies(c: Commander) -> bool:
    """PX4 v1.15 failsafe.cpp: manual control loss counts in every mode but those excepted
    by COM_RCL_EXCEPT (bit 0 Mission, 1 Hold and take-off, 2 Offboard; default none) and
    the Return and Land that already run."""
    m, ex = c.mode, c.rcl_except
    return not (m in (FlightMode.AUTO_RTL, FlightMode.AUTO_LAND)
                or (m == FlightMode.AUTO_MISSION and ex & 1)
                or (m in (FlightMode.AUTO_LOITER, FlightMode.AUTO_TAKEOFF) and ex & 2)
                or (m == FlightMode.OFFBOARD and ex & 4))


def manual_loss(c: Commander, manual_mode: bool) -> None:
    """PX4 v1.15 commander/failsafe/failsafe.cpp (manual_control_signal_lost, NAV_RCL_ACT):
    the input was there (at arming or since) and is lost while a manual mode flies."""
    if c.sticks.fresh(c.now_us, c.rc_loss_t):
        c.manual_lost_at_arming = False
        return
    if not manual_mode or c.manual_lost_at_arming or c.landed:
        return
    if (c.now_us - c.sticks.time_us) * 1e-6 < c.rc_loss_t + c.fail_act_t:
        return  # PX4 COM_FAIL_ACT_T: the action waits (the mode holds meanwhile)
    act = c.rcl_action if c.rcl_action in RCL_NAMES else RCL_LAND
    if act == RCL_RETURN and c.est.home is None:
        act = RCL_LAND
    c.emit(StatusText(SEV_CRITICAL if act >= RCL_TERMINATE else SEV_WARNING,
                      f"Manual control lost: {RCL_NAMES[act]}"))
    c.manual_lost_at_arming = True  # once, until the input is back
    if act in (RCL_TERMINATE, RCL_DISARM):
        c.disarm(True, "manual control loss: " + RCL_NAMES[act].lower())
    elif act != RCL_NONE:
        reference_from_estimate(c)
        c._enter({RCL_HOLD: FlightMode.AUTO_LOITER, RCL_RETURN: FlightMode.AUTO_RTL,
                  RCL_LAND: FlightMode.AUTO_LAND}[act])


def geofence_breach(c: Commander) -> None:
    """At 10 Hz in the air: GF_ACTION once when the vehicle leaves the fence."""
    if not breached(c) or c.gf_action == geofence.GF_NONE:
        return
    act = c.gf_action if 0 <= c.gf_action < len(geofence.GF_NAMES) else 2
    c.emit(StatusText(SEV_CRITICAL, f"Geofence breached: {geofence.GF_NAMES[act]}"))
    if act == geofence.GF_HOLD:
        c._enter(FlightMode.AUTO_LOITER)
    elif act == geofence.GF_RETURN and c.est.home is not None:
        c._enter(FlightMode.AUTO_RTL)
    elif act == geofence.GF_LAND:
        c._enter(FlightMode.AUTO_LAND)
    elif act == geofence.GF_TERMINATE:
        c.disarm(True, "geofence: terminate")


def position_loss(c: Commander) -> None:
    """Flying a position mode without a position estimate (no good GPS fix, vision pose or
    flow fusion for EKF2_NOAID_TOUT, 5 s): AUTO.LAND, flown as PX4's Descend while
    the position is invalid (MPC_LAND_SPEED, level; the barometer keeps the height)."""
    if not c.landed and not c.est.position_valid and c.mode != FlightMode.AUTO_LAND:
        lost = "vision" if c.est.ev_started else "flow" if c.est.flow.starts else "GPS"
        c.emit(StatusText(SEV_CRITICAL, f"No position estimate ({lost} lost): landing"))
        c._enter(FlightMode.AUTO_LAND)
