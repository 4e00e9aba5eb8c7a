"""Rotor failure detection from what a flight controller has: its own rotor speed commands and
the measured body rates (never the injected fault), compiled.

A generalized-momentum observer (De Luca & Mattone, ICRA 2003) compares the angular momentum
J Omega the vehicle has with the one the commanded rotors should give it:

  r = K (J Omega(t) - J Omega(t0) - int_t0^t (tau_cmd - Omega x J Omega + r) dt)

so that r -> tau_actual - tau_cmd through a first-order lag of 1/K s, without differentiating
the gyro; the same observer on the linear momentum m V (NED, from the measured velocity, i.e.
the accelerometers) gives the thrust residual r_T (body z, N). The commanded side is
Gamma_cmd = C_A u_m (SPEC §2) with u_m = omega_m^2, omega_m the commanded speeds through the
controller's model of the motor lag. A rotor k that lost a fraction lambda of its effect gives
(r_T d, r) = -lambda v_k, v_k = (c_T d, M_k) u_m,k (the thrust weighted by the arm d so that it
counts like a torque): the residual points along -v_k, and the eight directions are distinct
(45 deg apart in roll/pitch, yaw signs alternate in pairs). An external torque (the paper's
body disturbance) has no thrust part and matches no rotor. Isolation (at the scheduling rate)
fits every remaining rotor: lambda_k = -(r . v_k)/|v_k|^2; rotor k is named once its fit
explains the residual (cos >= MATCH_COS) with lambda_k >= LOSS_MIN for PERSIST_S. After a
rotor is named the observer keeps running on the others, with the part of the residual the
named rotors explain removed, so a second failure is named in turn. The model has the
airframe's mass, so a vehicle heavier than it (the campaigns' mass spread, cargo) hovers
with a steady thrust residual (m_actual - m) g d that alone matches no rotor but, added to
any torque transient along a rotor's direction, made that rotor's loss fit; a lighter one
hid part of a real loss. Isolation uses r_T minus its bias, learnt (BIAS_TAU_S) while no rotor
is named, none is a candidate and the torque residual is under MIN_TORQUE_N_M: a rotor loss
has a torque part, so it is not learnt. Below MIN_ALTITUDE_M
the ground holds the vehicle and the observer is reset (it would see the ground's reaction as
a fault).

Parameters `dp` (D_*) and state `ds` (S_*) are flat float64 arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.vehicle.airframe import Airframe

N_ROTORS = 8

# Parameters dp.
D_GAIN = 0  # observer gain K, 1/s
D_MOTOR_TAU = 1  # controller's model of the motor time constant, s (0: ideal)
D_LOSS_MIN = 2  # smallest loss fraction lambda that names a rotor
D_MATCH_COS = 3  # how well a single rotor must explain the residual
D_PERSIST = 4  # s the same rotor must stay the explanation
D_MIN_TORQUE = 5  # N m; smaller residuals are not examined
D_MIN_ALT = 6  # m; below: on or near the ground, observer reset
D_SETTLE = 7  # s after naming a rotor before the next can be named
D_BLEND = 8  # 1 - exp(-dt / tau_m): the motor model's step at the control period
D_MASS = 9  # kg
D_G = 10  # m/s^2
D_ARM = 11  # m: weight of the thrust residual against the torques
D_BIAS_TAU = 12  # s: time constant of the thrust residual's bias
D_BIAS_GAP = 13  # s: a longer time since the last isolation (the ground) skips an update
N_DPARAMS = 14

# State ds.
S_INTEG = 0  # 0..2: integral of the observer, N m s
S_R = 3  # 3..5: residual torque r, N m (body FRD)
S_W = 6  # 6..13: modelled rotor speeds omega_m, rad/s
S_CAND = 14  # candidate rotor (1..8), 0 none
S_CAND_T = 15  # time the candidate first explained the residual, s
S_ON = 16  # 1 once the observer is initialised
S_LAST_T = 17  # time the last rotor was named, s (-inf)
S_NAMED = 18  # 18..25: time rotor k was named, s (NaN: not named)
S_COUNT = 26  # number of rotors named
S_LINT = 27  # 27..29: integral of the linear observer, N s (NED)
S_LR = 30  # 30..32: force residual, N (NED)
S_TBIAS = 33  # the thrust residual's bias (weighted like rt, N m): the model's mass error
S_BIAS_T = 34  # time of the last isolation, s (NaN: none yet)
S_BIAS_HOLD = 35  # s: no bias update before (the observer's rise after a start or reset)
N_DSTATE = 36

GAIN = 50.0  # 1/s: 95 % of a step in the residual after 60 ms
LOSS_MIN = 0.25
MATCH_COS = 0.9  # the right rotor explains a single loss with cos 1, a neighbour with 0.86
PERSIST_S = 0.02
MIN_TORQUE_N_M = 0.02  # about 8 % of one rotor's roll/pitch effect at hover
MIN_ALTITUDE_M = 0.1
SETTLE_S = 0.1
BIAS_TAU_S = 0.5  # the thrust residual's bias (the model's mass error; module docstring)
BIAS_GAP_PERIODS = 2.5  # isolation periods: a longer gap means the observer was reset

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@dataclass(frozen=True)
class DetectorModel:
    """Parameters of the detector; `state()` gives a fresh state array."""

    params: np.ndarray  # (N_DPARAMS,)

    @classmethod
    def build(cls, airframe: Airframe, motor_time_constant: float, control_rate: float,
              schedule_rate: float | None = None) -> DetectorModel:
        """Detector for a controller of `airframe` at `control_rate` Hz that models its motors
        with `motor_time_constant` s and isolates at `schedule_rate` Hz (default: the control
        rate). The observer gain is kept below 0.5 / dt (stable)."""
        d = np.zeros(N_DPARAMS)
        d[D_MASS] = airframe.mass
        d[D_G] = airframe.gravity
        d[D_ARM] = float(np.max(np.hypot(airframe.rotor_position[:, 0],
                                         airframe.rotor_position[:, 1])))
        d[D_GAIN] = min(GAIN, 0.5 * control_rate)
        d[D_MOTOR_TAU] = motor_time_constant
        d[D_LOSS_MIN] = LOSS_MIN
        d[D_MATCH_COS] = MATCH_COS
        d[D_PERSIST] = PERSIST_S
        d[D_MIN_TORQUE] = MIN_TORQUE_N_M
        d[D_MIN_ALT] = MIN_ALTITUDE_M
        d[D_SETTLE] = SETTLE_S
        d[D_BIAS_TAU] = BIAS_TAU_S
        d[D_BIAS_GAP] = BIAS_GAP_PERIODS / (schedule_rate or control_rate)
        tau = motor_time_constant
        d[D_BLEND] = 1.0 - math.exp(-1.0 / (control_rate * tau)) if tau > 0.0 else 1.0
        return cls(params=d)

    def state(self) -> np.ndarray:
        ds = np.zeros(N_DSTATE)
        ds[S_LAST_T] = -math.inf
        ds[S_NAMED : S_NAMED + N_ROTORS] = math.nan
        ds[S_BIAS_T] = math.nan
        return ds


def named_rotors(ds: np.ndarray) -> list[tuple[int, float]]:
    """[(rotor 1..8, time named s)] in the order they were named."""
    named = [(k + 1, float(ds[S_NAMED + k])) for k in range(N_ROTORS)
             if not math.isnan(ds[S_NAMED + k])]
    return sorted(named, key=lambda kt: kt[1])


@nb.njit(**_JIT)
def detect(t, meas, w_cmd_prev, dt, isolate, c_a, inertia, dp, ds):
    """One controller period of dt (the rate the model was built for): update the observer
    with the commands that acted over the last dt (`w_cmd_prev`, rad/s) and the body rates
    measured now (meas[9:12]); when `isolate`, look for the rotor that explains the
    residual. Returns the rotor (1..8) named at this step, else 0."""
    wp, wq, wr = meas[9], meas[10], meas[11]
    hx = inertia[0, 0] * wp + inertia[0, 1] * wq + inertia[0, 2] * wr
    hy = inertia[1, 0] * wp + inertia[1, 1] * wq + inertia[1, 2] * wr
    hz = inertia[2, 0] * wp + inertia[2, 1] * wq + inertia[2, 2] * wr
    # Modelled rotor speeds: the commands through the motor lag (exact for a held command).
    blend = dp[D_BLEND]
    for k in range(N_ROTORS):
        ds[S_W + k] += blend * (w_cmd_prev[k] - ds[S_W + k])
    m = dp[D_MASS]
    mvx, mvy, mvz = m * meas[3], m * meas[4], m * meas[5]
    if -meas[2] < dp[D_MIN_ALT] or ds[S_ON] == 0.0:
        ds[S_INTEG], ds[S_INTEG + 1], ds[S_INTEG + 2] = hx, hy, hz
        ds[S_LINT], ds[S_LINT + 1], ds[S_LINT + 2] = mvx, mvy, mvz
        for i in range(3):
            ds[S_R + i] = 0.0
            ds[S_LR + i] = 0.0
        ds[S_CAND] = 0.0
        ds[S_ON] = 0.0 if -meas[2] < dp[D_MIN_ALT] else 1.0
        return 0
    ft = tp = tq = tr = 0.0
    for k in range(N_ROTORS):
        u = ds[S_W + k] * ds[S_W + k]
        ft += c_a[0, k] * u
        tp += c_a[1, k] * u
        tq += c_a[2, k] * u
        tr += c_a[3, k] * u
    # Body z axis in NED (third column of R, Eq. 5): the commanded thrust acts along -it.
    sphi, cphi = math.sin(meas[6]), math.cos(meas[6])
    sth, cth = math.sin(meas[7]), math.cos(meas[7])
    spsi, cpsi = math.sin(meas[8]), math.cos(meas[8])
    bx = cphi * sth * cpsi + sphi * spsi
    by = cphi * sth * spsi - sphi * cpsi
    bz = cphi * cth
    # tau_cmd - Omega x (J Omega) + r
    gain = dp[D_GAIN]
    ds[S_INTEG] += (tp - (wq * hz - wr * hy) + ds[S_R]) * dt
    ds[S_INTEG + 1] += (tq - (wr * hx - wp * hz) + ds[S_R + 1]) * dt
    ds[S_INTEG + 2] += (tr - (wp * hy - wq * hx) + ds[S_R + 2]) * dt
    rx = gain * (hx - ds[S_INTEG])
    ry = gain * (hy - ds[S_INTEG + 1])
    rz = gain * (hz - ds[S_INTEG + 2])
    ds[S_R], ds[S_R + 1], ds[S_R + 2] = rx, ry, rz
    # m V_dot = R (0, 0, -f_T) + m g e3 + r_F
    ds[S_LINT] += (-ft * bx + ds[S_LR]) * dt
    ds[S_LINT + 1] += (-ft * by + ds[S_LR + 1]) * dt
    ds[S_LINT + 2] += (-ft * bz + m * dp[D_G] + ds[S_LR + 2]) * dt
    fx = gain * (mvx - ds[S_LINT])
    fy = gain * (mvy - ds[S_LINT + 1])
    fz = gain * (mvz - ds[S_LINT + 2])
    ds[S_LR], ds[S_LR + 1], ds[S_LR + 2] = fx, fy, fz
    if not isolate:
        return 0
    arm = dp[D_ARM]
    rt = -(bx * fx + by * fy + bz * fz) * arm  # thrust residual (along -body z), weighted
    # Its steady bias, learnt while nothing else is seen (no rotor named, no candidate, the
    # torque residual small), is the model's mass error, not a rotor (BIAS_TAU_S).
    # Written here only (not by the reset on the ground, which the lanes' observer runs too):
    # the first isolation, or the first after a gap (the ground), holds the bias while the
    # fresh observer rises (3 / K s), so that it is not pulled toward the reset's zero.
    since = t - ds[S_BIAS_T]
    ds[S_BIAS_T] = t
    if not since <= dp[D_BIAS_GAP]:  # NaN: the first
        ds[S_BIAS_HOLD] = t + 3.0 / dp[D_GAIN]
    if (t >= ds[S_BIAS_HOLD] and ds[S_COUNT] == 0.0 and ds[S_CAND] == 0.0
            and rx * rx + ry * ry + rz * rz < dp[D_MIN_TORQUE] ** 2):
        ds[S_TBIAS] += min(1.0, since / dp[D_BIAS_TAU]) * (rt - ds[S_TBIAS])
    rt -= ds[S_TBIAS]
    # What the rotors already named explain (they stay commanded without reallocation).
    for k in range(N_ROTORS):
        if math.isnan(ds[S_NAMED + k]):
            continue
        u = ds[S_W + k] * ds[S_W + k]
        vt = c_a[0, k] * u * arm
        vx, vy, vz = c_a[1, k] * u, c_a[2, k] * u, c_a[3, k] * u
        v2 = vt * vt + vx * vx + vy * vy + vz * vz
        if v2 > 0.0:
            # r = -lambda v with 0 <= lambda <= 1: a named rotor explains at most its own
            # commanded effect (nothing, once reallocation has switched it off).
            lam = max(-1.0, min(0.0, (rt * vt + rx * vx + ry * vy + rz * vz) / v2))
            rt, rx, ry, rz = rt - lam * vt, rx - lam * vx, ry - lam * vy, rz - lam * vz
    r2 = rt * rt + rx * rx + ry * ry + rz * rz
    if r2 < dp[D_MIN_TORQUE] ** 2 or t - ds[S_LAST_T] < dp[D_SETTLE]:
        ds[S_CAND] = 0.0
        return 0
    best = 0
    best_cos = dp[D_MATCH_COS]
    for k in range(N_ROTORS):
        if not math.isnan(ds[S_NAMED + k]):
            continue
        u = ds[S_W + k] * ds[S_W + k]
        vt = c_a[0, k] * u * arm
        vx, vy, vz = c_a[1, k] * u, c_a[2, k] * u, c_a[3, k] * u
        v2 = vt * vt + vx * vx + vy * vy + vz * vz
        if v2 <= 0.0:
            continue
        dot = -(rt * vt + rx * vx + ry * vy + rz * vz)
        lam = dot / v2
        cos = dot / math.sqrt(v2 * r2)
        if lam >= dp[D_LOSS_MIN] and cos >= best_cos:
            best, best_cos = k + 1, cos
    if best == 0:
        ds[S_CAND] = 0.0
        return 0
    if ds[S_CAND] != best:
        ds[S_CAND] = best
        ds[S_CAND_T] = t
        return 0
    if t - ds[S_CAND_T] + 1e-12 < dp[D_PERSIST]:
        return 0
    ds[S_NAMED + best - 1] = t
    ds[S_COUNT] += 1.0
    ds[S_LAST_T] = t
    ds[S_CAND] = 0.0
    return best
