"""The commander's pre-arm checks (PX4 v1.15 src/modules/commander/HealthAndArmingChecks/):
sensors healthy, a good 3D GPS fix (unless SYS_HAS_GPS 0), home set, a valid position
estimate (GPS or external vision), no attitude failure, landed, and a mode that can
arm (not Land, Return, Orbit or Follow Target; Offboard only with a setpoint stream,
offboardCheck.cpp;
Mission only with a feasible mission, `feasibility.py`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from octo_sitl.autopilot.interface import FlightMode

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander

# PX4 modePreventsArming (and not remembered as the mode after a disarm)
NOT_ARMABLE = (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL, FlightMode.ORBIT,
               FlightMode.AUTO_FOLLOW_TARGET)
MANUAL_MODES = (FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ALTCTL, FlightMode.POSCTL)


def prearm_failure(c: Commander) -> str:
    """Why arming would be denied now ("" when armable)."""
    h = c.est.health(c.now_us)
    for name, ok in (("gyro", h.gyro), ("accelerometer", h.accel), ("magnetometer", h.mag),
                     ("barometer", h.baro)):
        if not ok:
            return f"{name} not healthy"
    g = c.est.last_gps
    if c.has_gps:  # SYS_HAS_GPS 0: commander's GNSS checks are off (PX4)
        if g is None or g.fix_type < 3:
            return "no 3D GPS fix"
        if not h.gps:
            return (f"GPS quality insufficient ({g.satellites} satellites, eph {g.eph:.1f} m, "
                    f"epv {g.epv:.1f} m)")
    if c.est.home is None:
        return "home position not set"
    if not c._position_ok():
        return "no valid position estimate"
    if c.attitude_failure.failed:
        e = c.est.euler
        return f"attitude failure ({c.attitude_failure.describe(e[0], e[1])})"
    if not c.landed:
        return "vehicle not landed"
    if c.mode in NOT_ARMABLE:
        return f"not armable in {c.mode.name}"
    if c.mode in MANUAL_MODES and not c.sticks.fresh(c.now_us, c.rc_loss_t):
        return "No manual control input"  # PX4 rcAndDataLinkCheck.cpp
    if c.mode == FlightMode.OFFBOARD and not c.offboard_stream_ok():
        return "no offboard setpoint stream"
    if c.mode == FlightMode.AUTO_MISSION:
        return c.mission_infeasible() or ("" if c.mission_items else "no mission")
    return ""
