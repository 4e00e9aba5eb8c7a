"""The geofence check and the fence/rally items (PX4 v1.15 navigator geofence.cpp,
navigator_main.cpp geofence_breach_check): the fence (`autopilot.geofence`, mission type 1) is
tested at 10 Hz in the air on the predicted stopping point (GF_PREDICT, braking at
MPC_ACC_HOR); the reaction (GF_ACTION) is the commander's. Rally points (mission type 2) are
RTL destinations. Positions local NED from home, m."""

from __future__ import annotations

import math
from typing import Protocol

from octo_sitl.autopilot import geofence
from octo_sitl.autopilot.estimator import Estimator
from octo_sitl.autopilot.interface import MissionItem
from octo_sitl.autopilot.navigation.base import NavContext
from octo_sitl.autopilot.navigation.mission import FRAME_GLOBAL, FRAME_LOCAL_NED
from octo_sitl.autopilot.navigation.trajectory import L_AXY


class FenceContext(NavContext, Protocol):
    fence: geofence.Geofence
    _fence_inside: bool
    _fence_countdown: int  # control steps to the next check


def item_ned(est: Estimator, it: MissionItem) -> tuple[float, float, float]:
    """A fence or rally item's position, local NED from home (altitude per frame)."""
    if it.frame in FRAME_LOCAL_NED:
        return it.x * 1e-4, it.y * 1e-4, it.z
    proj, home = est.projection, est.home
    if proj is None or home is None:
        raise ValueError("no home position yet")
    n, e, _ = proj.to_ned(it.x * 1e-7, it.y * 1e-7, home.altitude_m)
    d = -(it.z - home.altitude_m) if it.frame in FRAME_GLOBAL else -it.z
    return n, e, d


def breached(c: FenceContext) -> bool:
    """At 10 Hz in the air: True when the vehicle has just left the fence (GF_PREDICT)."""
    c._fence_countdown -= 1
    if c._fence_countdown > 0 or c.fence.empty or c.landed:
        return False
    c._fence_countdown = 25
    p, v = c.est.position, c.est.velocity
    # GF_PREDICT (PX4's default): test where the vehicle would stop, braking at MPC_ACC_HOR
    k = math.hypot(v[0], v[1]) / (2.0 * max(c.lim[L_AXY], 0.1))
    inside = c.fence.inside(p[0] + v[0] * k, p[1] + v[1] * k)
    breach = c._fence_inside and not inside
    c._fence_inside = inside
    return breach
