"""The commands that steer a vehicle in the air (PX4 v1.15 Commander.cpp and navigator):
DO_REPOSITION (Hold at a point, navigator_main.cpp), DO_ORBIT (navigation/orbit.py) and
DO_LAND_START (the mission's landing sequence, mavlink_mission.cpp)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from octo_sitl.autopilot import geofence
from octo_sitl.autopilot.interface import CommandResult, FlightMode, StatusText
from octo_sitl.autopilot.navigation.base import SEV_CRITICAL
from octo_sitl.autopilot.navigation.mission import DO_LAND_START, NAV_LAND

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander


def reposition(c: Commander, lat: float | None, lon: float | None, alt: float | None,
               yaw: float | None, speed: float | None = None) -> tuple[CommandResult, str]:
    """DO_REPOSITION: Hold at (lat, lon) deg, `alt` m above home, heading `yaw` rad (None:
    keep each), at ground speed `speed` m/s (None or <= 0: MPC_XY_CRUISE). A point outside
    the geofence (GF_ACTION above warning) is not flown to: Hold here, "Reposition is outside
    geofence" (PX4). Armed on the ground (a take-off still spooling up, as MAVSDK's goto
    example sends it) PX4 v1.15.4 accepts it, switches to Hold and stays on the ground
    (measured: the example's vehicle never lifts off)."""
    if not c.armed:
        return CommandResult.DENIED, "Reposition denied: not in the air"
    if c.landed:
        c._enter(FlightMode.AUTO_LOITER)
        c._intend(FlightMode.AUTO_LOITER)
        return CommandResult.ACCEPTED, ""
    if not c._position_ok() or c.est.projection is None or c.est.home is None:
        return CommandResult.DENIED, "Reposition denied: no valid position estimate"
    c._enter(FlightMode.AUTO_LOITER)
    c._intend(FlightMode.AUTO_LOITER)
    ne: tuple[float, float] | None = None
    if lat is not None and lon is not None:
        n, e, _ = c.est.projection.to_ned(lat, lon, c.est.home.altitude_m)
        if c.gf_action not in (geofence.GF_NONE, geofence.GF_WARN) and \
                not c.fence.inside(n, e):
            # PX4 navigator_main.cpp (geofence_allows_position): the point is ignored,
            # the vehicle holds where it is; Commander has switched to Hold and accepts
            c.emit(StatusText(SEV_CRITICAL, "Reposition is outside geofence"))
            return CommandResult.ACCEPTED, ""
        ne = (n, e)
    c._loiter.reposition(c, ne, alt, yaw, speed)
    return CommandResult.ACCEPTED, ""


def orbit(c: Commander, radius: float, velocity: float, yaw_behaviour: float, lat: float,
          lon: float, alt: float | None) -> tuple[CommandResult, str]:
    """MAV_CMD_DO_ORBIT (navigation/orbit.py): radius m (sign: direction), tangential
    speed m/s, ORBIT_YAW_BEHAVIOUR, centre lat/lon deg, `alt` m above home (NaN / None:
    keep or the current). PX4 Commander.cpp: switch to ORBIT (in the air here)."""
    if not c.armed or c.landed:
        return CommandResult.DENIED, "Orbit denied: not in the air"
    if not c._position_ok() or c.est.projection is None or c.est.home is None:
        return CommandResult.DENIED, "Orbit denied: no valid position estimate"
    ne = None
    if math.isfinite(lat) and math.isfinite(lon):
        n, e, _ = c.est.projection.to_ned(lat, lon, c.est.home.altitude_m)
        ne = (n, e)
    if c.mode != FlightMode.ORBIT:
        c._enter(FlightMode.ORBIT)
    c._orbit.command(c, radius, velocity, yaw_behaviour, ne,
                     None if alt is None else -alt)
    return CommandResult.ACCEPTED, ""


def start_landing(c: Commander) -> tuple[CommandResult, str]:
    """MAV_CMD_DO_LAND_START: fly the mission from its DO_LAND_START item (else its first
    NAV_LAND, as PX4's mavlink_mission.cpp marks the landing sequence)."""
    items = c.mission_items
    start = next((it.seq for it in items if it.command == DO_LAND_START), None)
    if start is None:
        start = next((it.seq for it in items if it.command == NAV_LAND), None)
    if start is None:
        return CommandResult.DENIED, "Landing denied: the mission has no landing sequence"
    if not c.armed or c.landed:
        return CommandResult.DENIED, "Landing denied: not in the air"
    if not c._position_ok():
        return CommandResult.DENIED, "Landing denied: no valid position estimate"
    c.mission_current = start
    c.mission_mode.nav = None
    c._enter(FlightMode.AUTO_MISSION)
    c._intend(FlightMode.AUTO_MISSION)
    c.mission_mode.climb_first = False
    c.mission_mode.load_item(c)
    return CommandResult.ACCEPTED, ""
