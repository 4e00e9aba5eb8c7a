"""AUTO.MISSION (PX4 v1.15 navigator mission.cpp, mission_block.cpp): NAV_WAYPOINT (param1 hold
s, param2 acceptance radius, 0: NAV_ACC_RAD; param4 yaw deg, NaN: toward the waypoint as
MPC_YAW_MODE 0), NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH;
DO_CHANGE_SPEED (param2 m/s > 0: the horizontal speed limit until the mission ends) and
DO_LAND_START (the landing sequence's marker) are done at once, other commands are skipped with
a notice, and each of these non-navigation items is reported reached as PX4 does. An item is
reached within its acceptance radius horizontally and NAV_MC_ALT_RAD vertically (after its hold
time); then MissionReached and the next item. Started on the ground without a take-off item, the
vehicle first climbs vertically to the first item's altitude (at least MIS_TAKEOFF_ALT). After
the last item: Hold (or landed, if it landed)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from octo_sitl.autopilot import feasibility
from octo_sitl.autopilot.interface import FlightMode, MissionItem, MissionReached, StatusText
from octo_sitl.autopilot.navigation.base import (
    SEV_INFO,
    SEV_NOTICE,
    NavigationMode,
    at,
    cruise_speed,
    reference_from_estimate,
)
from octo_sitl.autopilot.navigation.rtl import Rtl, RtlContext
from octo_sitl.autopilot.navigation.trajectory import L_VXY, R_P, R_PSI, T_DESCEND, T_GOTO

# MAV_CMD used in missions
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_COMMANDS = (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
                NAV_TAKEOFF)
DO_CHANGE_SPEED = 178
DO_LAND_START = 189

# MAV_FRAME
FRAME_GLOBAL = (0, 5)  # altitude AMSL
FRAME_GLOBAL_RELATIVE = (3, 6, 10, 11)  # altitude above home (terrain frames treated alike)
FRAME_LOCAL_NED = (1, 7)  # x, y in m * 1e4 (MISSION_ITEM_INT), z down
FRAME_MISSION = 2


@dataclass
class NavTarget:
    """Where a mission item wants the vehicle (local NED from home) and how to accept it."""

    seq: int
    command: int
    position: tuple[float, float, float] | None  # m, None: no position (RTL)
    radius: float  # m
    hold: float  # s
    yaw: float | None  # rad


class MissionContext(RtlContext, Protocol):
    mission_items: list[MissionItem]
    mission_current: int
    dist_1wp: float  # m, MIS_DIST_1WP
    takeoff_land_req: int  # MIS_TKO_LAND_REQ


class Mission(NavigationMode):
    """Fly the stored mission from `mission_current`; its item state is kept here."""

    def __init__(self) -> None:
        self.nav: NavTarget | None = None  # the item being flown
        self.reached_since_us: int | None = None  # sim time the item was first within reach
        self.climb_first = False  # started on the ground: vertical climb before the item
        self.rtl = Rtl()

    def on_activation(self, ctx: MissionContext) -> None:  # type: ignore[override]
        if ctx.mission_current < 0 or ctx.mission_current >= len(ctx.mission_items):
            ctx.mission_current = 0
        self.climb_first = False
        ctx.lim[L_VXY] = cruise_speed(ctx)  # until a DO_CHANGE_SPEED
        self.load_item(ctx)

    def item_target(self, ctx: MissionContext, it: MissionItem) -> NavTarget:
        """The local target of a mission item (lat/lon 0 = here, as PX4 for takeoff/land)."""
        here = ctx.est.position
        pos: tuple[float, float, float] | None = None
        if it.command != NAV_RETURN_TO_LAUNCH:
            if it.frame in FRAME_LOCAL_NED:
                n, e, d = it.x * 1e-4, it.y * 1e-4, it.z
            else:
                proj = ctx.est.projection
                assert proj is not None and ctx.est.home is not None
                if it.x == 0 and it.y == 0:
                    n, e = here[0], here[1]
                else:
                    n, e, _ = proj.to_ned(it.x * 1e-7, it.y * 1e-7, ctx.est.home.altitude_m)
                if it.frame in FRAME_GLOBAL:
                    d = -(it.z - ctx.est.home.altitude_m)
                else:
                    d = -it.z
            pos = (n, e, d)
        radius = it.param2 if (it.command == NAV_WAYPOINT and it.param2 > 0) else ctx.acc_rad
        hold = it.param1 if it.command in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
        yaw = math.radians(it.param4) if math.isfinite(it.param4) else None
        return NavTarget(it.seq, it.command, pos, radius, max(0.0, hold), yaw)

    def load_item(self, ctx: MissionContext) -> None:
        """Do the non-navigation items (each reported reached, as PX4's mission.cpp does), then
        fly to the current one (mission complete at the end)."""
        items = ctx.mission_items
        while 0 <= ctx.mission_current < len(items) and \
                items[ctx.mission_current].command not in NAV_COMMANDS:
            it = items[ctx.mission_current]
            if it.command == DO_CHANGE_SPEED:
                if math.isfinite(it.param2) and it.param2 > 0:
                    ctx.lim[L_VXY] = cruise_speed(ctx, it.param2)
            elif it.command != DO_LAND_START:
                ctx.emit(StatusText(SEV_NOTICE, f"Mission item {it.seq}: command "
                                                f"{it.command} not supported, skipped"))
            ctx.emit(MissionReached(it.seq))
            ctx.mission_current += 1
        if ctx.mission_current >= len(items):
            self._done(ctx)
            return
        nav = self.item_target(ctx, items[ctx.mission_current])
        self.nav = nav
        self.reached_since_us = None
        if nav.yaw is not None:
            ctx.tpsi = nav.yaw
        if nav.command == NAV_RETURN_TO_LAUNCH:
            # PX4 v1.15 (measured on v1.15.4, test_autopilot_core.py): the item hands over to
            # the Return mode (mission_block.cpp issue_command -> Commander: AUTO.RTL); it is
            # never reported reached and stays the mission's current item
            self.nav = None
            ctx.mode = FlightMode.AUTO_RTL
            self.rtl.on_activation(ctx)
            return
        if ctx.landed:
            reference_from_estimate(ctx)
            ctx.tpsi = ctx.r[R_PSI] if nav.yaw is None else nav.yaw
        assert nav.position is not None
        if nav.command == NAV_LAND:
            ctx.phase = "approach"
            ctx.tp[0], ctx.tp[1] = nav.position[0], nav.position[1]
            ctx.tp[2] = ctx.r[R_P + 2]
            ctx.tmode = T_GOTO
            return
        if ctx.landed and nav.command != NAV_TAKEOFF:
            # climb vertically first
            self.climb_first = True
            ctx.phase = "takeoff"
            ctx.tp[0], ctx.tp[1] = ctx.r[R_P], ctx.r[R_P + 1]
            ctx.tp[2] = min(nav.position[2], -ctx.takeoff_alt)
            ctx.tmode = T_GOTO
            return
        if nav.command == NAV_TAKEOFF:
            ctx.tp[0], ctx.tp[1] = ctx.r[R_P], ctx.r[R_P + 1]
            ctx.tp[2] = nav.position[2]
            ctx.phase = "takeoff"
        else:
            ctx.tp[:] = nav.position
            ctx.phase = "waypoint"
        ctx.tmode = T_GOTO
        ctx.z_floor = math.nan

    def _done(self, ctx: MissionContext) -> None:
        self.nav = None
        ctx.lim[L_VXY] = ctx.p.get("MPC_XY_VEL_MAX")  # DO_CHANGE_SPEED ends with it
        ctx.mission_current = len(ctx.mission_items) - 1 if ctx.mission_items else -1
        ctx.emit(StatusText(SEV_INFO, "Mission finished"))
        if ctx.landed or ctx.phase == "land":
            return
        ctx.mode = FlightMode.AUTO_LOITER
        ctx.phase = ""
        ctx.tmode = T_GOTO  # hold the last target

    def step(self, ctx: MissionContext, dt: float) -> bool:  # type: ignore[override]
        """Advance through the items; True when the mission has no item left to fly."""
        nav = self.nav
        if nav is None:
            return True
        if self.climb_first:
            if at(ctx, ctx.tp, 0.5, ctx.alt_rad):
                self.climb_first = False
                self.load_item(ctx)
            return False
        if nav.command == NAV_LAND:
            if ctx.phase == "approach" and nav.yaw is None:
                heading_to_target(ctx, nav.radius)
            if ctx.phase == "approach" and at(ctx, ctx.tp, nav.radius, 1e9):
                ctx.phase = "land"
                ctx.tmode = T_DESCEND
            if ctx.phase == "landed":
                self._reached(ctx, nav)
            return False
        assert nav.position is not None
        if nav.yaw is None and ctx.phase == "waypoint":
            heading_to_target(ctx, nav.radius)
        if not at(ctx, ctx.tp, nav.radius, ctx.alt_rad):
            self.reached_since_us = None
            return False
        if self.reached_since_us is None:
            self.reached_since_us = ctx.now_us
        if nav.command == NAV_LOITER_UNLIM:
            return False
        if (ctx.now_us - self.reached_since_us) * 1e-6 >= nav.hold:
            self._reached(ctx, nav)
        return False

    def _reached(self, ctx: MissionContext, nav: NavTarget) -> None:
        ctx.emit(MissionReached(nav.seq))
        ctx.mission_current += 1
        self.load_item(ctx)


def heading_to_target(ctx: MissionContext, radius: float) -> None:
    """An item without a yaw (param4 NaN): head toward the target while farther than its
    acceptance radius, then keep the heading (PX4 v1.15 FlightTaskAuto.cpp
    _set_heading_from_mode, MPC_YAW_MODE 0 "towards waypoint", the default; the slew is
    MPC_YAWRAUTO_MAX's)."""
    p = ctx.est.position
    dn, de = ctx.tp[0] - p[0], ctx.tp[1] - p[1]
    if dn * dn + de * de > radius * radius:
        ctx.tpsi = math.atan2(de, dn)


def infeasible(ctx: MissionContext) -> str:
    """PX4's feasibility verdict (feasibility.py) on the stored mission ("" when it may start)."""
    items = ctx.mission_items
    if not items:
        return "Mission denied: no mission"
    home = ctx.est.home
    proj = ctx.est.projection

    def distance(it: MissionItem) -> float:
        if it.frame in FRAME_LOCAL_NED:
            return math.hypot(it.x * 1e-4, it.y * 1e-4)
        if proj is None or home is None:
            return 0.0
        n, e, _ = proj.to_ned(it.x * 1e-7, it.y * 1e-7, home.altitude_m)
        return math.hypot(n, e)
    return feasibility.check(items, landed=ctx.landed,
                             home_alt=home.altitude_m if home is not None else 0.0,
                             acc_rad=ctx.acc_rad, dist_1wp=ctx.dist_1wp,
                             takeoff_land_req=ctx.takeoff_land_req,
                             distance_from_home=distance)


def rejected(items: list[MissionItem]) -> str:
    """Why an uploaded mission is rejected ("" when it is stored)."""
    for i, it in enumerate(items):
        if it.seq != i:
            return f"Mission rejected: item {i} has seq {it.seq}"
        if it.command in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_LAND,
                          NAV_TAKEOFF):
            if it.frame not in (*FRAME_GLOBAL, *FRAME_GLOBAL_RELATIVE, *FRAME_LOCAL_NED):
                return f"Mission rejected: item {i}: frame {it.frame} not supported"
            if not math.isfinite(it.z):
                return f"Mission rejected: item {i}: altitude NaN"
    return ""
