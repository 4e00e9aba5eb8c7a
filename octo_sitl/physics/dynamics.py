"""Newton-Euler rigid-body dynamics of the octorotor (paper Eq. 1-4, SPEC §3), compiled.

State vector `s` (float64, N_STATE), world NED, body FRD:
  s[POS:POS+3]     xi = (x, y, z), m
  s[VEL:VEL+3]     V = (vx, vy, vz), m/s
  s[QUAT:QUAT+4]   unit quaternion (w, x, y, z), body -> NED (singularity-free attitude)
  s[OMEGA:OMEGA+3] Omega = (p, q, r), rad/s, body
  s[ROTOR:ROTOR+8] rotor speeds omega_k, rad/s

  xi_dot = V
  m V_dot = R (0, 0, -f_T) + m g e3 + F_wind + k |V_air - V| (V_air - V)
  J Omega_dot = -Omega x (J Omega) + tau_a - D,   D = (D_phi(t), 0, 0) when placed in the body
  omega_k_dot = (omega_cmd_k - omega_k) / tau_m   (first-order motor lag; tau_m = 0: ideal)

A motor lag shorter than STIFF_LAG_STEPS physics steps is stiff for RK4 (its stability limit
on a decay is dt / tau_m < 2.785: campaigns that draw lags from 0 crashed at 17-21 us with a
100 us step): its rotor speeds take the exact exponential step to the held command,
omega_k += (omega_cmd_k - omega_k) (1 - exp(-dt / tau_m)), before the rigid body's RK4 step,
which then holds them (as tau_m = 0 holds the command).

Rotor faults (physics/faults.py): rotor k's thrust and drag torque are c_T h_k omega_k^2 and
c_Q h_k omega_k^2 with the health factor h_k (1 healthy, 0 lost, E efficiency); a stuck rotor
holds the speed it had at the fault time whatever it is commanded.

Heavy cargo (physics/payload.py): m and J include the payload carried; at the payload's time
they switch to the values after the pick-up or drop (the J and J^-1 arrays change in place).

Ground: z = 0 is the ground; a vehicle on it that is pushed down rests (no sinking, no
sliding, no rotation) and lifts off when thrust exceeds weight.

World geometry (physics/world.py, physics/collision.py): after each step the hull sphere is
pushed out of the walls, pipe and ceiling it reaches into and loses its velocity into them; a
contact faster than the hull's crash speed is a crash (STEP_CRASH). The empty world array
(the outdoor world) skips it.

Parameters are a flat array `p` indexed by the P_* constants, so that the kernels compile
once and run inside other compiled loops.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from octo_sitl.physics import collision as col

N_ROTORS = 8
POS, VEL, QUAT, OMEGA, ROTOR = 0, 3, 6, 10, 13
N_STATE = 21

# Flat parameter array layout.
P_MASS = 0  # kg
P_G = 1  # m/s^2
P_CT = 2  # N s^2
P_MOTOR_TAU = 3  # s
P_WIND = 4  # 4, 5, 6: constant force, N, NED
P_DIST_A = 7  # N m
P_DIST_B = 8  # s
P_DIST_C = 9  # s
P_DIST_BODY = 10  # 1: disturbance acts on the body (Eq. 4), 0: not here
P_CRASH_SPEED = 11  # m/s
P_CRASH_COS_TILT = 12  # cos of the crash tilt
# Rotor faults (physics/faults.py writes them; applied at the first physics step at or after
# their time). Slots of 8, rotor k at offset k - 1.
P_HEALTH = 13  # 13..20: thrust/drag-torque factor of rotor k now (1 healthy, 0 lost)
P_FAULT_T = 21  # 21..28: time of rotor k's fault, s (inf: none or already applied)
P_FAULT_H = 29  # 29..36: factor after the fault (0 loss, E efficiency, 1 stuck)
P_FAULT_STUCK = 37  # 37..44: 1 when rotor k sticks at its speed at the fault time
P_STUCK_W = 45  # 45..52: speed a stuck rotor holds, rad/s (-1: not stuck)
P_NEXT_FAULT = 53  # earliest pending fault time, s (inf: none)
P_N_STUCK = 54  # number of rotors stuck now
# Aerodynamic drag against the air (wind model `dryden`, physics/turbulence.py): the force is
# k |V_air - V| (V_air - V) with k = rho C_D A / 2; k = 0 (the paper, and the constant-force
# wind model) leaves it out.
P_AIR = 55  # 55..57: air velocity at the vehicle, m/s NED (updated by the caller)
P_DRAG = 58  # k, kg/m
# The hull against the world (physics/collision.py owns these slots).
P_HULL_RADIUS = col.P_HULL_RADIUS  # m
P_HULL_CRASH_SPEED = col.P_HULL_CRASH_SPEED  # m/s
P_IN_CONTACT = col.P_IN_CONTACT
P_CONTACTS = col.P_CONTACTS
P_WALL_CRASHES = col.P_WALL_CRASHES
P_HIT_SPEED = col.P_HIT_SPEED
P_HIT_INDEX = col.P_HIT_INDEX
P_MAX_HIT_SPEED = col.P_MAX_HIT_SPEED
P_FIRST_CONTACT_T = col.P_FIRST_CONTACT_T
P_CONTACT_NORMAL = col.P_CONTACT_NORMAL
# Heavy cargo (physics/payload.py writes them): at the first physics step at or after
# P_PAYLOAD_T the mass and the inertia arrays switch to the values after the change.
P_PAYLOAD = P_HULL_RADIUS + col.N_CONTACT_PARAMS
P_PAYLOAD_T = P_PAYLOAD  # s, time of the payload change (inf: none or already applied)
P_PAYLOAD_KG = P_PAYLOAD + 1  # kg carried now
P_PAYLOAD_KG_AFTER = P_PAYLOAD + 2  # kg carried after the change
P_PAYLOAD_MASS_AFTER = P_PAYLOAD + 3  # kg, the vehicle's mass after the change
P_PAYLOAD_J = P_PAYLOAD + 4  # 9 slots: J after the change, row-major, kg m^2
P_PAYLOAD_JINV = P_PAYLOAD + 13  # 9 slots: J^-1 after the change
P_PAYLOAD_APPLIED_T = P_PAYLOAD + 22  # s, when the change took effect (nan: not yet)
N_PARAMS = P_PAYLOAD + 23
assert P_HULL_RADIUS == P_DRAG + 1 and col.POS == POS and col.VEL == VEL

# Step results.
STEP_OK = 0
STEP_TOUCHDOWN = 1
STEP_CRASH = 2

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@nb.njit(**_JIT)
def disturbance_torque(t: float, p: np.ndarray) -> float:
    """D_phi(t) = a exp(-(t - b)^2 / (2 c^2)), N m (Sec. 5.3)."""
    c = p[P_DIST_C]
    d = t - p[P_DIST_B]
    return p[P_DIST_A] * math.exp(-d * d / (2.0 * c * c))


@nb.njit(**_JIT)
def rotation(q: np.ndarray, out: np.ndarray) -> None:
    """R (body -> NED, paper Eq. 5) from the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@nb.njit(**_JIT)
def euler_from_quat(q: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (phi, theta, psi), rad, of the body -> NED quaternion."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    phi = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    st = 2.0 * (w * y - x * z)
    st = min(1.0, max(-1.0, st))
    theta = math.asin(st)
    psi = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


@nb.njit(**_JIT)
def quat_from_euler(phi: float, theta: float, psi: float, out: np.ndarray) -> None:
    """Body -> NED quaternion (w, x, y, z) of ZYX Euler angles, rad."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    out[0] = cr * cp * cy + sr * sp * sy
    out[1] = sr * cp * cy - cr * sp * sy
    out[2] = cr * sp * cy + sr * cp * sy
    out[3] = cr * cp * sy - sr * sp * cy


@nb.njit(**_JIT)
def _accelerations(t, s, p, inertia, inertia_inv, torque_map, acc):
    """acc[0:3] = V_dot (NED), acc[3:6] = Omega_dot (body) with ground contact applied.

    Returns True when the vehicle rests on the ground.
    """
    ct = p[P_CT]
    u_sum = 0.0
    tp = 0.0
    tq = 0.0
    tr = 0.0
    for k in range(N_ROTORS):
        w = s[ROTOR + k]
        u = w * w * p[P_HEALTH + k]  # u_k = omega_k^2, scaled by the rotor's health
        u_sum += u
        tp += torque_map[0, k] * u
        tq += torque_map[1, k] * u
        tr += torque_map[2, k] * u
    f_t = ct * u_sum  # f_T, N
    m = p[P_MASS]
    qw, qx, qy, qz = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    # R (0, 0, -f_T): third column of R times -f_T.
    ax = -f_t * 2.0 * (qx * qz + qw * qy) / m + p[P_WIND] / m
    ay = -f_t * 2.0 * (qy * qz - qw * qx) / m + p[P_WIND + 1] / m
    az = -f_t * (1.0 - 2.0 * (qx * qx + qy * qy)) / m + p[P_G] + p[P_WIND + 2] / m
    kd = p[P_DRAG]
    if kd != 0.0:
        rx = p[P_AIR] - s[VEL]
        ry = p[P_AIR + 1] - s[VEL + 1]
        rz = p[P_AIR + 2] - s[VEL + 2]
        f = kd * math.sqrt(rx * rx + ry * ry + rz * rz) / m
        ax += f * rx
        ay += f * ry
        az += f * rz

    if s[POS + 2] >= 0.0 and s[VEL + 2] >= 0.0 and az >= 0.0:
        for i in range(6):
            acc[i] = 0.0
        return True

    if p[P_DIST_BODY] != 0.0:
        tp -= disturbance_torque(t, p)  # J Omega_dot = ... + tau_a - D (Eq. 4)
    wp, wq, wr = s[OMEGA], s[OMEGA + 1], s[OMEGA + 2]
    hx = inertia[0, 0] * wp + inertia[0, 1] * wq + inertia[0, 2] * wr
    hy = inertia[1, 0] * wp + inertia[1, 1] * wq + inertia[1, 2] * wr
    hz = inertia[2, 0] * wp + inertia[2, 1] * wq + inertia[2, 2] * wr
    # tau_a - Omega x (J Omega)
    mx = tp - (wq * hz - wr * hy)
    my = tq - (wr * hx - wp * hz)
    mz = tr - (wp * hy - wq * hx)
    acc[0] = ax
    acc[1] = ay
    acc[2] = az
    acc[3] = inertia_inv[0, 0] * mx + inertia_inv[0, 1] * my + inertia_inv[0, 2] * mz
    acc[4] = inertia_inv[1, 0] * mx + inertia_inv[1, 1] * my + inertia_inv[1, 2] * mz
    acc[5] = inertia_inv[2, 0] * mx + inertia_inv[2, 1] * my + inertia_inv[2, 2] * mz
    return False


@nb.njit(**_JIT)
def derivative(t, s, w_cmd, p, inertia, inertia_inv, torque_map, ds, acc):
    """ds = d s / dt at time t for rotor speed commands w_cmd (rad/s)."""
    resting = _accelerations(t, s, p, inertia, inertia_inv, torque_map, acc)
    for i in range(3):
        ds[POS + i] = s[VEL + i]
        ds[VEL + i] = acc[i]
    if resting:
        for i in range(3):
            ds[POS + i] = 0.0
    qw, qx, qy, qz = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    wp, wq, wr = s[OMEGA], s[OMEGA + 1], s[OMEGA + 2]
    # q_dot = 1/2 q (x) (0, Omega)
    ds[QUAT] = 0.5 * (-qx * wp - qy * wq - qz * wr)
    ds[QUAT + 1] = 0.5 * (qw * wp + qy * wr - qz * wq)
    ds[QUAT + 2] = 0.5 * (qw * wq - qx * wr + qz * wp)
    ds[QUAT + 3] = 0.5 * (qw * wr + qx * wq - qy * wp)
    for i in range(3):
        ds[OMEGA + i] = acc[3 + i]
    tau_m = p[P_MOTOR_TAU]
    for k in range(N_ROTORS):
        ds[ROTOR + k] = (w_cmd[k] - s[ROTOR + k]) / tau_m if tau_m > 0.0 else 0.0


STIFF_LAG_STEPS = 0.5  # tau_m below this many physics steps takes the exact exponential


@nb.njit(**_JIT)
def physics_step(t, s, w_cmd, dt, p, inertia, inertia_inv, torque_map, work, u_mean, world):
    """Advance s by dt (classical RK4) holding the rotor commands w_cmd (rad/s).

    `work` is scratch of shape (6, N_STATE). `u_mean` receives the step's mean omega_k^2
    (RK4 quadrature), which is exact for the forces and torques applied. `world`: the
    geometry array of physics/collision.py (0 rows: none). Returns STEP_OK, STEP_TOUCHDOWN
    (landed gently) or STEP_CRASH (ground or world).
    """
    tau_m = p[P_MOTOR_TAU]
    stiff = 0.0 < tau_m < STIFF_LAG_STEPS * dt
    if tau_m <= 0.0:
        for k in range(N_ROTORS):
            s[ROTOR + k] = w_cmd[k]
    elif stiff:
        reach = 1.0 - math.exp(-dt / tau_m)
        for k in range(N_ROTORS):
            s[ROTOR + k] += (w_cmd[k] - s[ROTOR + k]) * reach
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    acc = work[5]
    z_before = s[POS + 2]
    derivative(t, s, w_cmd, p, inertia, inertia_inv, torque_map, k1, acc)
    if stiff:
        _hold_rotors(k1)
    for i in range(N_STATE):
        tmp[i] = s[i] + 0.5 * dt * k1[i]
    for k in range(N_ROTORS):
        u_mean[k] = s[ROTOR + k] * s[ROTOR + k] / 6.0
        w = tmp[ROTOR + k]
        u_mean[k] += w * w / 3.0
    derivative(t + 0.5 * dt, tmp, w_cmd, p, inertia, inertia_inv, torque_map, k2, acc)
    if stiff:
        _hold_rotors(k2)
    for i in range(N_STATE):
        tmp[i] = s[i] + 0.5 * dt * k2[i]
    for k in range(N_ROTORS):
        w = tmp[ROTOR + k]
        u_mean[k] += w * w / 3.0
    derivative(t + 0.5 * dt, tmp, w_cmd, p, inertia, inertia_inv, torque_map, k3, acc)
    if stiff:
        _hold_rotors(k3)
    for i in range(N_STATE):
        tmp[i] = s[i] + dt * k3[i]
    for k in range(N_ROTORS):
        w = tmp[ROTOR + k]
        u_mean[k] += w * w / 6.0
    derivative(t + dt, tmp, w_cmd, p, inertia, inertia_inv, torque_map, k4, acc)
    if stiff:
        _hold_rotors(k4)
    for i in range(N_STATE):
        s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    # Keep the attitude on the unit sphere.
    n = math.sqrt(s[QUAT] ** 2 + s[QUAT + 1] ** 2 + s[QUAT + 2] ** 2 + s[QUAT + 3] ** 2)
    for i in range(4):
        s[QUAT + i] /= n
    code = ground_step(t + dt, s, p, inertia, inertia_inv, torque_map, acc, z_before)
    if world.shape[0] > 0 and col.world_contact(t + dt, s, world, p) == col.HIT_CRASH:
        return STEP_CRASH
    return code


@nb.njit(**_JIT)
def _hold_rotors(ds):
    """No rotor-speed change within the step (the stiff lag took its exact step first)."""
    for k in range(N_ROTORS):
        ds[ROTOR + k] = 0.0


@nb.njit(**_JIT)
def ground_step(t, s, p, inertia, inertia_inv, torque_map, acc, z_before):
    """Project the state onto the ground constraint; classify a touchdown."""
    if s[POS + 2] < 0.0:
        return STEP_OK
    impact_speed = s[VEL + 2]
    s[POS + 2] = 0.0
    if s[VEL + 2] > 0.0:
        s[VEL + 2] = 0.0
    if _accelerations(t, s, p, inertia, inertia_inv, torque_map, acc):
        for i in range(3):  # resting: the landing gear holds it
            s[VEL + i] = 0.0
            s[OMEGA + i] = 0.0
    if z_before < 0.0:
        qx, qy = s[QUAT + 1], s[QUAT + 2]
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # R33 = cos(phi) cos(theta)
        if impact_speed > p[P_CRASH_SPEED] or cos_tilt < p[P_CRASH_COS_TILT]:
            return STEP_CRASH
        return STEP_TOUCHDOWN
    return STEP_OK


@nb.njit(**_JIT)
def specific_force(t, s, p, inertia, inertia_inv, torque_map, acc, out):
    """Accelerometer truth: (a - g e3) rotated into the body, m/s^2 (at rest level: z = -g).

    Against a wall or ceiling (P_IN_CONTACT) the surface's reaction cancels the acceleration
    into it (P_CONTACT_NORMAL, outward), as the ground's does at rest."""
    _accelerations(t, s, p, inertia, inertia_inv, torque_map, acc)
    if p[P_IN_CONTACT] != 0.0:
        nx, ny, nz = p[P_CONTACT_NORMAL], p[P_CONTACT_NORMAL + 1], p[P_CONTACT_NORMAL + 2]
        an = acc[0] * nx + acc[1] * ny + acc[2] * nz
        if an < 0.0:  # into the surface
            acc[0] -= an * nx
            acc[1] -= an * ny
            acc[2] -= an * nz
    fx, fy, fz = acc[0], acc[1], acc[2] - p[P_G]
    qw, qx, qy, qz = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    # R^T f
    out[0] = ((1.0 - 2.0 * (qy * qy + qz * qz)) * fx + 2.0 * (qx * qy + qw * qz) * fy
              + 2.0 * (qx * qz - qw * qy) * fz)
    out[1] = (2.0 * (qx * qy - qw * qz) * fx + (1.0 - 2.0 * (qx * qx + qz * qz)) * fy
              + 2.0 * (qy * qz + qw * qx) * fz)
    out[2] = (2.0 * (qx * qz + qw * qy) * fx + 2.0 * (qy * qz - qw * qx) * fy
              + (1.0 - 2.0 * (qx * qx + qy * qy)) * fz)


@nb.njit(**_JIT)
def apply_faults(t, s, p):
    """Start every fault due at time t: set the rotor's health factor, and for a stuck rotor
    record the speed it holds from now on (its speed at t)."""
    nxt = math.inf
    for k in range(N_ROTORS):
        tf = p[P_FAULT_T + k]
        if tf <= t:
            p[P_HEALTH + k] = p[P_FAULT_H + k]
            if p[P_FAULT_STUCK + k] != 0.0:
                p[P_STUCK_W + k] = s[ROTOR + k]
                p[P_N_STUCK] += 1.0
            p[P_FAULT_T + k] = math.inf
        elif tf < nxt:
            nxt = tf
    p[P_NEXT_FAULT] = nxt


@nb.njit(**_JIT)
def apply_payload(t, p, inertia, inertia_inv):
    """The payload change due at time t: the mass and inertia (arrays updated in place)
    after it; records t."""
    p[P_MASS] = p[P_PAYLOAD_MASS_AFTER]
    for i in range(3):
        for j in range(3):
            inertia[i, j] = p[P_PAYLOAD_J + 3 * i + j]
            inertia_inv[i, j] = p[P_PAYLOAD_JINV + 3 * i + j]
    p[P_PAYLOAD_KG] = p[P_PAYLOAD_KG_AFTER]
    p[P_PAYLOAD_APPLIED_T] = t
    p[P_PAYLOAD_T] = math.inf


@nb.njit(**_JIT)
def _stuck_commands(w_cmd, p):
    """The rotor commands with each stuck rotor's command replaced by the speed it holds."""
    w = w_cmd.copy()
    for k in range(N_ROTORS):
        if p[P_STUCK_W + k] >= 0.0:
            w[k] = p[P_STUCK_W + k]
    return w


@nb.njit(**_JIT)
def physics_steps(t, s, w_cmd, dt, n, p, inertia, inertia_inv, torque_map, work, u_mean,
                  u_sum, world):
    """n physics steps of dt from time t holding w_cmd; u_sum accumulates the mean omega^2
    of every step (divide by n for the mean). Rotor faults due start at the step they fall in
    (`apply_faults`), a payload change likewise (`apply_payload`). Returns the first
    STEP_CRASH, else the last code."""
    code = STEP_OK
    w = _stuck_commands(w_cmd, p) if p[P_N_STUCK] > 0.0 else w_cmd
    for i in range(n):
        ti = t + i * dt
        if ti >= p[P_NEXT_FAULT]:
            apply_faults(ti, s, p)
            w = _stuck_commands(w_cmd, p) if p[P_N_STUCK] > 0.0 else w_cmd
        if ti >= p[P_PAYLOAD_T]:
            apply_payload(ti, p, inertia, inertia_inv)
        c = physics_step(ti, s, w, dt, p, inertia, inertia_inv, torque_map, work, u_mean,
                         world)
        for k in range(N_ROTORS):
            u_sum[k] += u_mean[k]
        if c == STEP_CRASH:
            return STEP_CRASH
        code = c
    return code


@nb.njit(**_JIT)
def sanitize_commands(w_in, lo, hi, w_out):
    """Rotor speed commands clipped to [lo, hi] rad/s; NaN -> lo (a stopped motor), +-inf to
    the nearer limit. Non-finite values never reach the integrator."""
    for k in range(N_ROTORS):
        v = w_in[k]
        if v != v:
            v = lo
        w_out[k] = lo if v < lo else (hi if v > hi else v)
