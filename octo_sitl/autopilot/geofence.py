"""The geofence of PX4 v1.15 (src/modules/navigator/geofence.cpp, mission_type 1 items):
polygon vertices (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION 5001 / _EXCLUSION 5002, param1 =
the polygon's vertex count) and circles (_CIRCLE_INCLUSION 5003 / _EXCLUSION 5004, param1 =
radius, m; 0 is stored, as PX4 v1.15.4 stores it, and contains nothing; NaN or negative is
refused, stricter than PX4). As PX4: the vehicle is inside when it is inside at least one
inclusion zone (when there are any) and inside no exclusion zone. A breach (going from inside to
outside) triggers GF_ACTION once: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate,
5 Land (PX4's values; default 2, Hold).

Zones are kept in local NED metres from home (converted once, when the fence is stored).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from octo_sitl.autopilot.interface import MissionItem

POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT = 5001, 5002, 5003, 5004
RETURN_POINT = 5000
GF_NONE, GF_WARN, GF_HOLD, GF_RETURN, GF_TERMINATE, GF_LAND = range(6)
GF_NAMES = ("none", "warning", "Hold", "Return", "Terminate", "Land")


@dataclass
class Geofence:
    """Inclusion/exclusion polygons and circles, NED (north, east) metres."""

    polygons: list[tuple[bool, list[tuple[float, float]]]] = field(default_factory=list)
    circles: list[tuple[bool, tuple[float, float], float]] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not self.polygons and not self.circles

    def inside(self, n: float, e: float) -> bool:
        """PX4's rule: in one inclusion zone at least (if there are any), in no exclusion."""
        any_inclusion = False
        in_inclusion = False
        for inclusion, pts in self.polygons:
            hit = _in_polygon(n, e, pts)
            if inclusion:
                any_inclusion = True
                in_inclusion |= hit
            elif hit:
                return False
        for inclusion, (cn, ce), r in self.circles:
            hit = r > 0 and math.hypot(n - cn, e - ce) <= r
            if inclusion:
                any_inclusion = True
                in_inclusion |= hit
            elif hit:
                return False
        return in_inclusion or not any_inclusion


def from_items(items: Sequence[MissionItem],
               to_ned: Callable[[MissionItem], tuple[float, float]]) -> Geofence:
    """The fence of uploaded items (ValueError with the reason for a malformed one)."""
    fence = Geofence()
    k = 0
    while k < len(items):
        it = items[k]
        if it.command in (POLY_IN, POLY_OUT):
            count = int(it.param1) if math.isfinite(it.param1) else 0
            if count < 3 or k + count > len(items):
                raise ValueError(f"fence item {it.seq}: polygon needs >= 3 vertices, "
                                 f"param1 = {it.param1:g}")
            pts = []
            for v in items[k:k + count]:
                if v.command != it.command:
                    raise ValueError(f"fence item {v.seq}: vertex of another polygon kind")
                pts.append(to_ned(v))
            fence.polygons.append((it.command == POLY_IN, pts))
            k += count
            continue
        if it.command in (CIRCLE_IN, CIRCLE_OUT):
            # PX4 v1.15.4 stores a zero radius (MAVSDK's geofence example uploads one at
            # 0, 0: measured) and accepts the upload; a zone that contains no point
            if not (math.isfinite(it.param1) and it.param1 >= 0):
                raise ValueError(f"fence item {it.seq}: circle radius {it.param1:g} m")
            fence.circles.append((it.command == CIRCLE_IN, to_ned(it), float(it.param1)))
        elif it.command != RETURN_POINT:
            raise ValueError(f"fence item {it.seq}: command {it.command} is no fence item")
        k += 1
    return fence


def _in_polygon(n: float, e: float, pts: list[tuple[float, float]]) -> bool:
    """Even-odd rule (PX4's geofence uses the same crossing test)."""
    inside = False
    j = len(pts) - 1
    for i in range(len(pts)):
        ni, ei = pts[i]
        nj, ej = pts[j]
        if (ei > e) != (ej > e) and n < (nj - ni) * (e - ei) / (ej - ei) + ni:
            inside = not inside
        j = i
    return inside
