"""One physics step of many vehicles at once: dynamics.py's classical RK4, vectorised across
vehicles (issue 15's batched kernel, docs/swarm.md 'Speed'), compiled.

`physics_batch` advances every vehicle listed in `idx` by one step of dt, BITWISE as
`dynamics.physics_steps(t, s[v], w[v], dt, 1, ...)` would: the same IEEE operations in the
same order (no fastmath, so no reassociation and no fused multiply-add), per vehicle. What
differs is the layout: the states, rotor commands and the parameters the derivative reads
are copied into structure-of-arrays blocks of LANES vehicles (`scratch`, one lane per
vehicle) and the four derivative evaluations and the RK4 combinations loop over the lanes
innermost, so that the compiler runs several vehicles per SIMD instruction (AVX-512 on this
machine: 8 float64). The
derivative's branches become selects (computed both ways, one kept; exact, since the kept
value is the same float): resting on the ground, drag on or off, the rotor-lag law.

The per-vehicle parts that are rare or call transcendental functions stay scalar, per vehicle,
in dynamics.py's own functions: rotor faults and payload changes due, stuck-rotor commands,
the motor-lag pre-step (exponential when stiff), the body disturbance torque (exp, evaluated
at the three stage times), the ground projection and the world contacts after the step.

Frames and units as dynamics.py (world NED, body FRD, SI).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from octo_sitl.physics import collision as col
from octo_sitl.physics import dynamics as dyn

N_ROTORS = dyn.N_ROTORS
N_STATE = dyn.N_STATE
POS, VEL, QUAT, OMEGA, ROTOR = dyn.POS, dyn.VEL, dyn.QUAT, dyn.OMEGA, dyn.ROTOR

# Rows of the packed parameters (P block below).
B_CT = 0  # N s^2
B_MASS = 1  # kg
B_G = 2  # m/s^2
B_WIND = 3  # 3: constant force, N NED
B_DRAG = 6  # kg/m
B_AIR = 7  # 3: air velocity, m/s NED
B_HEALTH = 10  # 8: rotor thrust factors
B_TAU = 18  # s, motor time constant
B_HOLD = 19  # 1: rotor speeds held within the step (no lag, or the stiff lag's exact step)
B_DIST_ON = 20  # 1: the body disturbance torque acts
B_J = 21  # 9: inertia, row-major, kg m^2
B_JINV = 30  # 9: its inverse
B_TMAP = 39  # 24: torque map (3, 8), row-major, N m per (rad/s)^2
N_B = 63

# A block holds LANES vehicles: rows of LANES float64 each (row r at r * LANES), flat. The
# row offsets and LANES are compile-time constants, so the compiler proves that the rows do
# not overlap and vectorises the lane loops without run-time alias checks (with separate
# arrays per quantity it needs one check per pair and gives up on the derivative's loop).
LANES = 8  # one AVX-512 register of float64, two AVX2 registers
R_X = 0  # N_STATE rows: the state
R_T = R_X + N_STATE  # the stage state the derivative reads
R_DK = R_T + N_STATE  # the derivative it writes
R_ACC = R_DK + N_STATE  # k1 + 2 k2 + 2 k3 (+ k4), accumulated in that order
R_W = R_ACC + N_STATE  # 8: rotor commands held, rad/s
R_U = R_W + N_ROTORS  # 8: the step's mean omega^2 (RK4 quadrature)
R_P = R_U + N_ROTORS  # N_B: parameters
R_DIST = R_P + N_B  # 3: body disturbance torque at t, t + dt/2, t + dt, N m
R_DCUR = R_DIST + 3  # 1: the one the current derivative reads
R_Z0 = R_DCUR + 1  # 1: z before the step, m
N_ROWS = R_Z0 + 1
BLOCK = N_ROWS * LANES

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def scratch(n: int) -> np.ndarray:
    """Block scratch for `physics_batch` with room for n vehicles: (blocks, BLOCK)."""
    return np.zeros(((max(n, 1) + LANES - 1) // LANES, BLOCK))


@nb.njit(inline="always", **_JIT)
def _pack(b, c, v, t, s, w_cmd, dt, p, inertia, inertia_inv, torque_map):
    """Lane c of block b := vehicle v (row v of the per-vehicle arrays), after physics_steps'
    and physics_step's scalar prologue on its own arrays: faults and a payload change due at
    t, the commands with stuck rotors holding their speed, the motor-lag pre-step (no lag:
    the rotors take the command; stiff: the exact exponential step); with its body
    disturbance torque at the three stage times. Indexes rows (no array views: a call per
    vehicle with views cost more than the vectorised RK4)."""
    if t >= p[v, dyn.P_NEXT_FAULT]:
        dyn.apply_faults(t, s[v], p[v])
    if t >= p[v, dyn.P_PAYLOAD_T]:
        dyn.apply_payload(t, p[v], inertia[v], inertia_inv[v])
    stuck = p[v, dyn.P_N_STUCK] > 0.0
    for k in range(N_ROTORS):
        held = stuck and p[v, dyn.P_STUCK_W + k] >= 0.0
        b[(R_W + k) * LANES + c] = p[v, dyn.P_STUCK_W + k] if held else w_cmd[v, k]
    tau_m = p[v, dyn.P_MOTOR_TAU]
    stiff = 0.0 < tau_m < dyn.STIFF_LAG_STEPS * dt
    if tau_m <= 0.0:
        for k in range(N_ROTORS):
            s[v, ROTOR + k] = b[(R_W + k) * LANES + c]
    elif stiff:
        reach = 1.0 - math.exp(-dt / tau_m)
        for k in range(N_ROTORS):
            s[v, ROTOR + k] += (b[(R_W + k) * LANES + c] - s[v, ROTOR + k]) * reach
    for i in range(N_STATE):
        b[(R_X + i) * LANES + c] = s[v, i]
    b[R_Z0 * LANES + c] = s[v, POS + 2]
    q = R_P * LANES + c
    b[q + B_CT * LANES] = p[v, dyn.P_CT]
    b[q + B_MASS * LANES] = p[v, dyn.P_MASS]
    b[q + B_G * LANES] = p[v, dyn.P_G]
    b[q + B_DRAG * LANES] = p[v, dyn.P_DRAG]
    for a in range(3):
        b[q + (B_WIND + a) * LANES] = p[v, dyn.P_WIND + a]
        b[q + (B_AIR + a) * LANES] = p[v, dyn.P_AIR + a]
    for k in range(N_ROTORS):
        b[q + (B_HEALTH + k) * LANES] = p[v, dyn.P_HEALTH + k]
    b[q + B_TAU * LANES] = tau_m
    hold = not tau_m > 0.0 or stiff  # the derivative's 'else 0.0', or _hold_rotors
    b[q + B_HOLD * LANES] = 1.0 if hold else 0.0
    on = p[v, dyn.P_DIST_BODY] != 0.0
    b[q + B_DIST_ON * LANES] = 1.0 if on else 0.0
    d = R_DIST * LANES + c
    if on:
        b[d] = _disturbance(t, p, v)
        b[d + LANES] = _disturbance(t + 0.5 * dt, p, v)
        b[d + 2 * LANES] = _disturbance(t + dt, p, v)
    for i in range(3):
        for j in range(3):
            b[q + (B_J + 3 * i + j) * LANES] = inertia[v, i, j]
            b[q + (B_JINV + 3 * i + j) * LANES] = inertia_inv[v, i, j]
        for k in range(N_ROTORS):
            b[q + (B_TMAP + 8 * i + k) * LANES] = torque_map[v, i, k]


@nb.njit(inline="always", **_JIT)
def _disturbance(t, p, v):
    """dynamics.disturbance_torque(t, p[v]) (its expression), N m."""
    c = p[v, dyn.P_DIST_C]
    d = t - p[v, dyn.P_DIST_B]
    return p[v, dyn.P_DIST_A] * math.exp(-d * d / (2.0 * c * c))


@nb.njit(**_JIT)
def _copy_lane(b, src, dst):
    """Lane dst := lane src in every row (fills a block's unused lanes with a real vehicle,
    so they compute nothing out of range; their results are never read)."""
    for r in range(N_ROWS):
        b[r * LANES + dst] = b[r * LANES + src]


# Row offsets (in float64 elements) that the lane loops index; compile-time constants.
_T, _DK, _P = R_T * LANES, R_DK * LANES, R_P * LANES


@nb.njit(**_JIT)
def _derivative(b):
    """DK rows = dynamics.derivative of the T rows, every lane (its expressions in its order;
    its branches as selects). The disturbance torque is the DCUR row; the rotor commands the
    W rows."""
    for c in range(LANES):
        u0 = b[_T + (ROTOR) * LANES + c] * b[_T + (ROTOR) * LANES + c] * b[
            _P + (B_HEALTH) * LANES + c]
        u1 = b[_T + (ROTOR + 1) * LANES + c] * b[_T + (ROTOR + 1) * LANES + c] * b[
            _P + (B_HEALTH + 1) * LANES + c]
        u2 = b[_T + (ROTOR + 2) * LANES + c] * b[_T + (ROTOR + 2) * LANES + c] * b[
            _P + (B_HEALTH + 2) * LANES + c]
        u3 = b[_T + (ROTOR + 3) * LANES + c] * b[_T + (ROTOR + 3) * LANES + c] * b[
            _P + (B_HEALTH + 3) * LANES + c]
        u4 = b[_T + (ROTOR + 4) * LANES + c] * b[_T + (ROTOR + 4) * LANES + c] * b[
            _P + (B_HEALTH + 4) * LANES + c]
        u5 = b[_T + (ROTOR + 5) * LANES + c] * b[_T + (ROTOR + 5) * LANES + c] * b[
            _P + (B_HEALTH + 5) * LANES + c]
        u6 = b[_T + (ROTOR + 6) * LANES + c] * b[_T + (ROTOR + 6) * LANES + c] * b[
            _P + (B_HEALTH + 6) * LANES + c]
        u7 = b[_T + (ROTOR + 7) * LANES + c] * b[_T + (ROTOR + 7) * LANES + c] * b[
            _P + (B_HEALTH + 7) * LANES + c]
        u_sum = 0.0 + u0 + u1 + u2 + u3 + u4 + u5 + u6 + u7
        m0 = _P + B_TMAP * LANES + c
        tp = (0.0 + b[m0] * u0 + b[m0 + LANES] * u1 + b[m0 + 2 * LANES] * u2
              + b[m0 + 3 * LANES] * u3 + b[m0 + 4 * LANES] * u4 + b[m0 + 5 * LANES] * u5
              + b[m0 + 6 * LANES] * u6 + b[m0 + 7 * LANES] * u7)
        m1 = m0 + 8 * LANES
        tq = (0.0 + b[m1] * u0 + b[m1 + LANES] * u1 + b[m1 + 2 * LANES] * u2
              + b[m1 + 3 * LANES] * u3 + b[m1 + 4 * LANES] * u4 + b[m1 + 5 * LANES] * u5
              + b[m1 + 6 * LANES] * u6 + b[m1 + 7 * LANES] * u7)
        m2 = m0 + 16 * LANES
        tr = (0.0 + b[m2] * u0 + b[m2 + LANES] * u1 + b[m2 + 2 * LANES] * u2
              + b[m2 + 3 * LANES] * u3 + b[m2 + 4 * LANES] * u4 + b[m2 + 5 * LANES] * u5
              + b[m2 + 6 * LANES] * u6 + b[m2 + 7 * LANES] * u7)
        f_t = b[_P + B_CT * LANES + c] * u_sum
        mass = b[_P + B_MASS * LANES + c]
        qw = b[_T + QUAT * LANES + c]
        qx = b[_T + (QUAT + 1) * LANES + c]
        qy = b[_T + (QUAT + 2) * LANES + c]
        qz = b[_T + (QUAT + 3) * LANES + c]
        ax = -f_t * 2.0 * (qx * qz + qw * qy) / mass + b[_P + B_WIND * LANES + c] / mass
        ay = -f_t * 2.0 * (qy * qz - qw * qx) / mass + b[_P + (B_WIND + 1) * LANES + c] / mass
        az = (-f_t * (1.0 - 2.0 * (qx * qx + qy * qy)) / mass + b[_P + B_G * LANES + c]
              + b[_P + (B_WIND + 2) * LANES + c] / mass)
        kd = b[_P + B_DRAG * LANES + c]
        vx = b[_T + VEL * LANES + c]
        vy = b[_T + (VEL + 1) * LANES + c]
        vz = b[_T + (VEL + 2) * LANES + c]
        rx = b[_P + B_AIR * LANES + c] - vx
        ry = b[_P + (B_AIR + 1) * LANES + c] - vy
        rz = b[_P + (B_AIR + 2) * LANES + c] - vz
        f = kd * math.sqrt(rx * rx + ry * ry + rz * rz) / mass
        drag = kd != 0.0
        ax = ax + f * rx if drag else ax
        ay = ay + f * ry if drag else ay
        az = az + f * rz if drag else az
        rest = (b[_T + (POS + 2) * LANES + c] >= 0.0) & (vz >= 0.0) & (az >= 0.0)
        on = b[_P + B_DIST_ON * LANES + c] != 0.0
        tp = tp - b[R_DCUR * LANES + c] if on else tp
        wp = b[_T + OMEGA * LANES + c]
        wq = b[_T + (OMEGA + 1) * LANES + c]
        wr = b[_T + (OMEGA + 2) * LANES + c]
        j0 = _P + B_J * LANES + c
        hx = b[j0] * wp + b[j0 + LANES] * wq + b[j0 + 2 * LANES] * wr
        hy = b[j0 + 3 * LANES] * wp + b[j0 + 4 * LANES] * wq + b[j0 + 5 * LANES] * wr
        hz = b[j0 + 6 * LANES] * wp + b[j0 + 7 * LANES] * wq + b[j0 + 8 * LANES] * wr
        mx = tp - (wq * hz - wr * hy)
        my = tq - (wr * hx - wp * hz)
        mz = tr - (wp * hy - wq * hx)
        i0 = _P + B_JINV * LANES + c
        alp = b[i0] * mx + b[i0 + LANES] * my + b[i0 + 2 * LANES] * mz
        alq = b[i0 + 3 * LANES] * mx + b[i0 + 4 * LANES] * my + b[i0 + 5 * LANES] * mz
        alr = b[i0 + 6 * LANES] * mx + b[i0 + 7 * LANES] * my + b[i0 + 8 * LANES] * mz
        b[_DK + POS * LANES + c] = 0.0 if rest else vx
        b[_DK + (POS + 1) * LANES + c] = 0.0 if rest else vy
        b[_DK + (POS + 2) * LANES + c] = 0.0 if rest else vz
        b[_DK + VEL * LANES + c] = 0.0 if rest else ax
        b[_DK + (VEL + 1) * LANES + c] = 0.0 if rest else ay
        b[_DK + (VEL + 2) * LANES + c] = 0.0 if rest else az
        b[_DK + QUAT * LANES + c] = 0.5 * (-qx * wp - qy * wq - qz * wr)
        b[_DK + (QUAT + 1) * LANES + c] = 0.5 * (qw * wp + qy * wr - qz * wq)
        b[_DK + (QUAT + 2) * LANES + c] = 0.5 * (qw * wq - qx * wr + qz * wp)
        b[_DK + (QUAT + 3) * LANES + c] = 0.5 * (qw * wr + qx * wq - qy * wp)
        b[_DK + OMEGA * LANES + c] = 0.0 if rest else alp
        b[_DK + (OMEGA + 1) * LANES + c] = 0.0 if rest else alq
        b[_DK + (OMEGA + 2) * LANES + c] = 0.0 if rest else alr
        hold = b[_P + B_HOLD * LANES + c] != 0.0
        tau = b[_P + B_TAU * LANES + c]
        for k in range(N_ROTORS):
            d = (b[(R_W + k) * LANES + c] - b[_T + (ROTOR + k) * LANES + c]) / tau
            b[_DK + (ROTOR + k) * LANES + c] = 0.0 if hold else d


@nb.njit(**_JIT)
def _rk4(b, dt):
    """physics_step's classical RK4 (its stage, quadrature and update expressions, in its
    order) on every lane of block b, then the quaternion normalised."""
    h2 = 0.5 * dt
    for i in range(N_STATE * LANES):  # stage 1 at the state itself
        b[_T + i] = b[i]
    for c in range(LANES):
        b[R_DCUR * LANES + c] = b[R_DIST * LANES + c]
    _derivative(b)
    for i in range(N_STATE * LANES):
        b[R_ACC * LANES + i] = b[_DK + i]
        b[_T + i] = b[i] + h2 * b[_DK + i]
    for i in range(N_ROTORS * LANES):
        r = b[ROTOR * LANES + i]
        a = b[_T + ROTOR * LANES + i]
        b[R_U * LANES + i] = r * r / 6.0 + a * a / 3.0
    for c in range(LANES):
        b[R_DCUR * LANES + c] = b[(R_DIST + 1) * LANES + c]
    _derivative(b)
    for i in range(N_STATE * LANES):
        b[R_ACC * LANES + i] = b[R_ACC * LANES + i] + 2.0 * b[_DK + i]
        b[_T + i] = b[i] + h2 * b[_DK + i]
    for i in range(N_ROTORS * LANES):
        a = b[_T + ROTOR * LANES + i]
        b[R_U * LANES + i] += a * a / 3.0
    _derivative(b)
    for i in range(N_STATE * LANES):
        b[R_ACC * LANES + i] = b[R_ACC * LANES + i] + 2.0 * b[_DK + i]
        b[_T + i] = b[i] + dt * b[_DK + i]
    for i in range(N_ROTORS * LANES):
        a = b[_T + ROTOR * LANES + i]
        b[R_U * LANES + i] += a * a / 6.0
    for c in range(LANES):
        b[R_DCUR * LANES + c] = b[(R_DIST + 2) * LANES + c]
    _derivative(b)
    h6 = dt / 6.0
    for i in range(N_STATE * LANES):
        b[i] += h6 * (b[R_ACC * LANES + i] + b[_DK + i])
    q = QUAT * LANES
    for c in range(LANES):
        n = math.sqrt(b[q + c] ** 2 + b[q + LANES + c] ** 2 + b[q + 2 * LANES + c] ** 2
                      + b[q + 3 * LANES + c] ** 2)
        b[q + c] /= n
        b[q + LANES + c] /= n
        b[q + 2 * LANES + c] /= n
        b[q + 3 * LANES + c] /= n


@nb.njit(**_JIT)
def physics_batch(t, idx, m, s, w_cmd, dt, pp, inertia, inertia_inv, torque_map, u_sum,
                  world, codes, blocks):
    """One physics step of dt (s) from time t for the m vehicles idx[:m] (rows of the
    per-vehicle arrays s (N, N_STATE), w_cmd (N, 8), pp (N, N_PARAMS), inertia,
    inertia_inv (N, 3, 3), torque_map (N, 3, 8), u_sum (N, 8)), each bitwise as
    dynamics.physics_steps(t, s[v], w_cmd[v], dt, 1, ..., u_sum[v], world): codes[c] gets
    vehicle idx[c]'s STEP_OK / STEP_TOUCHDOWN / STEP_CRASH. `blocks`: `scratch(N)`."""
    acc = np.empty(6)
    for c0 in range(0, m, LANES):
        b = blocks[c0 // LANES]
        n = min(LANES, m - c0)
        for c in range(n):
            _pack(b, c, idx[c0 + c], t, s, w_cmd, dt, pp, inertia, inertia_inv, torque_map)
        for c in range(n, LANES):
            _copy_lane(b, 0, c)
        _rk4(b, dt)
        for c in range(n):
            v = idx[c0 + c]
            for i in range(N_STATE):
                s[v, i] = b[(R_X + i) * LANES + c]
            for j in range(N_ROTORS):
                u_sum[v, j] += b[(R_U + j) * LANES + c]
            code = dyn.STEP_OK  # ground_step's answer above the ground, without the call
            if s[v, POS + 2] >= 0.0:
                code = dyn.ground_step(t + dt, s[v], pp[v], inertia[v], inertia_inv[v],
                                       torque_map[v], acc, b[R_Z0 * LANES + c])
            if world.shape[0] > 0 and col.world_contact(t + dt, s[v], world,
                                                       pp[v]) == col.HIT_CRASH:
                code = dyn.STEP_CRASH
            codes[c0 + c] = code
