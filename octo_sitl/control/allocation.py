"""Control allocation after a rotor failure: the Moore-Penrose inverse of C_A without the
failed rotors' columns (Eq. 10 on the remaining rotors, SPEC §2 geometry), with roll and
pitch kept before yaw when rotors saturate.

The nominal allocation (all eight rotors, plain clipping) stays `cascade.allocate`; once a
rotor is switched off in the controller parameters (`cascade.C_REALLOC`), `cascade.allocate`
hands over to `allocate_reduced` here. Units: u_k = omega_k^2 in (rad/s)^2, Gamma =
(f_T N, tau_phi, tau_theta, tau_psi N m).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


SINGULAR = 1e-9  # det(C_on C_on^T) / det(C_A C_A^T) below this: the rotors left cannot allocate


@nb.njit(**_JIT)
def remove_rotor(c_a, tail, pinv, k):
    """Switch rotor k (0-based) off and rebuild the reduced allocation from C_A (4 x 8) with
    the columns of every switched-off rotor zeroed (C_on). Returns True; False, with rotor k
    left on and the allocation unchanged, when the rotors left could not give thrust, roll,
    pitch and yaw independently (four named rotors in one of the octorotor's ten singular
    sets: a false detection cascade, or a fifth loss): the inverse would not exist, and the
    flight goes on with the allocation it has.

      pinv[:, 0:3] = P3 = pinv(rows f_T, tau_phi, tau_theta of C_on), 8 x 3 (min-norm, yaw free)
      pinv[:, 3]   = d  = pinv(C_on) e4, the pure-yaw direction (C_on d = (0, 0, 0, 1))
      tail[0:8]    = off mask (tail[k] = 1), tail[8:11] = y = (yaw row of C_on) P3

    so that P3 Gamma3 + d (tau_psi - y . Gamma3) = pinv(C_on)-exact Gamma when it fits.
    A^T (A A^T)^-1 is the Moore-Penrose inverse of a full-row-rank A (at least four rotors
    with independent effect must remain)."""
    n = c_a.shape[1]
    c = c_a.copy()
    for j in range(n):
        if tail[j] != 0.0 or j == k:
            for i in range(c.shape[0]):
                c[i, j] = 0.0
    # rank 4 (C_on C_on^T invertible) also gives the three rows of P3 their rank
    if np.linalg.det(c @ c.T) <= SINGULAR * np.linalg.det(c_a @ c_a.T):
        return False
    tail[k] = 1.0
    p4 = c.T @ np.linalg.inv(c @ c.T)
    c3 = np.ascontiguousarray(c[0:3, :])
    p3 = c3.T @ np.linalg.inv(c3 @ c3.T)
    for j in range(n):
        for i in range(3):
            pinv[j, i] = p3[j, i]
        pinv[j, 3] = p4[j, 3]
    for i in range(3):
        y = 0.0
        for j in range(n):
            y += c[3, j] * p3[j, i]
        tail[n + i] = y
    return True


@nb.njit(**_JIT)
def allocate_reduced(gamma, pinv, u_lo, u_hi, tail, w_cmd):
    """Allocation over the rotors still on (layout of `remove_rotor`), roll/pitch before yaw.

    u = u0 + a u_psi with u0 = P3 (f_T, tau_phi, tau_theta) (thrust, roll and pitch, whatever
    yaw torque y . Gamma3 it makes) and u_psi = d (tau_psi - y . Gamma3) (the yaw correction):
    a in [0, 1] is the largest share of the yaw correction that keeps every rotor inside
    [u_lo, u_hi] (a = 1: the exact pseudo-inverse solution; the yaw command is given up
    first). Then clipped. A rotor that is off is commanded to the minimum speed and not
    counted. Returns the number of rotors at a limit.
    """
    n = w_cmd.shape[0]
    dpsi = gamma[3] - (tail[n] * gamma[0] + tail[n + 1] * gamma[1] + tail[n + 2] * gamma[2])
    a = 1.0
    for k in range(n):
        if tail[k] != 0.0:
            continue
        u0 = pinv[k, 0] * gamma[0] + pinv[k, 1] * gamma[1] + pinv[k, 2] * gamma[2]
        uy = pinv[k, 3] * dpsi
        if u0 + uy > u_hi and uy > 0.0:
            a = min(a, max(0.0, (u_hi - u0) / uy))
        elif u0 + uy < u_lo and uy < 0.0:
            a = min(a, max(0.0, (u_lo - u0) / uy))
    n_sat = 0
    tol = 1e-9 * u_hi
    for k in range(n):
        if tail[k] != 0.0:
            w_cmd[k] = math.sqrt(u_lo)
            continue
        u = (pinv[k, 0] * gamma[0] + pinv[k, 1] * gamma[1] + pinv[k, 2] * gamma[2]
             + a * pinv[k, 3] * dpsi)
        if u <= u_lo + tol:
            u = u_lo
            n_sat += 1
        elif u >= u_hi - tol:
            u = u_hi
            n_sat += 1
        w_cmd[k] = math.sqrt(u)
    return n_sat
