"""Mission feasibility at mission start, PX4 v1.15's rules for a multicopter
(src/modules/navigator/MissionFeasibility/FeasibilityChecker.cpp):

- a mission may not start with a landing while the vehicle is landed;
- a take-off item must be at least 1 m above its acceptance radius (NAV_ACC_RAD, or the
  item's), and it must come before any item with a position;
- the first item with a position must be closer than MIS_DIST_1WP to home (<= 0: off);
- MIS_TKO_LAND_REQ: 0 nothing required, 1 a take-off item, 2 a land item, 3 both, 4 both or
  neither.

`check(...)` returns "" for a feasible mission, else PX4's "Mission rejected: ..." reason.
Coordinates outside +-90 deg / +-180 deg are refused earlier, at upload (the endpoint's
MISSION_ACK INVALID_PARAM5_X / PARAM6_Y).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from octo_sitl.autopilot.interface import MissionItem

NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME = 16, 17, 18, 19
NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT = 20, 21, 22, 31
POSITION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS,
                               NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT})
_RELATIVE = (3, 6, 10, 11)  # MAV_FRAME_GLOBAL_RELATIVE_ALT*, terrain frames alike


def check(items: Sequence[MissionItem], *, landed: bool, home_alt: float, acc_rad: float,
          dist_1wp: float, takeoff_land_req: int,
          distance_from_home: Callable[[MissionItem], float]) -> str:
    """The first rule the mission breaks ("" if none). `home_alt`: m AMSL;
    `distance_from_home(item)`: horizontal distance of a position item from home, m."""
    found_position = False
    has_takeoff = has_land = False
    checked_first = False
    for k, it in enumerate(items):
        cmd = it.command
        if k == 0 and cmd == NAV_LAND and landed:
            return "Mission rejected: starts with landing"
        if cmd == NAV_TAKEOFF:
            if it.frame in (1, 7):  # local NED: z down
                alt = -it.z
            elif it.frame in _RELATIVE:
                alt = it.z
            else:
                alt = it.z - home_alt
            if alt - 1.0 < acc_rad:
                return (f"Mission rejected: takeoff altitude too low! Minimum: "
                        f"{acc_rad + 1.0:.1f} m")
            if found_position:
                return "Mission rejected: takeoff is not the first waypoint item"
            has_takeoff = True
        has_land |= cmd == NAV_LAND
        if cmd in POSITION_COMMANDS or cmd == NAV_RETURN_TO_LAUNCH:
            found_position = True
        if cmd in POSITION_COMMANDS and not checked_first and not (it.x == 0 and it.y == 0):
            checked_first = True
            d = distance_from_home(it)
            if dist_1wp > 0 and d >= dist_1wp:
                return (f"Mission rejected: first waypoint too far away: {d:.0f} m, "
                        f"{dist_1wp:.0f} m max (MIS_DIST_1WP)")
    need = {1: (True, False), 2: (False, True), 3: (True, True)}.get(takeoff_land_req)
    if need is not None:
        if need[0] and not has_takeoff:
            return "Mission rejected: takeoff waypoint required (MIS_TKO_LAND_REQ)"
        if need[1] and not has_land:
            return "Mission rejected: landing waypoint required (MIS_TKO_LAND_REQ)"
    if takeoff_land_req == 4 and has_takeoff != has_land:
        return "Mission rejected: takeoff and landing both or neither (MIS_TKO_LAND_REQ)"
    return ""
