"""The paper's PIV laws and allocation (control/cascade.py) over lanes of vehicles, compiled:
`position_control` -> `attitude_control` of cascade.py for LANES vehicles at once, BITWISE as
cascade.py computes them per vehicle, on a control step without gain scheduling and with the
full allocation (no rotor switched off). Issue 15's batched kernel, docs/swarm.md 'Speed'.

The vehicles' inputs and state sit in one flat block of rows of LANES float64 (structure of
arrays, one lane per vehicle; row r at r * LANES, compile-time offsets, so that the compiler
proves the rows apart and runs the lane loop as SIMD, as physics/dynamics_batch.py does). The
same IEEE operations in the same order as cascade.py (no fastmath: no reassociation, no fused
multiply-add); its branches as selects that keep the same float. The libm calls (sin, cos of
the Euler angles, the two angle wraps, the command disturbance's exp) are not in the lane
loop: the caller evaluates them per vehicle with the same functions and puts them in the
TRIG rows, so they stay exact.

What this does not cover, the caller flies with cascade.py itself: fuzzy scheduling steps, a
reduced allocation after a rotor failure (C_REALLOC), a body-rate setpoint (AS_RATES_ONLY).
Frames NED / FRD, SI units, as cascade.py.
"""

from __future__ import annotations

import math

import numba as nb

from octo_sitl.control import cascade as ctl
from octo_sitl.control import fuzzy_batch as fzb

LANES = 8  # one AVX-512 register of float64

# Rows of a block (each LANES wide).
K_MEAS = 0  # 12: cascade's meas (x, y, z, vx, vy, vz, phi, theta, psi, p, q, r)
K_REF = 12  # 7: ref (x, y, z, psi, vx, vy, vz)
K_INTEG = 19  # ctl.N_INTEG: the controller state `integ` (in and out)
K_GAIN = K_INTEG + ctl.N_INTEG  # 18: gains (6, 3) row-major
K_CP = K_GAIN + 18  # the controller parameters the laws read, in CP_* order
CP_MASS, CP_G, CP_FZ_LO, CP_FZ_HI, CP_TAU_LO, CP_TAU_HI, CP_TILT, CP_MIN_COS = range(8)
CP_U_MIN, CP_U_MAX, CP_NAV_SIGN, CP_SCHED_TAU, CP_FUZZY, CP_SCHED_INPUT = 8, 9, 10, 11, 12, 13
N_CP = 14
_CP_FROM = (ctl.C_MASS, ctl.C_G, ctl.C_FZ_LO, ctl.C_FZ_HI, ctl.C_TAU_LO, ctl.C_TAU_HI,
            ctl.C_TILT_MAX, ctl.C_MIN_COS, ctl.C_U_MIN, ctl.C_U_MAX, ctl.C_NAV_SIGN,
            ctl.C_SCHED_TAU, ctl.C_FUZZY, ctl.C_SCHED_INPUT)
K_PINV = K_CP + N_CP  # 32: pinv (8, 4) row-major
K_TRIG = K_PINV + 32  # the per-vehicle libm results, in T_* order
T_SIN_PSI, T_COS_PSI, T_COS_PHI, T_COS_THETA = 0, 1, 2, 3
T_WRAP_DPSI = 4  # _wrap_pi(ref psi - integ[I_PREV_SP + 2]): the yaw setpoint's step
T_E_PSI = 5  # _wrap_pi(ref psi - psi): the yaw error
T_DIST = 6  # the roll disturbance placed in the command at t (0 when not), N m
T_SIN_PHI, T_SIN_THETA = 7, 8
N_TRIG = 9
K_W = K_TRIG + N_TRIG  # 8: rotor speed commands, rad/s (in: last applied, for the detector; out)
K_GAMMA = K_W + 8  # 4 out: f_T, tau_phi, tau_theta, tau_psi
K_NSAT = K_GAMMA + 4  # 1 out: rotors at a limit
# The failure detector's observer (control/failure_detector_batch.py).
K_DS = K_NSAT + 1  # its state, the ds entries in _DS_FROM order
N_DS = 22
K_CA = K_DS + N_DS  # 32: effectiveness C_A (4, 8) row-major
K_DP = K_CA + 32  # its parameters in DP_* order
DP_BLEND, DP_MASS, DP_MIN_ALT, DP_GAIN, DP_G = range(5)
N_DP = 5
K_J = K_DP + N_DP  # 9: the inertia (3, 3) row-major, kg m^2
# Scheduling steps (`control_lanes_sched`): the six systems' signed inputs in fuzzy.SYSTEMS
# order (errors, then rate errors), and the attitude setpoint of the position law (out: the
# log's phi_d, theta_d; f_T).
K_FZ_E = K_J + 9  # 6
K_FZ_R = K_FZ_E + 6  # 6
K_PHI_D, K_THETA_D, K_FT = K_FZ_R + 6, K_FZ_R + 7, K_FZ_R + 8
K_FZ_LAST = K_FT + 1  # 18: the rule strengths each system's gains came from (NaN: none)
N_ROWS = K_FZ_LAST + 18
BLOCK = N_ROWS * LANES

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@nb.njit(inline="always", **_JIT)
def _sat(v, lo, hi):
    """cascade._sat."""
    return lo if v < lo else (hi if v > hi else v)


@nb.njit(inline="always", **_JIT)
def pack_params(b, c, cp, pinv):
    """Lane c of block b := the controller parameters cp (N_CPARAMS) and allocation pinv (8, 4)
    of one vehicle (row views are not taken: index the caller's arrays)."""
    for i in range(N_CP):
        b[(K_CP + i) * LANES + c] = cp[_CP_FROM[i]]
    for k in range(8):
        for i in range(4):
            b[(K_PINV + 4 * k + i) * LANES + c] = pinv[k, i]


_M, _R, _I, _G = K_MEAS * LANES, K_REF * LANES, K_INTEG * LANES, K_GAIN * LANES
_C, _P, _T = K_CP * LANES, K_PINV * LANES, K_TRIG * LANES
_W, _GM, _NS = K_W * LANES, K_GAMMA * LANES, K_NSAT * LANES


_FE, _FR = K_FZ_E * LANES, K_FZ_R * LANES


@nb.njit(inline="always", **_JIT)
def _position_lane(b, c, dt):
    """cascade.position_control (gains as they are) and cascade._schedule_rates (rates_only
    False) of lane c: updates its x, y, z integrators and scheduler rate state; returns
    (phi_d, theta_d, f_T)."""
    L = LANES
    x, y, z = b[_M + c], b[_M + L + c], b[_M + 2 * L + c]
    vx, vy, vz = b[_M + 3 * L + c], b[_M + 4 * L + c], b[_M + 5 * L + c]
    ex, ey, ez = b[_R + c] - x, b[_R + L + c] - y, b[_R + 2 * L + c] - z
    evx = b[_R + 4 * L + c] - vx
    evy = b[_R + 5 * L + c] - vy
    evz = b[_R + 6 * L + c] - vz
    i_x, i_y, i_z = b[_I + c], b[_I + L + c], b[_I + 2 * L + c]
    fx = b[_G + c] * ex + b[_G + L + c] * evx + i_x
    fy = b[_G + 3 * L + c] * ey + b[_G + 4 * L + c] * evy + i_y
    fz = b[_G + 6 * L + c] * ez + b[_G + 7 * L + c] * evz + i_z
    sg = b[_C + CP_NAV_SIGN * L + c]
    s_psi, c_psi = b[_T + T_SIN_PSI * L + c], b[_T + T_COS_PSI * L + c]
    phi_d_raw = sg * (-fx * s_psi + fy * c_psi)
    theta_d_raw = sg * (-fx * c_psi - fy * s_psi)
    tilt = b[_C + CP_TILT * L + c]
    phi_d = _sat(phi_d_raw, -tilt, tilt)
    theta_d = _sat(theta_d_raw, -tilt, tilt)
    tilt_limited = (phi_d != phi_d_raw) | (theta_d != theta_d_raw)
    fz_sat = _sat(fz, b[_C + CP_FZ_LO * L + c], b[_C + CP_FZ_HI * L + c])
    cc = max(b[_T + T_COS_PHI * L + c] * b[_T + T_COS_THETA * L + c],
             b[_C + CP_MIN_COS * L + c])
    f_t = max((b[_C + CP_MASS * L + c] * b[_C + CP_G * L + c] - fz_sat) / cc, 0.0)
    rotors_sat = b[_I + ctl.I_ROTOR_SAT * L + c] > 0.0
    hold_x = tilt_limited & (ex * fx > 0.0)
    b[_I + c] = i_x if hold_x else i_x + b[_G + 2 * L + c] * ex * dt
    hold_y = tilt_limited & (ey * fy > 0.0)
    b[_I + L + c] = i_y if hold_y else i_y + b[_G + 5 * L + c] * ey * dt
    hold_z = ((fz_sat != fz) & (ez * fz > 0.0)) | (rotors_sat & (ez * fz > 0.0))
    b[_I + 2 * L + c] = i_z if hold_z else i_z + b[_G + 8 * L + c] * ez * dt
    psi_d = b[_R + 3 * L + c]

    # cascade._schedule_rates (rates_only False).
    tau = b[_C + CP_SCHED_TAU * L + c]
    a = dt / (tau + dt) if tau > 0.0 else 1.0
    r_init = b[_I + ctl.I_RATE_INIT * L + c]
    first = r_init == 0.0
    no_prev = r_init != 1.0
    for i in range(3):
        sp = phi_d if i == 0 else (theta_d if i == 1 else psi_d)
        d = sp - b[_I + (ctl.I_PREV_SP + i) * L + c]
        d = b[_T + T_WRAP_DPSI * L + c] if i == 2 else d
        ref = 0.0 if no_prev else d / dt
        b[_I + (ctl.I_PREV_SP + i) * L + c] = sp
        e_rate = ref - b[_M + (9 + i) * L + c]
        old = b[_I + (ctl.I_SCHED_RATE + i) * L + c]
        b[_I + (ctl.I_SCHED_RATE + i) * L + c] = (e_rate if first
                                                  else old + a * (e_rate - old))
    b[_I + ctl.I_RATE_INIT * L + c] = 1.0
    return phi_d, theta_d, f_t


@nb.njit(inline="always", **_JIT)
def _attitude_lane(b, c, dt, phi_d, theta_d, f_t):
    """cascade.attitude_control after _schedule_rates (gains as they are, the full
    allocation) of lane c: writes its W, GAMMA, NSAT rows and attitude integrators."""
    L = LANES
    phi, theta = b[_M + 6 * L + c], b[_M + 7 * L + c]
    ep = 0.0 - b[_M + 9 * L + c]
    eq = 0.0 - b[_M + 10 * L + c]
    er = 0.0 - b[_M + 11 * L + c]
    e_phi = phi_d - phi
    e_theta = theta_d - theta
    e_psi = b[_T + T_E_PSI * L + c]
    t_lo, t_hi = b[_C + CP_TAU_LO * L + c], b[_C + CP_TAU_HI * L + c]
    i_r, i_p, i_w = b[_I + 3 * L + c], b[_I + 4 * L + c], b[_I + 5 * L + c]
    tau_phi = b[_G + 9 * L + c] * e_phi + b[_G + 10 * L + c] * ep + 1.0 * i_r
    tau_theta = b[_G + 12 * L + c] * e_theta + b[_G + 13 * L + c] * eq + 1.0 * i_p
    tau_psi = b[_G + 15 * L + c] * e_psi + b[_G + 16 * L + c] * er + 1.0 * i_w
    tau_phi_sat = _sat(tau_phi, t_lo, t_hi)
    tau_theta_sat = _sat(tau_theta, t_lo, t_hi)
    tau_psi_sat = _sat(tau_psi, t_lo, t_hi)
    g0 = f_t
    g1 = _sat(tau_phi_sat + b[_T + T_DIST * L + c], t_lo, t_hi)
    g2 = tau_theta_sat
    g3 = tau_psi_sat
    b[_GM + c] = g0
    b[_GM + L + c] = g1
    b[_GM + 2 * L + c] = g2
    b[_GM + 3 * L + c] = g3

    # cascade.allocate (the full allocation).
    u_lo, u_hi = b[_C + CP_U_MIN * L + c], b[_C + CP_U_MAX * L + c]
    n_sat = 0.0
    for k in range(8):
        p0 = _P + 4 * k * L + c
        u = (b[p0] * g0 + b[p0 + L] * g1 + b[p0 + 2 * L] * g2 + b[p0 + 3 * L] * g3)
        lo = u <= u_lo
        hi = (not lo) & (u >= u_hi)
        u = u_lo if lo else (u_hi if hi else u)
        n_sat += 1.0 if lo | hi else 0.0
        b[_W + k * L + c] = math.sqrt(u)
    rotors_sat2 = n_sat > 0.0
    hold_r = ((tau_phi_sat != tau_phi) | rotors_sat2) & (e_phi * tau_phi > 0.0)
    b[_I + 3 * L + c] = i_r if hold_r else i_r + b[_G + 11 * L + c] * e_phi * dt
    hold_p = ((tau_theta_sat != tau_theta) | rotors_sat2) & (e_theta * tau_theta > 0.0)
    b[_I + 4 * L + c] = i_p if hold_p else i_p + b[_G + 14 * L + c] * e_theta * dt
    hold_w = ((tau_psi_sat != tau_psi) | rotors_sat2) & (e_psi * tau_psi > 0.0)
    b[_I + 5 * L + c] = i_w if hold_w else i_w + b[_G + 17 * L + c] * e_psi * dt
    b[_I + ctl.I_ROTOR_SAT * L + c] = n_sat
    b[_NS + c] = n_sat


@nb.njit(**_JIT)
def control_lanes(b, dt):
    """cascade.position_control then cascade.attitude_control (do_schedule False, no
    reallocation, attitude setpoint mode) of every lane of block b with control period dt (s):
    updates the INTEG rows, writes the W (w_cmd), GAMMA and NSAT rows."""
    for c in range(LANES):
        phi_d, theta_d, f_t = _position_lane(b, c, dt)
        _attitude_lane(b, c, dt, phi_d, theta_d, f_t)


@nb.njit(**_JIT)
def control_lanes_sched(b, dt, n_lanes, fz_in, fz_out, rules, in_max, wk):
    """As `control_lanes` on a scheduling step (do_schedule True): the lanes whose CP_FUZZY
    row is not 0 re-schedule their gains with the six systems of control/fuzzy.py (over the
    lanes: control/fuzzy_batch.py) from this step's errors, where cascade.py does: x, y, z
    before the position law, roll, pitch, yaw after _schedule_rates. Also writes the
    PHI_D, THETA_D rows (the log's attitude setpoint). A system whose rule strengths are
    bitwise the last ones keeps its gains (fuzzy_batch.schedule_lanes' k_last: FZ_LAST rows,
    NaN after packing). `wk`: fuzzy_batch.N_WORK scratch."""
    L = LANES
    for c in range(LANES):
        for a in range(3):
            b[_FE + a * L + c] = b[_R + a * L + c] - b[_M + a * L + c]
            b[_FR + a * L + c] = b[_R + (4 + a) * L + c] - b[_M + (3 + a) * L + c]
    for a in range(3):
        fzb.schedule_lanes(fz_in[a], fz_out[a], rules, in_max[a], b, K_FZ_E + a, K_FZ_R + a,
                           K_GAIN + 3 * a, K_CP + CP_FUZZY, n_lanes, wk,
                           K_FZ_LAST + 3 * a)
    for c in range(LANES):
        phi_d, theta_d, f_t = _position_lane(b, c, dt)
        b[K_PHI_D * L + c] = phi_d
        b[K_THETA_D * L + c] = theta_d
        b[K_FT * L + c] = f_t
        b[_FE + 3 * L + c] = phi_d - b[_M + 6 * L + c]
        b[_FE + 4 * L + c] = theta_d - b[_M + 7 * L + c]
        b[_FE + 5 * L + c] = b[_T + T_E_PSI * L + c]
        paper = b[_C + CP_SCHED_INPUT * L + c] == ctl.SCHED_RATE_ERROR
        for i in range(3):
            b[_FR + (3 + i) * L + c] = (0.0 - b[_M + (9 + i) * L + c] if paper
                                        else b[_I + (ctl.I_SCHED_RATE + i) * L + c])
    for a in range(3, 6):
        fzb.schedule_lanes(fz_in[a], fz_out[a], rules, in_max[a], b, K_FZ_E + a, K_FZ_R + a,
                           K_GAIN + 3 * a, K_CP + CP_FUZZY, n_lanes, wk,
                           K_FZ_LAST + 3 * a)
    for c in range(LANES):
        _attitude_lane(b, c, dt, b[K_PHI_D * L + c], b[K_THETA_D * L + c], b[K_FT * L + c])
