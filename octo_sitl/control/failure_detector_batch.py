"""The failure detector's observer (control/failure_detector.py `detect`) over lanes of
vehicles, compiled: `detect(..., isolate=False, ...)` for LANES vehicles at once, BITWISE per
vehicle, in the lane blocks of control/cascade_batch.py (its rows K_DS, K_CA, K_DP, K_J and
the measurement, TRIG and W rows). Its one branch (on or near the ground: the observer is
reset) is a select. The isolation (on scheduling steps) is not here: the caller runs `detect`
itself on those steps. Frames NED / FRD, SI units, as failure_detector.py.
"""

from __future__ import annotations

import numba as nb

from octo_sitl.control import cascade_batch as cb
from octo_sitl.control import failure_detector as fd

LANES = cb.LANES
# ds entries held in the lanes (K_DS rows, in this order): all that detect reads or writes
# when it does not isolate.
_DS_FROM = (fd.S_INTEG, fd.S_INTEG + 1, fd.S_INTEG + 2, fd.S_R, fd.S_R + 1, fd.S_R + 2,
            fd.S_W, fd.S_W + 1, fd.S_W + 2, fd.S_W + 3, fd.S_W + 4, fd.S_W + 5, fd.S_W + 6,
            fd.S_W + 7, fd.S_CAND, fd.S_ON, fd.S_LINT, fd.S_LINT + 1, fd.S_LINT + 2,
            fd.S_LR, fd.S_LR + 1, fd.S_LR + 2)
Q_INTEG, Q_R, Q_W, Q_CAND, Q_ON, Q_LINT, Q_LR = 0, 3, 6, 14, 15, 16, 19
_DP_FROM = (fd.D_BLEND, fd.D_MASS, fd.D_MIN_ALT, fd.D_GAIN, fd.D_G)
assert len(_DS_FROM) == cb.N_DS and len(_DP_FROM) == cb.N_DP

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@nb.njit(inline="always", **_JIT)
def pack(b, c, ds, c_a, dp):
    """Lane c of block b := one vehicle's detector state ds, effectiveness c_a (4, 8) and
    parameters dp."""
    for i in range(cb.N_DS):
        b[(cb.K_DS + i) * LANES + c] = ds[_DS_FROM[i]]
    for i in range(4):
        for k in range(8):
            b[(cb.K_CA + 8 * i + k) * LANES + c] = c_a[i, k]
    for i in range(cb.N_DP):
        b[(cb.K_DP + i) * LANES + c] = dp[_DP_FROM[i]]


@nb.njit(inline="always", **_JIT)
def pack_ds(b, c, ds):
    """Lane c of block b's detector state := one vehicle's ds (after its `detect`)."""
    for i in range(cb.N_DS):
        b[(cb.K_DS + i) * LANES + c] = ds[_DS_FROM[i]]


@nb.njit(inline="always", **_JIT)
def unpack(b, c, ds):
    """One vehicle's ds := lane c's detector state."""
    for i in range(cb.N_DS):
        ds[_DS_FROM[i]] = b[(cb.K_DS + i) * LANES + c]


_M, _T, _W = cb.K_MEAS * LANES, cb.K_TRIG * LANES, cb.K_W * LANES
_S, _A, _D, _J = cb.K_DS * LANES, cb.K_CA * LANES, cb.K_DP * LANES, cb.K_J * LANES


@nb.njit(**_JIT)
def observe_lanes(b, dt):
    """failure_detector.detect(t, meas, w_cmd_prev, dt, False, c_a, inertia, dp, ds) on every
    lane of block b: the commands that acted over the last dt are the W rows, the rates the
    measurement's; updates the K_DS rows."""
    L = LANES
    for c in range(LANES):
        wp, wq, wr = b[_M + 9 * L + c], b[_M + 10 * L + c], b[_M + 11 * L + c]
        hx = b[_J + c] * wp + b[_J + L + c] * wq + b[_J + 2 * L + c] * wr
        hy = b[_J + 3 * L + c] * wp + b[_J + 4 * L + c] * wq + b[_J + 5 * L + c] * wr
        hz = b[_J + 6 * L + c] * wp + b[_J + 7 * L + c] * wq + b[_J + 8 * L + c] * wr
        blend = b[_D + cb.DP_BLEND * L + c]
        ft = tp = tq = tr = 0.0
        for k in range(8):
            q = _S + (Q_W + k) * L + c
            w = b[q] + blend * (b[_W + k * L + c] - b[q])
            b[q] = w
            u = w * w
            ft += b[_A + k * L + c] * u
            tp += b[_A + (8 + k) * L + c] * u
            tq += b[_A + (16 + k) * L + c] * u
            tr += b[_A + (24 + k) * L + c] * u
        m = b[_D + cb.DP_MASS * L + c]
        mvx, mvy, mvz = m * b[_M + 3 * L + c], m * b[_M + 4 * L + c], m * b[_M + 5 * L + c]
        low = -b[_M + 2 * L + c] < b[_D + cb.DP_MIN_ALT * L + c]
        reset = low | (b[_S + Q_ON * L + c] == 0.0)
        sphi, cphi = b[_T + cb.T_SIN_PHI * L + c], b[_T + cb.T_COS_PHI * L + c]
        sth, cth = b[_T + cb.T_SIN_THETA * L + c], b[_T + cb.T_COS_THETA * L + c]
        spsi, cpsi = b[_T + cb.T_SIN_PSI * L + c], b[_T + cb.T_COS_PSI * L + c]
        bx = cphi * sth * cpsi + sphi * spsi
        by = cphi * sth * spsi - sphi * cpsi
        bz = cphi * cth
        gain = b[_D + cb.DP_GAIN * L + c]
        i0 = b[_S + Q_INTEG * L + c] + (tp - (wq * hz - wr * hy) + b[_S + Q_R * L + c]) * dt
        i1 = (b[_S + (Q_INTEG + 1) * L + c]
              + (tq - (wr * hx - wp * hz) + b[_S + (Q_R + 1) * L + c]) * dt)
        i2 = (b[_S + (Q_INTEG + 2) * L + c]
              + (tr - (wp * hy - wq * hx) + b[_S + (Q_R + 2) * L + c]) * dt)
        rx = gain * (hx - i0)
        ry = gain * (hy - i1)
        rz = gain * (hz - i2)
        l0 = b[_S + Q_LINT * L + c] + (-ft * bx + b[_S + Q_LR * L + c]) * dt
        l1 = b[_S + (Q_LINT + 1) * L + c] + (-ft * by + b[_S + (Q_LR + 1) * L + c]) * dt
        l2 = (b[_S + (Q_LINT + 2) * L + c]
              + (-ft * bz + m * b[_D + cb.DP_G * L + c] + b[_S + (Q_LR + 2) * L + c]) * dt)
        fx = gain * (mvx - l0)
        fy = gain * (mvy - l1)
        fz = gain * (mvz - l2)
        b[_S + Q_INTEG * L + c] = hx if reset else i0
        b[_S + (Q_INTEG + 1) * L + c] = hy if reset else i1
        b[_S + (Q_INTEG + 2) * L + c] = hz if reset else i2
        b[_S + Q_R * L + c] = 0.0 if reset else rx
        b[_S + (Q_R + 1) * L + c] = 0.0 if reset else ry
        b[_S + (Q_R + 2) * L + c] = 0.0 if reset else rz
        b[_S + Q_LINT * L + c] = mvx if reset else l0
        b[_S + (Q_LINT + 1) * L + c] = mvy if reset else l1
        b[_S + (Q_LINT + 2) * L + c] = mvz if reset else l2
        b[_S + Q_LR * L + c] = 0.0 if reset else fx
        b[_S + (Q_LR + 1) * L + c] = 0.0 if reset else fy
        b[_S + (Q_LR + 2) * L + c] = 0.0 if reset else fz
        cand = b[_S + Q_CAND * L + c]
        b[_S + Q_CAND * L + c] = 0.0 if reset else cand
        on = b[_S + Q_ON * L + c]
        b[_S + Q_ON * L + c] = (0.0 if low else 1.0) if reset else on
