"""Return-to-launch geometry of PX4 v1.15 (src/modules/navigator/rtl.cpp
`calculate_return_alt_from_cone_half_angle`, rtl_direct.cpp): the destination is the closest
of home and the rally points; the return altitude above it is

- 2 x the horizontal distance when within NAV_ACC_RAD of it,
- else RTL_RETURN_ALT, lowered to distance / tan(RTL_CONE_ANG) within RTL_MIN_DIST of it,
  and at least 2 x NAV_ACC_RAD,
- never below the current altitude (the vehicle does not descend to return);

after the return it descends to min(RTL_DESCEND_ALT, return altitude) above the destination,
then lands. Local NED metres from home, altitudes positive up.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def destination(position: Sequence[float],
                rally: Sequence[tuple[float, float, float]]) -> tuple[float, float, float]:
    """The closest (horizontally) of home (0, 0, 0) and the rally points (NED)."""
    best = (0.0, 0.0, 0.0)
    best_d = math.hypot(position[0], position[1])
    for p in rally:
        d = math.hypot(position[0] - p[0], position[1] - p[1])
        if d < best_d:
            best, best_d = p, d
    return best


def return_altitude(distance: float, current_alt: float, return_alt: float, acc_rad: float,
                    min_dist: float, cone_deg: float) -> float:
    """The altitude above the destination to fly back at, m (`distance`: horizontal, m;
    `current_alt`: the vehicle's altitude above the destination, m)."""
    if distance <= acc_rad:
        alt = 2.0 * distance
    else:
        alt = return_alt
        if distance <= min_dist:
            cone = math.radians(min(89.0, max(1.0, cone_deg)))
            alt = min(distance / math.tan(cone), alt)
        alt = max(alt, 2.0 * acc_rad)
    return max(alt, current_alt)
