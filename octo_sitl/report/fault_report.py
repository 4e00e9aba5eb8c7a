"""Figures of a flight with rotor faults: tracking RMSE per axis and the touchdown (speed and
tilt at the first ground contact after a time), from the log alone (SI, NED: altitude = -z)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.log import FlightLog

GROUND_Z_M = -1e-3  # a row with z above this (NED) is on the ground


@dataclass(frozen=True)
class Touchdown:
    """First ground contact after `after` s: time (s), sink rate just before it (m/s, > 0
    downwards) and tilt (deg, from cos phi cos theta)."""

    time: float
    speed: float
    tilt_deg: float


def rmse(log: FlightLog) -> dict[str, float]:
    """Position RMSE against the logged references, m, per axis (NaN rows skipped)."""
    out = {}
    for a in "xyz":
        err = log[a] - log[f"{a}_ref"]
        out[a] = float(math.sqrt(np.nanmean(err**2))) if len(err) else math.nan
    return out


def touchdown(log: FlightLog, after: float) -> Touchdown | None:
    """The first row at or after `after` s with the vehicle airborne that is followed by one
    on the ground; None if it never came down."""
    t, z, vz = log["t"], log["z"], log["vz"]
    airborne = np.flatnonzero((t >= after) & (z < GROUND_Z_M))
    if not len(airborne):
        return None
    i0 = airborne[0]
    ground = np.flatnonzero(z[i0:] >= GROUND_Z_M)
    if not len(ground):
        return None
    j = i0 + ground[0]
    i = j - 1
    cos_tilt = math.cos(log["phi"][j]) * math.cos(log["theta"][j])
    return Touchdown(time=float(t[j]), speed=float(vz[i]),
                     tilt_deg=math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt)))))
