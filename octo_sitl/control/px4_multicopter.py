"""PX4 v1.15 multicopter attitude and rate control, allocation and motor output, as a model.

Follows PX4-Autopilot v1.15 (read, not copied; file names relative to its `src/`):
- gyro filtering, `modules/sensors/vehicle_angular_velocity/VehicleAngularVelocity.cpp`: the
  angular velocity is the gyro through a 2nd-order Butterworth low-pass (`LowPassFilter2p`,
  IMU_GYRO_CUTOFF, at the gyro rate); the angular acceleration for the D term is the backward
  difference of that *filtered* rate through a 1st-order low-pass (`AlphaFilter`,
  alpha = dt / (dt + 1 / (2 pi IMU_DGYRO_CUTOFF))). A cutoff <= 0 or >= rate / 2 disables it.
- attitude, `modules/mc_att_control/AttitudeControl/AttitudeControl.cpp`: reduced attitude
  (the shortest rotation of the body z axis onto the setpoint's), the yaw part of the rest
  scaled by MC_YAW_WEIGHT (and MC_YAW_P divided by it), error e = 2 imag(canonical(q^-1 q_d)),
  rates_sp = e .* (MC_ROLL_P, MC_PITCH_P, MC_YAW_P / w) + R^T e_z * yaw_rate_ff, then each
  axis limited to MC_ROLLRATE_MAX / MC_PITCHRATE_MAX / MC_YAWRATE_MAX (deg/s).
- rate PID, `lib/rate_control/rate_control.cpp` and `modules/mc_rate_control/
  MulticopterRateControl.cpp`: torque = K P e + i - K D d(omega_f)/dt + FF rates_sp (normalised
  torque), e = rates_sp - omega_f; the integral (gain K I, factor max(0, 1 - (e / 400 deg/s)^2),
  bounded by MC_*R_INT_LIM) is not updated while landed, nor towards a side the allocator
  reported saturated (control_allocator_status, published at most every 5 ms).
- allocation and motor output: `px4_allocation` (ControlAllocationSequentialDesaturation,
  FunctionMotors' THR_MDL_FAC and PX4 SITL's 1/1000 output steps).

Loop timing in PX4 SITL at our 250 Hz lockstep: the rate loop and the allocator run on every
gyro sample; the attitude loop runs on every attitude estimate (IMU_INTEG_RATE 250 Hz) in
another work queue, so the rate loop of step k uses the rate setpoint the attitude loop made at
step k - 1 (`Px4McModel.att_delay_steps`, default 1).

Use (all SI; body FRD, world NED; quaternions (w, x, y, z) body -> NED):

    model = Px4McModel.from_params(params)          # PX4 parameter names -> values
    ctl = Px4MulticopterControl(model)
    motors = ctl.attitude(q, gyro, q_sp, thrust=0.34, yaw_rate=0.0, landed=False, dt=0.004)
    motors = ctl.rates(gyro, rates_sp, thrust, landed, dt)   # attitude ignored
    ctl.reset()                                          # disarmed: integrals, filters
    ctl.torque_sp, ctl.rates_sp, ctl.thrust_sp, ctl.unallocated   # last step's internals

`params` missing a name take PX4 v1.15.4's default (`PX4_DEFAULTS`); `px4_params(airframe)` of
px4/airframe_files.py gives the defaults overlaid with our generated SITL airframe file, the
values real PX4 flies.
The compiled kernels (`attitude_rate_step`, `rate_step`) can be called directly on the
model's arrays from other numba code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.control.px4_allocation import (  # noqa: F401  (part of this model's API)
    MAX_ROTORS,
    YAW_MARGIN,
    allocate,
    effectiveness_matrix,
    motor_controls,
    normalised_mix,
)
from octo_sitl.control.px4_filters import (  # noqa: F401  (part of this model's API)
    alpha_coefficient,
    lowpass2p_coefficients,
)
from octo_sitl.errors import ConfigError

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

# PX4 v1.15.4 defaults of every parameter this model reads (px4_sitl_default, rc.mc_defaults;
# read from a running v1.15.4 SITL with PARAM_REQUEST_LIST).
PX4_DEFAULTS: dict[str, float] = {
    "MC_ROLL_P": 6.5, "MC_PITCH_P": 6.5, "MC_YAW_P": 2.8, "MC_YAW_WEIGHT": 0.4,
    "MC_ROLLRATE_MAX": 220.0, "MC_PITCHRATE_MAX": 220.0, "MC_YAWRATE_MAX": 200.0,
    "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003,
    "MC_ROLLRATE_FF": 0.0, "MC_ROLLRATE_K": 1.0,
    "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003,
    "MC_PITCHRATE_FF": 0.0, "MC_PITCHRATE_K": 1.0,
    "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1, "MC_YAWRATE_D": 0.0,
    "MC_YAWRATE_FF": 0.0, "MC_YAWRATE_K": 1.0,
    "MC_RR_INT_LIM": 0.3, "MC_PR_INT_LIM": 0.3, "MC_YR_INT_LIM": 0.3,
    "MC_AIRMODE": 0,
    "IMU_GYRO_CUTOFF": 40.0, "IMU_DGYRO_CUTOFF": 30.0,
    "THR_MDL_FAC": 0.0,
    "CA_ROTOR_COUNT": 0,
}
ROTOR_KEYS = ("PX", "PY", "PZ", "KM", "CT")

# (minimum, maximum, description) of each parameter, as PX4's parameter metadata bounds them
PARAM_INFO: dict[str, tuple[float, float, str]] = {
    "MC_ROLL_P": (0.0, 12.0, "roll attitude gain, 1/s"),
    "MC_PITCH_P": (0.0, 12.0, "pitch attitude gain, 1/s"),
    "MC_YAW_P": (0.0, 5.0, "yaw attitude gain, 1/s"),
    "MC_YAW_WEIGHT": (0.0, 1.0, "yaw weight of the attitude error (reduced attitude)"),
    "MC_ROLLRATE_MAX": (0.0, 1800.0, "roll rate limit, deg/s"),
    "MC_PITCHRATE_MAX": (0.0, 1800.0, "pitch rate limit, deg/s"),
    "MC_YAWRATE_MAX": (0.0, 1800.0, "yaw rate limit, deg/s"),
    **{f"MC_{ax}RATE_{k}": (lo, hi, f"{ax.lower()} rate {what}")
       for ax in ("ROLL", "PITCH", "YAW")
       for k, lo, hi, what in (("P", 0.0, 0.6, "P gain, normalised torque per rad/s"),
                               ("I", 0.0, 5.0, "I gain, normalised torque per rad"),
                               ("D", 0.0, 0.05, "D gain, normalised torque per rad/s^2"),
                               ("FF", 0.0, 0.5, "feedforward, normalised torque per rad/s"),
                               ("K", 0.01, 5.0, "controller gain K (ideal form)"))},
    "MC_RR_INT_LIM": (0.0, 1.0, "roll rate integrator limit, normalised torque"),
    "MC_PR_INT_LIM": (0.0, 1.0, "pitch rate integrator limit, normalised torque"),
    "MC_YR_INT_LIM": (0.0, 1.0, "yaw rate integrator limit, normalised torque"),
    "IMU_GYRO_CUTOFF": (0.0, 1000.0, "gyro low-pass cutoff for the controllers, Hz (0: off)"),
    "IMU_DGYRO_CUTOFF": (0.0, 1000.0, "gyro derivative (D term) low-pass cutoff, Hz (0: off)"),
    "THR_MDL_FAC": (0.0, 1.0, "thrust model factor: thrust = f u^2 + (1 - f) u"),
}

# params array layout
(P_KP_R, P_KP_P, P_KP_Y, P_YAW_W, P_RMAX_R, P_RMAX_P, P_RMAX_Y,
 P_P_R, P_P_P, P_P_Y, P_I_R, P_I_P, P_I_Y, P_D_R, P_D_P, P_D_Y, P_FF_R, P_FF_P, P_FF_Y,
 P_ILIM_R, P_ILIM_P, P_ILIM_Y,
 P_LP_B0, P_LP_B1, P_LP_B2, P_LP_A1, P_LP_A2, P_LP_ON, P_D_ALPHA,
 P_THR_FAC, P_ATT_DELAY, P_N_ROT, P_OUT_STEPS) = range(33)
N_PARAMS = 33

# state array layout
S_LP_D1 = 0  # 3: filter delay element 1 per axis
S_LP_D2 = 3  # 3: delay element 2
S_W_PREV = 6  # 3: previous filtered rate
S_ACC = 9  # 3: filtered angular acceleration
S_INT = 12  # 3: rate integral (normalised torque)
S_SAT_POS = 15  # 3: allocator saturation flags (1/0), positive side
S_SAT_NEG = 18  # 3
S_RATE_SP = 21  # 3: rate setpoint in use (rad/s)
S_RATE_SP_NEXT = 24  # 3: the attitude loop's newest output (used next step when delayed)
S_TORQUE = 27  # 3: normalised torque setpoint of the last step
S_UNALLOC = 30  # 3: unallocated normalised torque of the last step
S_THRUST = 33  # normalised collective thrust of the last step
S_STATUS_AGE = 34  # s since the last allocator status
S_INIT = 35  # filters initialised (1) or not (0)
S_OMEGA_F = 36  # 3: filtered rate of the last step
N_STATE = 39

STATUS_INTERVAL = 0.005  # s, control_allocator_status publication interval
I_FACTOR_RATE = math.radians(400.0)  # rad/s, RateControl's integral attenuation scale


def rotor_param_names(count: int) -> list[str]:
    """CA_ROTORn_PX/PY/PZ/KM/CT for n < count."""
    return [f"CA_ROTOR{i}_{k}" for i in range(count) for k in ROTOR_KEYS]


def px4_defaults() -> dict[str, float]:
    """A copy of PX4_DEFAULTS."""
    return dict(PX4_DEFAULTS)


def _num(params: Mapping[str, float], name: str) -> float:
    v = params.get(name, PX4_DEFAULTS.get(name))
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"PX4 parameter {name} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise ConfigError(f"PX4 parameter {name} must be finite, got {v!r}")
    return f


@dataclass(frozen=True)
class Px4McModel:
    """Arrays for the compiled PX4 kernels, built from PX4 parameters.

    `mix` (n x 4): columns roll, pitch, yaw, thrust z of PX4's normalised allocation; `eff`
    (4 x n): the matching rows of the effectiveness times the scales (allocated normalised
    control = eff @ actuators); `torque_scale` (3,): N m of body torque per unit of normalised
    torque (roll, pitch, yaw) = 1 / PX4's scale; `thrust_scale`: N of collective thrust per
    unit of normalised thrust."""

    params: np.ndarray  # (N_PARAMS,)
    mix: np.ndarray  # (n, 4)
    eff: np.ndarray  # (4, n)
    torque_scale: np.ndarray  # (3,) N m
    thrust_scale: float  # N
    rate_hz: float
    att_delay_steps: int

    @property
    def rotor_count(self) -> int:
        return int(self.mix.shape[0])

    @classmethod
    def from_params(cls, params: Mapping[str, float], rate_hz: float = 250.0,
                    att_delay_steps: int = 1, output_steps: int = 1000) -> Px4McModel:
        """Build from PX4 parameter names (missing: PX4_DEFAULTS); `rate_hz` is the gyro and
        control rate (PX4 SITL on our plant: 250 Hz); `output_steps`: motor controls rounded
        to 1 / output_steps (PX4 SITL's PWM resolution; 0 = not rounded)."""
        g = lambda name: _num(params, name)  # noqa: E731
        e = effectiveness_matrix(params)
        mix6, scale = normalised_mix(e)
        cols = [0, 1, 2, 5]
        mix = np.ascontiguousarray(mix6[:, cols])
        eff = np.ascontiguousarray(e[cols, :] * scale[cols][:, None])
        yaw_w = min(1.0, max(0.0, g("MC_YAW_WEIGHT")))
        kp_yaw = g("MC_YAW_P") / yaw_w if yaw_w > 1e-4 else g("MC_YAW_P")
        p = np.zeros(N_PARAMS)
        p[P_KP_R], p[P_KP_P], p[P_KP_Y], p[P_YAW_W] = g("MC_ROLL_P"), g("MC_PITCH_P"), kp_yaw, \
            yaw_w
        for i, ax in enumerate(("ROLL", "PITCH", "YAW")):
            k = g(f"MC_{ax}RATE_K")
            p[P_RMAX_R + i] = math.radians(g(f"MC_{ax}RATE_MAX"))
            p[P_P_R + i] = k * g(f"MC_{ax}RATE_P")
            p[P_I_R + i] = k * g(f"MC_{ax}RATE_I")
            p[P_D_R + i] = k * g(f"MC_{ax}RATE_D")
            p[P_FF_R + i] = g(f"MC_{ax}RATE_FF")
            p[P_ILIM_R + i] = g(f"MC_{ax[0]}R_INT_LIM")
        b0, b1, b2, a1, a2, on = lowpass2p_coefficients(rate_hz, g("IMU_GYRO_CUTOFF"))
        p[P_LP_B0:P_LP_ON + 1] = b0, b1, b2, a1, a2, on
        p[P_D_ALPHA] = alpha_coefficient(rate_hz, g("IMU_DGYRO_CUTOFF"))
        fac = g("THR_MDL_FAC")
        if not 0.0 <= fac <= 1.0:
            raise ConfigError(f"THR_MDL_FAC must be in [0, 1], got {fac}")
        p[P_THR_FAC] = fac
        p[P_ATT_DELAY] = float(att_delay_steps)
        p[P_N_ROT] = float(mix.shape[0])
        p[P_OUT_STEPS] = float(max(0, int(output_steps)))
        if int(g("MC_AIRMODE")) != 0:
            raise ConfigError("MC_AIRMODE other than 0 (disabled) is not modelled")
        return cls(p, mix, eff, 1.0 / scale[:3], 1.0 / scale[5], float(rate_hz),
                   int(att_delay_steps))


# ---------------------------------------------------------------- compiled kernels


@nb.njit(**_JIT)
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@nb.njit(**_JIT)
def _canonical(q0, q1, q2, q3):
    eps = 1.1920929e-07
    for v in (q0, q1, q2, q3):
        if abs(v) > eps:
            if v < 0.0:
                return -q0, -q1, -q2, -q3
            return q0, q1, q2, q3
    return q0, q1, q2, q3


@nb.njit(**_JIT)
def _dcm_z(q0, q1, q2, q3):
    return (2.0 * (q0 * q2 + q1 * q3), 2.0 * (q2 * q3 - q0 * q1),
            q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)


@nb.njit(**_JIT)
def euler_to_quaternion(phi, theta, psi):
    """ZYX Euler angles (rad) -> quaternion (w, x, y, z) body -> NED."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@nb.njit(**_JIT)
def attitude_law(q, q_sp, yaw_rate, p, out):
    """AttitudeControl::update: rate setpoint (rad/s, body) for attitude q towards q_sp with
    the world-z yaw rate feedforward `yaw_rate` (rad/s), written to out[0:3]."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    q0, q1, q2, q3 = q0 / n, q1 / n, q2 / n, q3 / n
    d0, d1, d2, d3 = q_sp[0], q_sp[1], q_sp[2], q_sp[3]
    n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3)
    d0, d1, d2, d3 = d0 / n, d1 / n, d2 / n, d3 / n
    ez = _dcm_z(q0, q1, q2, q3)
    ezd = _dcm_z(d0, d1, d2, d3)
    # quaternion rotating ez onto ezd (matrix::Quaternion(src, dst))
    cx = ez[1] * ezd[2] - ez[2] * ezd[1]
    cy = ez[2] * ezd[0] - ez[0] * ezd[2]
    cz = ez[0] * ezd[1] - ez[1] * ezd[0]
    dt = ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dt < 0.0:
        ax, ay, az = abs(ez[0]), abs(ez[1]), abs(ez[2])
        if ax < ay:
            v = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            v = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        r0 = 0.0
        cx = ez[1] * v[2] - ez[2] * v[1]
        cy = ez[2] * v[0] - ez[0] * v[2]
        cz = ez[0] * v[1] - ez[1] * v[0]
    else:
        r0 = dt + math.sqrt((ez[0] ** 2 + ez[1] ** 2 + ez[2] ** 2)
                            * (ezd[0] ** 2 + ezd[1] ** 2 + ezd[2] ** 2))
    n = math.sqrt(r0 * r0 + cx * cx + cy * cy + cz * cz)
    r0, r1, r2, r3 = r0 / n, cx / n, cy / n, cz / n
    if abs(r1) > 1.0 - 1e-5 or abs(r2) > 1.0 - 1e-5:
        r0, r1, r2, r3 = d0, d1, d2, d3
    else:
        r0, r1, r2, r3 = _qmul(r0, r1, r2, r3, q0, q1, q2, q3)
    # mix full and reduced desired attitude
    m = _qmul(r0, -r1, -r2, -r3, d0, d1, d2, d3)
    m0, m1, m2, m3 = _canonical(m[0], m[1], m[2], m[3])
    m0 = min(1.0, max(-1.0, m0))
    m3 = min(1.0, max(-1.0, m3))
    w = p[P_YAW_W]
    qd = _qmul(r0, r1, r2, r3, math.cos(w * math.acos(m0)), 0.0, 0.0,
               math.sin(w * math.asin(m3)))
    e = _qmul(q0, -q1, -q2, -q3, qd[0], qd[1], qd[2], qd[3])
    e0, e1, e2, e3 = _canonical(e[0], e[1], e[2], e[3])
    # yaw rate feedforward: world z in body axes
    zb = _dcm_z(q0, -q1, -q2, -q3)
    ff = yaw_rate if yaw_rate == yaw_rate else 0.0
    err = (e1, e2, e3)
    for i in range(3):
        r = 2.0 * err[i] * p[P_KP_R + i] + zb[i] * ff
        lim = p[P_RMAX_R + i]
        out[i] = min(lim, max(-lim, r))


@nb.njit(**_JIT)
def _filter_gyro(gyro, dt, p, s):
    """VehicleAngularVelocity: filtered rate -> s[S_OMEGA_F..], derivative -> s[S_ACC..]."""
    b0, b1, b2, a1, a2 = p[P_LP_B0], p[P_LP_B1], p[P_LP_B2], p[P_LP_A1], p[P_LP_A2]
    on = p[P_LP_ON] > 0.5
    alpha = p[P_D_ALPHA]
    inv_dt = 1.0 / min(0.02, max(2e-5, dt))
    if s[S_INIT] < 0.5:
        for i in range(3):
            if on:
                dval = gyro[i] / (b0 + b1 + b2)
                s[S_LP_D1 + i] = dval
                s[S_LP_D2 + i] = dval
            s[S_W_PREV + i] = gyro[i]
            s[S_ACC + i] = 0.0
        s[S_INIT] = 1.0
    for i in range(3):
        x = gyro[i]
        if on:
            d0 = x - s[S_LP_D1 + i] * a1 - s[S_LP_D2 + i] * a2
            y = d0 * b0 + s[S_LP_D1 + i] * b1 + s[S_LP_D2 + i] * b2
            s[S_LP_D2 + i] = s[S_LP_D1 + i]
            s[S_LP_D1 + i] = d0
        else:
            y = x
        acc = (y - s[S_W_PREV + i]) * inv_dt
        s[S_ACC + i] += alpha * (acc - s[S_ACC + i])
        s[S_W_PREV + i] = y
        s[S_OMEGA_F + i] = y


@nb.njit(**_JIT)
def rate_step(gyro, thrust, landed, dt, p, mix, eff, s, act, out):
    """Gyro filter, rate PID on s[S_RATE_SP..] (set by the caller or the attitude loop),
    allocation, motor output -> out (n motor controls). Updates the state `s`."""
    _filter_gyro(gyro, dt, p, s)
    torque = np.empty(3)
    for i in range(3):
        sp = s[S_RATE_SP + i]
        e = sp - s[S_OMEGA_F + i]
        torque[i] = (p[P_P_R + i] * e + s[S_INT + i] - p[P_D_R + i] * s[S_ACC + i]
                     + p[P_FF_R + i] * sp)
        if not landed:
            if s[S_SAT_POS + i] > 0.5:
                e = min(e, 0.0)
            if s[S_SAT_NEG + i] > 0.5:
                e = max(e, 0.0)
            f = e / I_FACTOR_RATE
            f = max(0.0, 1.0 - f * f)
            ri = s[S_INT + i] + f * p[P_I_R + i] * e * dt
            if ri == ri:
                lim = p[P_ILIM_R + i]
                s[S_INT + i] = min(lim, max(-lim, ri))
        if not torque[i] == torque[i]:
            torque[i] = 0.0
        s[S_TORQUE + i] = torque[i]
    th = thrust if thrust == thrust else 0.0
    th = min(1.0, max(0.0, th))
    s[S_THRUST] = th
    unalloc = np.empty(3)
    allocate(torque, th, mix, eff, p, act, unalloc)
    n = mix.shape[0]
    motor_controls(act, p[P_THR_FAC], n, out, p[P_OUT_STEPS])
    # control_allocator_status at most every STATUS_INTERVAL: saturation flags for the PID
    s[S_STATUS_AGE] += dt
    for i in range(3):
        s[S_UNALLOC + i] = unalloc[i]
    if s[S_STATUS_AGE] >= STATUS_INTERVAL - 1e-9:
        s[S_STATUS_AGE] = 0.0
        achieved = unalloc[0] ** 2 + unalloc[1] ** 2 + unalloc[2] ** 2 < 1e-6
        for i in range(3):
            s[S_SAT_POS + i] = 1.0 if (not achieved and unalloc[i] > 1.1920929e-07) else 0.0
            s[S_SAT_NEG + i] = 1.0 if (not achieved and unalloc[i] < -1.1920929e-07) else 0.0


@nb.njit(**_JIT)
def attitude_rate_step(q, gyro, q_sp, yaw_rate, thrust, landed, dt, p, mix, eff, s, act, out):
    """One PX4 control step from an attitude setpoint: the attitude law makes the rate
    setpoint (used this step, or the next one with a one-step attitude delay), then
    `rate_step`."""
    new_sp = np.empty(3)
    attitude_law(q, q_sp, yaw_rate, p, new_sp)
    if p[P_ATT_DELAY] > 0.5:
        for i in range(3):
            s[S_RATE_SP + i] = s[S_RATE_SP_NEXT + i]
            s[S_RATE_SP_NEXT + i] = new_sp[i]
    else:
        for i in range(3):
            s[S_RATE_SP + i] = new_sp[i]
            s[S_RATE_SP_NEXT + i] = new_sp[i]
    rate_step(gyro, thrust, landed, dt, p, mix, eff, s, act, out)


# ---------------------------------------------------------------- Python wrapper


class Px4MulticopterControl:
    """The PX4 model with its state; one call per control step (SI, FRD / NED)."""

    def __init__(self, model: Px4McModel) -> None:
        self.state = np.zeros(N_STATE)
        self._q = np.zeros(4)
        self._q_sp = np.zeros(4)
        self._gyro = np.zeros(3)
        self.configure(model)

    def configure(self, model: Px4McModel) -> None:
        """Use new parameters; the integrals and filter states are kept (bumpless)."""
        self.model = model
        self._act = np.zeros(model.rotor_count)
        self.motors = np.zeros(model.rotor_count)

    def reset(self) -> None:
        """Disarmed / on the ground before arming: integrals, filters, setpoints to zero."""
        self.state[:] = 0.0
        self.motors[:] = 0.0

    def attitude(self, q, gyro, q_sp, thrust: float, yaw_rate: float = 0.0,
                 landed: bool = False, dt: float = 0.004) -> np.ndarray:
        """Attitude q and setpoint q_sp (w, x, y, z, body -> NED), gyro (rad/s, body, bias
        removed), normalised thrust [0, 1], yaw rate feedforward (rad/s about world z) ->
        motor controls (n,) in [0, 1] (a view, overwritten by the next call)."""
        m = self.model
        self._q[:] = q
        self._q_sp[:] = q_sp
        self._gyro[:] = gyro
        attitude_rate_step(self._q, self._gyro, self._q_sp, float(yaw_rate), float(thrust),
                           bool(landed), float(dt), m.params, m.mix, m.eff, self.state,
                           self._act, self.motors)
        return self.motors

    def rates(self, gyro, rates_sp, thrust: float, landed: bool = False,
              dt: float = 0.004) -> np.ndarray:
        """Body-rate setpoint (rad/s; NaN components: hold the measured rate, as PX4) ->
        motor controls (n,)."""
        m = self.model
        self._gyro[:] = gyro
        s = self.state
        for i in range(3):
            v = float(rates_sp[i])
            s[S_RATE_SP + i] = v if math.isfinite(v) else s[S_OMEGA_F + i]
            s[S_RATE_SP_NEXT + i] = s[S_RATE_SP + i]
        rate_step(self._gyro, float(thrust), bool(landed), float(dt), m.params, m.mix, m.eff,
                  s, self._act, self.motors)
        return self.motors

    @property
    def rates_sp(self) -> np.ndarray:
        """Rate setpoint used in the last step, rad/s."""
        return self.state[S_RATE_SP:S_RATE_SP + 3].copy()

    @property
    def torque_sp(self) -> np.ndarray:
        """Normalised torque setpoint of the last step (times `model.torque_scale`: N m)."""
        return self.state[S_TORQUE:S_TORQUE + 3].copy()

    @property
    def thrust_sp(self) -> float:
        """Normalised collective thrust of the last step."""
        return float(self.state[S_THRUST])

    @property
    def unallocated(self) -> np.ndarray:
        """Normalised torque the allocator could not produce in the last step."""
        return self.state[S_UNALLOC:S_UNALLOC + 3].copy()

    @property
    def integral(self) -> np.ndarray:
        """Rate integrals (normalised torque)."""
        return self.state[S_INT:S_INT + 3].copy()

    @property
    def filtered_rates(self) -> np.ndarray:
        """The low-passed gyro the rate loop used in the last step, rad/s."""
        return self.state[S_OMEGA_F:S_OMEGA_F + 3].copy()
