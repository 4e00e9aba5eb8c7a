"""The flight plans a ground station uploads and the mission commands (PX4 v1.15
navigator mission.cpp, geofence.cpp, mavlink_mission.cpp): store a mission (checked by
`navigation/mission.py`), set its current item, start it; replace the geofence
(`geofence.py`) and the rally points."""

from __future__ import annotations

from typing import TYPE_CHECKING

from octo_sitl.autopilot import geofence
from octo_sitl.autopilot.interface import CommandResult, FlightMode, MissionItem
from octo_sitl.autopilot.navigation.fence import item_ned
from octo_sitl.autopilot.navigation.mission import rejected

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander


def set_mission(c: Commander, items: list[MissionItem]) -> tuple[CommandResult, str]:
    """Store an uploaded mission (rejected whole on a bad item); restart it in flight."""
    why = rejected(items)
    if why:
        return CommandResult.DENIED, why
    c.mission_items = list(items)
    c.mission_current = 0 if items else -1
    c.mission_mode.nav = None
    if c.mode == FlightMode.AUTO_MISSION:
        if items and c.armed:
            c.mission_mode.on_activation(c)
        elif not items:
            c._enter(FlightMode.AUTO_LOITER)
    return CommandResult.ACCEPTED, ""


def set_current_mission_item(c: Commander, seq: int) -> tuple[CommandResult, str]:
    """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: fly item `seq` next."""
    if not 0 <= seq < len(c.mission_items):
        return CommandResult.DENIED, f"Mission item {seq} does not exist"
    c.mission_current = seq
    c.mission_mode.nav = None
    if c.mode == FlightMode.AUTO_MISSION and c.armed:
        c.mission_mode.load_item(c)
    return CommandResult.ACCEPTED, ""


def start_mission(c: Commander) -> tuple[CommandResult, str]:
    """MAV_CMD_MISSION_START: AUTO.MISSION from the current item (if feasible)."""
    why = c.mission_infeasible()
    if why:
        return CommandResult.DENIED, why
    if not c._position_ok():
        return CommandResult.DENIED, "Mission denied: no valid position estimate"
    if c.mission_current < 0 or c.mission_current >= len(c.mission_items):
        c.mission_current = 0
    c._enter(FlightMode.AUTO_MISSION)
    c._intend(FlightMode.AUTO_MISSION)
    if c.armed:
        c.mission_mode.on_activation(c)
    return CommandResult.ACCEPTED, ""


def set_geofence(c: Commander, items: list[MissionItem]) -> tuple[CommandResult, str]:
    """Replace the geofence (mission type 1 items; empty: none)."""
    try:
        fence = geofence.from_items(items, lambda it: item_ned(c.est, it)[:2])
    except ValueError as e:
        return CommandResult.DENIED, f"Geofence rejected: {e}"
    c.fence = fence
    c._fence_inside = True
    return CommandResult.ACCEPTED, ""


def set_rally(c: Commander, items: list[MissionItem]) -> tuple[CommandResult, str]:
    """Replace the rally points (mission type 2, MAV_CMD_NAV_RALLY_POINT 5100)."""
    try:
        points = [item_ned(c.est, it) for it in items if it.command == 5100]
    except ValueError as e:
        return CommandResult.DENIED, f"Rally points rejected: {e}"
    if len(points) != len(items):
        return CommandResult.DENIED, "Rally points rejected: only NAV_RALLY_POINT items"
    c.rally_points = points
    return CommandResult.ACCEPTED, ""
