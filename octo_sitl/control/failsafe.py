"""The reaction to rotor failures beyond what reallocation can fly: land where you are.

Like PX4's COM_ACT_FAIL_ACT = 2 (Land) on an actuator failure (src/modules/commander/
Commander.cpp, v1.15), once the failure detector has named `LAND_AFTER` rotors the position
references are replaced: x and y held where the vehicle was, z descending at LAND_SPEED_M_S
until LAND_PUSH_M below the ground, so that the vehicle settles on it and stays there (the yaw
reference is kept). With two rotors of the same spin lost the yaw torque cannot be balanced
and the vehicle spins up: landing at once is the only safe reaction. Frames NED, SI.

State `fs` (N_FS): F_T0 (time the landing began, s; NaN: not landing), F_X, F_Y, F_Z (m).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

LAND_AFTER = 2  # rotors named
LAND_SPEED_M_S = 0.5
LAND_PUSH_M = 0.3

F_T0, F_X, F_Y, F_Z = 0, 1, 2, 3
N_FS = 4

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


def failsafe_state() -> np.ndarray:
    """A fresh (not landing) state."""
    return np.array([math.nan, 0.0, 0.0, 0.0])


@nb.njit(**_JIT)
def land_reference(t, n_named, meas, ref, fs):
    """Override `ref` (x, y, z, psi, vx, vy, vz) with the landing once `n_named` >=
    LAND_AFTER. Returns True while landing."""
    if math.isnan(fs[F_T0]):
        if n_named < LAND_AFTER:
            return False
        fs[F_T0] = t
        fs[F_X], fs[F_Y], fs[F_Z] = meas[0], meas[1], meas[2]
    z = fs[F_Z] + LAND_SPEED_M_S * (t - fs[F_T0])
    ref[0], ref[1] = fs[F_X], fs[F_Y]
    ref[4] = ref[5] = 0.0
    if z < LAND_PUSH_M:
        ref[2], ref[6] = z, LAND_SPEED_M_S
    else:
        ref[2], ref[6] = LAND_PUSH_M, 0.0
    return True
