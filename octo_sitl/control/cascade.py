"""The paper's flight controller (Sec. 3, SPEC §4), compiled: navigation PIV -> tilt limit ->
attitude PIV -> altitude thrust compensation -> Moore-Penrose allocation -> rotor limits.

One `control_step` serves every consumer (the in-process flight loop, the fake autopilot,
the companion). Frames: world NED, body FRD; SI units.

Measurement `meas` (12): x, y, z, vx, vy, vz (NED), phi, theta, psi (ZYX), p, q, r (body).
Reference `ref` (7): x, y, z, psi, vx, vy, vz.
Integrators `integ` (N_INTEG: six integrals, then the last rotor-saturation count) and gains
`gains` (6, 3) use the fuzzy system order (x, y, z, roll, pitch, yaw) and (kp, kv, ki).
The two layers can run separately: `position_control` -> attitude setpoint ->
`attitude_control` (the companion's `attitude` output level splits there).
Outputs: `gamma` (4) = (f_T, tau_phi, tau_theta, tau_psi) fed to allocation, `w_cmd` (8)
rotor speed commands (rad/s), `aux` (4) = (phi_d, theta_d after the tilt limit, commanded
disturbance torque, number of rotors at a limit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.control.allocation import allocate_reduced
from octo_sitl.control.fuzzy import ATTITUDE_RATE_INPUTS, schedule
from octo_sitl.errors import ConfigError
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.disturbance import Disturbance
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import allocation, effectiveness

# Flat controller parameter array layout.
C_MASS = 0  # kg
C_G = 1  # m/s^2
C_FZ_LO = 2  # N, Table 7
C_FZ_HI = 3
C_TAU_LO = 4  # N m, Table 7
C_TAU_HI = 5
C_TILT_MAX = 6  # rad
C_MIN_COS = 7  # lower bound of cos(phi) cos(theta)
C_U_MIN = 8  # (rad/s)^2, Eq. (28)
C_U_MAX = 9
C_FUZZY = 10  # 1: fuzzy gain scheduling, 0: fixed gains
C_DIST_CMD = 11  # 1: disturbance added to the commanded roll torque (Fig. 15a)
C_DIST_A = 12  # N m
C_DIST_B = 13  # s
C_DIST_C = 14  # s
C_NAV_SIGN = 15  # +1: Eq. (26) corrected for NED (SPEC §4); -1: as printed (diverges)
C_REALLOC = 16  # 1: rotors switched off, allocation.allocate_reduced (control/allocation.py)
C_ROTOR_OFF = 17  # 17..27: allocation.remove_rotor's tail (off mask 8, yaw row 3)
C_SCHED_TAU = 28  # s, low-pass time constant of the attitude schedulers' rate-error input
C_SCHED_INPUT = 29  # index in fuzzy.ATTITUDE_RATE_INPUTS of what the attitude schedulers read
N_CPARAMS = 30

# C_SCHED_INPUT values (fuzzy.ATTITUDE_RATE_INPUTS, the gain set's attitude_rate_input).
SCHED_RATE_ERROR = 0.0  # the paper: |Omega~| = |Omega_d - Omega|, unfiltered (SPEC §5)
SCHED_FILTERED_SETPOINT_RATE = 1.0  # |Omega_ref - Omega| low-passed with C_SCHED_TAU

# Time constant of the low-pass on the attitude schedulers' rate-error input (docs/gain_sets.md,
# "Delay robustness"): the scheduler follows manoeuvre-scale errors (quintic transitions of
# 2 s, the 1 s disturbance) but not the loop's own ringing or gyro noise.
SCHEDULE_RATE_FILTER = 0.3  # s

# Indices into integ / gains (fuzzy system order).
AX_X, AX_Y, AX_Z, AX_ROLL, AX_PITCH, AX_YAW = 0, 1, 2, 3, 4, 5
KP, KV, KI = 0, 1, 2

A_PHI_D, A_THETA_D, A_DIST_CMD, A_N_SAT = 0, 1, 2, 3

# Controller state `integ` (N_INTEG): the six integral terms ki int(e) (each integrates its
# scheduled ki times the error, so a gain change never rescales what is stored), the number of
# rotors at a limit in the last allocation (for anti-windup of the outer layer), then the
# attitude schedulers' state: a flag, the last attitude setpoint and the low-passed rate errors.
I_ROTOR_SAT = 6
I_RATE_INIT = 7  # 0: fresh, 1: last step had an attitude setpoint, 2: a body-rate setpoint
I_PREV_SP = 8  # 3: phi_d, theta_d, psi_d of the last step (rad)
I_SCHED_RATE = 11  # 3: low-passed rate errors Omega_ref - Omega read by the roll, pitch, yaw
N_INTEG = 14  # schedulers (rad/s)

# Attitude setpoint `att_sp` (N_ATT_SP) between the layers: phi_d, theta_d, psi_d (rad),
# f_T (N), body-rate setpoint p_d, q_d, r_d (rad/s), rates-only flag.
AS_PHI, AS_THETA, AS_PSI, AS_THRUST, AS_P, AS_Q, AS_R, AS_RATES_ONLY = range(8)
N_ATT_SP = 8

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@dataclass(frozen=True)
class ControllerModel:
    """Arrays for the compiled controller, built from an Airframe."""

    params: np.ndarray  # (N_CPARAMS,)
    pinv: np.ndarray  # (8, 4) Moore-Penrose inverse of C_A (Eq. 10)
    fuzzy_inputs: np.ndarray  # (6, 2, 3, 4)
    fuzzy_outputs: np.ndarray  # (6, 3, 3, 4)
    fuzzy_rules: np.ndarray  # (3, 3)
    fuzzy_input_max: np.ndarray  # (6, 2)
    fixed_gains: np.ndarray  # (6, 3)

    @classmethod
    def build(
        cls,
        airframe: Airframe,
        *,
        fuzzy: bool = True,
        tilt_max: float | None = None,
        disturbance: Disturbance | None = None,
        printed_eq26: bool = False,
        schedule_rate_filter: float = SCHEDULE_RATE_FILTER,
    ) -> ControllerModel:
        """Controller for `airframe`; the disturbance enters here only when placed in the
        command. `printed_eq26` selects the paper's printed (inverted) Eq. (26) signs;
        the attitude schedulers read `airframe.fuzzy.attitude_rate_input` (the gain set's);
        `schedule_rate_filter` (s) is the low-pass of its "filtered_setpoint_rate"."""
        c = np.zeros(N_CPARAMS)
        c[C_MASS] = airframe.mass
        c[C_G] = airframe.gravity
        c[C_FZ_LO], c[C_FZ_HI] = airframe.force_z_limit
        c[C_TAU_LO], c[C_TAU_HI] = airframe.torque_limit
        tilt = airframe.tilt_max if tilt_max is None else tilt_max
        if not (0.0 < tilt < math.pi / 2):
            raise ConfigError(f"tilt limit must be in (0, 90) deg, got {math.degrees(tilt):g}")
        c[C_TILT_MAX] = tilt
        c[C_MIN_COS] = airframe.min_cos_tilt
        c[C_U_MIN] = airframe.rotor_speed_min**2
        c[C_U_MAX] = airframe.rotor_speed_max**2
        c[C_FUZZY] = 1.0 if fuzzy else 0.0
        d = disturbance or Disturbance(placement="off")
        c[C_DIST_CMD] = 1.0 if d.placement == "command" else 0.0
        c[C_DIST_A], c[C_DIST_B], c[C_DIST_C] = d.amplitude, d.peak_time, d.width
        c[C_NAV_SIGN] = -1.0 if printed_eq26 else 1.0
        if not (math.isfinite(schedule_rate_filter) and schedule_rate_filter >= 0.0):
            raise ConfigError(f"schedule rate filter must be >= 0 s, got {schedule_rate_filter!r}")
        c[C_SCHED_TAU] = schedule_rate_filter
        f = airframe.fuzzy
        c[C_SCHED_INPUT] = float(ATTITUDE_RATE_INPUTS.index(f.attitude_rate_input))
        return cls(
            params=c,
            pinv=np.ascontiguousarray(allocation(effectiveness(airframe))),
            fuzzy_inputs=np.ascontiguousarray(f.inputs),
            fuzzy_outputs=np.ascontiguousarray(f.outputs),
            fuzzy_rules=np.ascontiguousarray(f.rules),
            fuzzy_input_max=np.ascontiguousarray(f.input_max),
            fixed_gains=np.ascontiguousarray(airframe.fixed_gains, dtype=np.float64),
        )

    def initial_gains(self) -> np.ndarray:
        """Gains before the first scheduling: the fixed set (replaced at once when fuzzy)."""
        return self.fixed_gains.copy()


@nb.njit(**_JIT)
def _sat(v: float, lo: float, hi: float) -> float:
    """Sat() of Eq. (16), (20), (28)."""
    return lo if v < lo else (hi if v > hi else v)


@nb.njit(**_JIT)
def _wrap_pi(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


@nb.njit(**_JIT)
def _schedule_axis(i, e, de, fz_in, fz_out, rules, in_max, gains):
    schedule(fz_in[i], fz_out[i], rules, in_max[i], abs(e), abs(de), gains[i])


@nb.njit(**_JIT)
def _frozen(saturated: bool, error: float, output: float) -> bool:
    """Conditional-integration anti-windup: hold the integrator while the output is saturated
    and the error would push it further into saturation."""
    return saturated and error * output > 0.0


@nb.njit(**_JIT)
def position_control(meas, ref, dt, do_schedule, cp, fz_in, fz_out, rules, in_max, integ, gains,
                     att_sp):
    """Outer layer: navigation PIV (Eq. 24-26) and altitude PIV with thrust compensation
    (Eq. 15-18) -> attitude setpoint `att_sp` (phi_d, theta_d after the tilt limit, psi_d,
    f_T, zero rate feedforward). Updates the x, y, z integral terms (integ += ki e dt)."""
    x, y, z = meas[0], meas[1], meas[2]
    vx, vy, vz = meas[3], meas[4], meas[5]
    phi, theta, psi = meas[6], meas[7], meas[8]
    fuzzy = do_schedule and cp[C_FUZZY] != 0.0

    # Navigation PIV, Eq. (24)-(25), and altitude PIV, Eq. (15).
    ex, ey, ez = ref[0] - x, ref[1] - y, ref[2] - z
    evx, evy, evz = ref[4] - vx, ref[5] - vy, ref[6] - vz
    if fuzzy:
        _schedule_axis(AX_X, ex, evx, fz_in, fz_out, rules, in_max, gains)
        _schedule_axis(AX_Y, ey, evy, fz_in, fz_out, rules, in_max, gains)
        _schedule_axis(AX_Z, ez, evz, fz_in, fz_out, rules, in_max, gains)
    fx = gains[AX_X, KP] * ex + gains[AX_X, KV] * evx + integ[AX_X]
    fy = gains[AX_Y, KP] * ey + gains[AX_Y, KV] * evy + integ[AX_Y]
    fz = gains[AX_Z, KP] * ez + gains[AX_Z, KV] * evz + integ[AX_Z]

    # Eq. (26) with the NED-corrected signs (SPEC §4 erratum), then the tilt limit.
    sg = cp[C_NAV_SIGN]
    s_psi, c_psi = math.sin(psi), math.cos(psi)
    phi_d_raw = sg * (-fx * s_psi + fy * c_psi)
    theta_d_raw = sg * (-fx * c_psi - fy * s_psi)
    tilt = cp[C_TILT_MAX]
    phi_d = _sat(phi_d_raw, -tilt, tilt)
    theta_d = _sat(theta_d_raw, -tilt, tilt)
    tilt_limited = phi_d != phi_d_raw or theta_d != theta_d_raw

    # Eq. (16)-(18): saturated altitude force and the tilt-compensated thrust.
    fz_sat = _sat(fz, cp[C_FZ_LO], cp[C_FZ_HI])
    cc = max(math.cos(phi) * math.cos(theta), cp[C_MIN_COS])
    f_t = max((cp[C_MASS] * cp[C_G] - fz_sat) / cc, 0.0)

    # Integrators (forward Euler) with anti-windup; rotor saturation from the last allocation.
    rotors_sat = integ[I_ROTOR_SAT] > 0.0
    if not _frozen(tilt_limited, ex, fx):
        integ[AX_X] += gains[AX_X, KI] * ex * dt
    if not _frozen(tilt_limited, ey, fy):
        integ[AX_Y] += gains[AX_Y, KI] * ey * dt
    if not (_frozen(fz_sat != fz, ez, fz) or _frozen(rotors_sat, ez, fz)):
        integ[AX_Z] += gains[AX_Z, KI] * ez * dt

    att_sp[AS_PHI] = phi_d
    att_sp[AS_THETA] = theta_d
    att_sp[AS_PSI] = ref[3]
    att_sp[AS_THRUST] = f_t
    att_sp[AS_P] = 0.0
    att_sp[AS_Q] = 0.0
    att_sp[AS_R] = 0.0
    att_sp[AS_RATES_ONLY] = 0.0


@nb.njit(**_JIT)
def allocate(gamma, cp, pinv, w_cmd):
    """U = pinv(C_A) Gamma (Eq. 10-11), clipped to the rotor limits (Eq. 28); w_cmd = sqrt(U)
    in rad/s. Returns the number of rotors at a limit. After a rotor failure (C_REALLOC) the
    reduced allocation of control/allocation.py."""
    u_lo, u_hi = cp[C_U_MIN], cp[C_U_MAX]
    if cp[C_REALLOC] != 0.0:
        return allocate_reduced(gamma, pinv, u_lo, u_hi, cp[C_ROTOR_OFF:], w_cmd)
    n_sat = 0
    for k in range(8):
        u = (pinv[k, 0] * gamma[0] + pinv[k, 1] * gamma[1] + pinv[k, 2] * gamma[2]
             + pinv[k, 3] * gamma[3])
        if u <= u_lo:
            u = u_lo
            n_sat += 1
        elif u >= u_hi:
            u = u_hi
            n_sat += 1
        w_cmd[k] = math.sqrt(u)
    return n_sat


@nb.njit(**_JIT)
def _schedule_rates(att_sp, dt, cp, integ, meas, rates_only):
    """Update the attitude schedulers' rate inputs in `integ` (I_SCHED_RATE).

    Each reads the rate error against a rate reference, Omega_ref - Omega, low-passed with
    C_SCHED_TAU. Omega_ref is the rate of change of the attitude setpoint (small angles: Euler
    rates as body rates), or the body-rate setpoint itself: the derivative of the error the
    scheduler classifies, so a tracked manoeuvre is not read as a big error (SPEC §4 allows
    Omega_ref != 0 when justified; docs/gain_sets.md). The low-pass keeps the loop's own
    ringing and gyro noise out of the schedule. The control law's kv term is unchanged.
    """
    tau = cp[C_SCHED_TAU]
    a = dt / (tau + dt) if tau > 0.0 else 1.0
    first = integ[I_RATE_INIT] == 0.0  # nothing to filter from yet
    no_prev = integ[I_RATE_INIT] != 1.0  # no attitude setpoint in the last step
    for i in range(3):
        if rates_only:
            ref = att_sp[AS_P + i]
        elif no_prev:
            ref = 0.0
        else:
            d = att_sp[AS_PHI + i] - integ[I_PREV_SP + i]
            ref = (_wrap_pi(d) if i == 2 else d) / dt
        integ[I_PREV_SP + i] = att_sp[AS_PHI + i]
        e_rate = ref - meas[9 + i]
        if first:
            integ[I_SCHED_RATE + i] = e_rate
        else:
            integ[I_SCHED_RATE + i] += a * (e_rate - integ[I_SCHED_RATE + i])
    integ[I_RATE_INIT] = 2.0 if rates_only else 1.0


@nb.njit(**_JIT)
def attitude_control(t, meas, att_sp, dt, do_schedule, cp, pinv, fz_in, fz_out, rules, in_max,
                     integ, gains, gamma, w_cmd, aux):
    """Inner layer: attitude PIV (Eq. 19-23) on `att_sp` -> Gamma -> allocation.

    With att_sp[AS_RATES_ONLY] set, only the velocity term acts: tau = kv (Omega_d - Omega)
    (a body-rate setpoint); otherwise tau = kp eta~ + kv Omega~ + ki int(eta~), Omega~ = -Omega.
    The schedulers read |eta~| and, by C_SCHED_INPUT, the paper's |Omega~| (SCHED_RATE_ERROR)
    or the low-passed rate error against the setpoint's rate (`_schedule_rates`, which runs
    in both modes so that a switch of mode finds its filter state current).
    """
    phi, theta, psi = meas[6], meas[7], meas[8]
    rates_only = att_sp[AS_RATES_ONLY] != 0.0
    _schedule_rates(att_sp, dt, cp, integ, meas, rates_only)
    ep, eq, er = att_sp[AS_P] - meas[9], att_sp[AS_Q] - meas[10], att_sp[AS_R] - meas[11]
    if rates_only:
        e_phi = e_theta = e_psi = 0.0
    else:
        e_phi = att_sp[AS_PHI] - phi
        e_theta = att_sp[AS_THETA] - theta
        e_psi = _wrap_pi(att_sp[AS_PSI] - psi)
    fuzzy = do_schedule and cp[C_FUZZY] != 0.0
    if fuzzy:
        if cp[C_SCHED_INPUT] == SCHED_RATE_ERROR:
            rp, rq, rr = ep, eq, er
        else:
            rp, rq, rr = integ[I_SCHED_RATE], integ[I_SCHED_RATE + 1], integ[I_SCHED_RATE + 2]
        _schedule_axis(AX_ROLL, e_phi, rp, fz_in, fz_out, rules, in_max, gains)
        _schedule_axis(AX_PITCH, e_theta, rq, fz_in, fz_out, rules, in_max, gains)
        _schedule_axis(AX_YAW, e_psi, rr, fz_in, fz_out, rules, in_max, gains)
    ki_on = 0.0 if rates_only else 1.0
    t_lo, t_hi = cp[C_TAU_LO], cp[C_TAU_HI]
    tau_phi = gains[AX_ROLL, KP] * e_phi + gains[AX_ROLL, KV] * ep + ki_on * integ[AX_ROLL]
    tau_theta = (gains[AX_PITCH, KP] * e_theta + gains[AX_PITCH, KV] * eq
                 + ki_on * integ[AX_PITCH])
    tau_psi = gains[AX_YAW, KP] * e_psi + gains[AX_YAW, KV] * er + ki_on * integ[AX_YAW]
    tau_phi_sat = _sat(tau_phi, t_lo, t_hi)
    tau_theta_sat = _sat(tau_theta, t_lo, t_hi)
    tau_psi_sat = _sat(tau_psi, t_lo, t_hi)

    # The roll disturbance placed in the command (Fig. 15a).
    dist = 0.0
    if cp[C_DIST_CMD] != 0.0:
        dc = t - cp[C_DIST_B]
        dist = cp[C_DIST_A] * math.exp(-dc * dc / (2.0 * cp[C_DIST_C] * cp[C_DIST_C]))
    gamma[0] = att_sp[AS_THRUST]
    gamma[1] = _sat(tau_phi_sat + dist, t_lo, t_hi)
    gamma[2] = tau_theta_sat
    gamma[3] = tau_psi_sat
    n_sat = allocate(gamma, cp, pinv, w_cmd)
    rotors_sat = n_sat > 0

    if not (_frozen(tau_phi_sat != tau_phi or rotors_sat, e_phi, tau_phi)):
        integ[AX_ROLL] += gains[AX_ROLL, KI] * e_phi * dt
    if not (_frozen(tau_theta_sat != tau_theta or rotors_sat, e_theta, tau_theta)):
        integ[AX_PITCH] += gains[AX_PITCH, KI] * e_theta * dt
    if not (_frozen(tau_psi_sat != tau_psi or rotors_sat, e_psi, tau_psi)):
        integ[AX_YAW] += gains[AX_YAW, KI] * e_psi * dt
    integ[I_ROTOR_SAT] = n_sat

    aux[A_PHI_D] = att_sp[AS_PHI]
    aux[A_THETA_D] = att_sp[AS_THETA]
    aux[A_DIST_CMD] = dist
    aux[A_N_SAT] = n_sat


@nb.njit(**_JIT)
def control_step(t, meas, ref, dt, do_schedule, cp, pinv, fz_in, fz_out, rules, in_max,
                 integ, gains, gamma, w_cmd, aux):
    """One controller period of dt seconds at time t: both layers (see the module docstring).

    When `do_schedule` and fuzzy scheduling is on, the six Mamdani systems re-schedule the
    gains from this step's errors before they are used.
    """
    att_sp = np.empty(N_ATT_SP)
    position_control(meas, ref, dt, do_schedule, cp, fz_in, fz_out, rules, in_max, integ, gains,
                     att_sp)
    attitude_control(t, meas, att_sp, dt, do_schedule, cp, pinv, fz_in, fz_out, rules, in_max,
                     integ, gains, gamma, w_cmd, aux)


@nb.njit(**_JIT)
def measurement_from_state(s, meas):
    """meas (12) from a dynamics state vector (truth: the in-process loop's sensor)."""
    for i in range(6):
        meas[i] = s[dyn.POS + i]
    meas[6], meas[7], meas[8] = dyn.euler_from_quat(s[dyn.QUAT : dyn.QUAT + 4])
    for i in range(3):
        meas[9 + i] = s[dyn.OMEGA + i]
