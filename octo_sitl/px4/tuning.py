"""PX4 multicopter gains derived from the vehicle (docs/px4_tuning.md has the derivation).

Each loop is designed on its linearised, sampled axis model at PX4's loop rate (250 Hz in SITL
on our plant), with the filters PX4 runs (octo_sitl/control/px4_multicopter.py):

- rate loop (MC_*RATE_P/I/D), per axis: normalised torque u -> body rate,
  G(s) = S / (J s (tau_m s + 1)), S = N m per unit of PX4's normalised torque (its allocation
  normalisation on our CA_* geometry), J the axis inertia, tau_m the motor lag; ZOH at the
  loop period; gyro through IMU_GYRO_CUTOFF's Butterworth, D on the filtered derivative
  (IMU_DGYRO_CUTOFF). Over a grid of (P, D) the design keeps the largest crossover whose phase
  margin and gain margin meet `RateDesign` (D = 0 on yaw, as PX4); I = P w_c / `i_ratio`
  (integral corner a decade below crossover).
- attitude loop (MC_ROLL_P, MC_PITCH_P, MC_YAW_P): the closed rate loop, one step of delay
  (mc_att_control runs after the rate loop, see px4_multicopter), an integrator; the largest
  P (at most PX4's bound 12, 5 on yaw) with the margins of `AttitudeDesign`.
- velocity and position loops (MPC_XY_VEL_P_ACC, MPC_XY_P, MPC_Z_VEL_P_ACC, MPC_Z_P and the
  I/D terms): crossover a fixed factor below the inner loop's (cascade separation),
  horizontal a = g tilt through the closed attitude loop, vertical through the motor lag only.

The numbers are computed, never typed: `derive_gains(airframe)` returns the parameter dict
that `octo-sitl airframe px4` writes.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl import _disk_memo
from octo_sitl.actuators import ActuatorMap
from octo_sitl.control import px4_multicopter as px


def _pmul(a, b) -> np.ndarray:
    """Product of two polynomials (highest power first): numpy's polymul without its
    poly1d round trip (tens of thousands of calls per design)."""
    return np.convolve(a, b)


def _padd(a, b) -> np.ndarray:
    """Sum of two polynomials (highest power first), the shorter padded at the front."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(a) < len(b):
        a, b = b, a
    out = a.copy()
    out[len(a) - len(b):] += b
    return out


RATE_HZ = 250.0  # PX4 SITL's gyro / control rate on our plant (one HIL_SENSOR per 4 ms)


@dataclass(frozen=True)
class RateDesign:
    """Robustness asked of the rate loop: closed loop stable with `extra_delay_steps` more
    steps of delay, and the peak sensitivity max |1 / (1 + L)| at most `max_sensitivity`
    (Ms 1.6 guarantees a gain margin >= 8.5 dB and a phase margin >= 36 deg)."""

    max_sensitivity: float = 1.6
    extra_delay_steps: int = 2
    i_ratio: float = 10.0  # w_c / (I / P): integral corner a decade below crossover


@dataclass(frozen=True)
class AttitudeDesign:
    """As RateDesign, for the attitude loop around the closed rate loop."""

    max_sensitivity: float = 1.6
    extra_delay_steps: int = 2
    p_max: tuple[float, float, float] = (12.0, 12.0, 5.0)  # PX4's parameter bounds


@dataclass(frozen=True)
class AxisLoop:
    """One designed axis: gains and the figures measured on the model."""

    p: float
    i: float
    d: float
    crossover: float  # rad/s, rate loop
    phase_margin: float  # deg
    gain_margin: float  # dB
    sensitivity: float  # peak |1 / (1 + L)|
    att_p: float
    att_crossover: float  # rad/s
    att_phase_margin: float
    att_gain_margin: float
    att_sensitivity: float


@dataclass(frozen=True)
class Tf:
    """A discrete transfer function num(z) / den(z), polynomials highest power first."""

    num: np.ndarray
    den: np.ndarray

    @staticmethod
    def of(num, den) -> Tf:
        return Tf(np.atleast_1d(np.asarray(num, dtype=float)),
                  np.atleast_1d(np.asarray(den, dtype=float)))

    def __mul__(self, o: Tf | float) -> Tf:
        if not isinstance(o, Tf):
            return Tf(self.num * float(o), self.den)
        return Tf(_pmul(self.num, o.num), _pmul(self.den, o.den))

    def __add__(self, o: Tf) -> Tf:
        return Tf(_padd(_pmul(self.num, o.den), _pmul(o.num, self.den)),
                  _pmul(self.den, o.den))

    def delayed(self, steps: int) -> Tf:
        return Tf(self.num, _pmul(self.den, np.r_[1.0, np.zeros(steps)]))

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return np.polyval(self.num, z) / np.polyval(self.den, z)

    def closed_loop_stable(self) -> bool:
        """Roots of den + num (unity negative feedback) inside the unit circle."""
        char = _padd(self.den, self.num)
        char = np.trim_zeros(char, "f")
        return bool(np.all(np.abs(np.roots(char)) < 1.0 - 1e-9))


def integrator(ts: float) -> Tf:
    return Tf.of([ts], [1.0, -1.0])


def plant_tf(s_torque: float, inertia: float, tau_m: float, ts: float) -> Tf:
    """ZOH-sampled S / (J s (tau_m s + 1)): normalised torque -> body rate."""
    k = s_torque / inertia
    if tau_m <= 0.0:
        return integrator(ts) * k
    p = 1.0 / tau_m
    a = math.exp(-ts * p)
    c = (1.0 - a) / p
    return Tf.of([k * (ts - c), k * (c - ts * a)], _pmul([1.0, -1.0], [1.0, -a]))


def gyro_filter_tf(rate_hz: float, cutoff_hz: float) -> Tf:
    b0, b1, b2, a1, a2, on = px.lowpass2p_coefficients(rate_hz, cutoff_hz)
    return Tf.of([b0, b1, b2], [1.0, a1, a2]) if on else Tf.of([1.0], [1.0])


def rate_controller_tfs(p: float, i: float, d: float, rate_hz: float,
                        dgyro_hz: float) -> tuple[Tf, Tf]:
    """(C_e on the rate error, C_d on the measured rate) of PX4's rate PID."""
    ts = 1.0 / rate_hz
    ce = Tf.of([p, -p + i * ts], [1.0, -1.0])
    al = px.alpha_coefficient(rate_hz, dgyro_hz)
    cd = Tf.of([d * al / ts, -d * al / ts], [1.0, -(1.0 - al)])
    return ce, cd


def _freqs(ts: float, n: int = 800) -> np.ndarray:
    return np.logspace(-1.0, math.log10(math.pi / ts * 0.999), n)


def margins(loop: Tf, ts: float) -> tuple[float, float, float, float]:
    """(crossover rad/s, phase margin deg, gain margin dB, peak sensitivity) of an open loop
    (the last crossover and the first -180 deg crossing above 0 dB)."""
    w = _freqs(ts)
    val = loop(np.exp(1j * w * ts))
    mag = np.abs(val)
    ph = np.unwrap(np.angle(val))
    ms = float(np.max(1.0 / np.abs(1.0 + val)))
    i = np.where(np.diff(np.sign(mag - 1.0)) != 0)[0]
    wc, pm = (float(w[i[-1]]), 180.0 + math.degrees(float(ph[i[-1]]))) if len(i) else \
        (math.nan, math.nan)
    j = np.where(np.diff(np.sign(ph + math.pi)) != 0)[0]
    gm = -20.0 * math.log10(float(mag[j[0]])) if len(j) else math.inf
    return wc, pm, gm, ms


def rate_loop(p: float, i: float, d: float, s_torque: float, inertia: float, tau_m: float,
              gyro_hz: float, dgyro_hz: float, rate_hz: float = RATE_HZ,
              extra_delay: int = 0) -> tuple[Tf, Tf]:
    """(open loop at the plant input L = G F_g (C_e + C_d), closed loop rate_sp -> rate
    T = G C_e / (1 + L), built without common factors) of PX4's rate PID."""
    ts = 1.0 / rate_hz
    g = plant_tf(s_torque, inertia, tau_m, ts).delayed(extra_delay)
    fg = gyro_filter_tf(rate_hz, gyro_hz)
    ce, cd = rate_controller_tfs(p, i, d, rate_hz, dgyro_hz)
    c = ce + cd
    open_loop = g * fg * c
    pm = _pmul
    char = _padd(pm(pm(g.den, fg.den), c.den), pm(pm(g.num, fg.num), c.num))
    closed = Tf(pm(pm(pm(g.num, ce.num), fg.den), cd.den), char)
    return open_loop, closed


def _acceptable(loop_of, ms_max: float, extra: int, ts: float):
    ol = loop_of(0)
    if not ol.closed_loop_stable() or not loop_of(extra).closed_loop_stable():
        return None
    m = margins(ol, ts)
    return m if m[3] <= ms_max else None


@functools.lru_cache(maxsize=64)
def design_rate(s_torque: float, inertia: float, tau_m: float, gyro_hz: float,
                dgyro_hz: float, spec: RateDesign, with_d: bool,
                rate_hz: float = RATE_HZ) -> tuple[float, float, float, tuple]:
    """(P, I, D, margins) of the rate PID with the largest crossover meeting `spec`: a
    coarse grid over P (rigid-body crossover S P / J from 2 to 200 rad/s) and D / P (0 to
    0.05 s), then a finer grid around the best point."""
    ts = 1.0 / rate_hz
    k0 = inertia / s_torque

    def check(p: float, dr: float):
        d = dr * p
        i = p * (s_torque * p / inertia) / spec.i_ratio
        m = _acceptable(lambda k: rate_loop(p, i, d, s_torque, inertia, tau_m, gyro_hz,
                                            dgyro_hz, rate_hz, k)[0],
                        spec.max_sensitivity, spec.extra_delay_steps, ts)
        return None if m is None else (float(p), float(i), float(d), m)

    def search(ps, drs, best):
        for p in ps:
            for dr in drs:
                r = check(p, dr)
                if r is not None and (best is None or r[3][0] > best[3][0]):
                    best = r
        return best

    drs = np.linspace(0.0, 0.05, 11) if with_d else np.zeros(1)
    best = search(np.geomspace(2.0 * k0, 200.0 * k0, 25), drs, None)
    if best is None:
        raise ValueError("no rate gains meet the margins: check inertia, motor lag, rate")
    p0, dr0 = best[0], best[2] / best[0]
    fine_d = np.clip(dr0 + np.linspace(-0.005, 0.005, 5), 0.0, None) if with_d else drs
    return search(p0 * np.geomspace(0.83, 1.2, 7), fine_d, best)


def attitude_open_loop(att_p: float, closed_rate: Tf, rate_hz: float = RATE_HZ,
                       extra_delay: int = 0) -> Tf:
    """P, one step delay (+ extra), the closed rate loop, integration to the angle."""
    ts = 1.0 / rate_hz
    return (closed_rate * integrator(ts) * att_p).delayed(1 + extra_delay)


def design_attitude(closed_rate: Tf, spec: AttitudeDesign, p_max: float,
                    rate_hz: float = RATE_HZ) -> tuple[float, tuple]:
    """The largest attitude P (<= p_max) meeting `spec`, with its margins."""
    ts = 1.0 / rate_hz
    best = None
    for p in np.arange(0.5, p_max + 1e-9, 0.25):
        m = _acceptable(lambda k, p=p: attitude_open_loop(p, closed_rate, rate_hz, k),
                        spec.max_sensitivity, spec.extra_delay_steps, ts)
        if m is not None:
            best = (float(p), m)
    if best is None:
        raise ValueError("no attitude gain meets the margins")
    return best


def vehicle_axes(airframe: Any, params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """(torque per unit of PX4 normalised torque, N m (3,), inertia diagonal (3,))."""
    model = px.Px4McModel.from_params(params)
    return model.torque_scale, np.diag(np.asarray(airframe.inertia, dtype=float))


def derive_axis_loops(airframe: Any, params: dict[str, float],
                      rate_spec: RateDesign = RateDesign(),
                      att_spec: AttitudeDesign = AttitudeDesign()) -> list[AxisLoop]:
    """Rate and attitude gains of roll, pitch, yaw for `airframe` with PX4 `params` (the
    CA_* geometry and IMU_*GYRO_CUTOFF are read from it)."""
    tau_m = ActuatorMap.from_airframe(airframe).motor_time_constant
    s, j = vehicle_axes(airframe, params)
    gyro_hz, dgyro_hz = params["IMU_GYRO_CUTOFF"], params["IMU_DGYRO_CUTOFF"]
    out = []
    for ax in range(3):
        p, i, d, m = design_rate(s[ax], j[ax], tau_m, gyro_hz, dgyro_hz, rate_spec,
                                 with_d=ax < 2)
        _, closed = rate_loop(p, i, d, s[ax], j[ax], tau_m, gyro_hz, dgyro_hz)
        ap, am = design_attitude(closed, att_spec, att_spec.p_max[ax])
        out.append(AxisLoop(p, i, d, *m, ap, *am))
    return out


@dataclass(frozen=True)
class PositionDesign:
    """Cascade separation of PX4's position control (mc_pos_control's PositionControl):
    velocity-loop crossover = inner crossover / `separation`, position = velocity /
    `position_separation`; I corner = crossover / `i_ratio`; `extra_delay_steps` of the
    estimate (EKF2 output and the position controller running after it)."""

    separation: float = 4.0
    position_separation: float = 3.0
    i_ratio: float = 8.0
    max_sensitivity: float = 1.6
    extra_delay_steps: int = 2


@dataclass(frozen=True)
class PositionLoops:
    xy_vel_p: float  # MPC_XY_VEL_P_ACC, m/s^2 per m/s
    xy_vel_i: float  # MPC_XY_VEL_I_ACC
    xy_p: float  # MPC_XY_P, 1/s
    xy_crossover: float  # rad/s, velocity loop
    xy_sensitivity: float
    z_vel_p: float  # MPC_Z_VEL_P_ACC
    z_vel_i: float  # MPC_Z_VEL_I_ACC
    z_p: float  # MPC_Z_P
    z_crossover: float
    z_sensitivity: float


def attitude_closed(att_p: float, closed_rate: Tf, rate_hz: float = RATE_HZ) -> Tf:
    """Closed attitude loop: angle setpoint -> angle."""
    ol = attitude_open_loop(att_p, closed_rate, rate_hz)
    return Tf(ol.num, _padd(ol.den, ol.num))


def _velocity_design(inner: Tf, target_wc: float, spec: PositionDesign,
                     rate_hz: float = RATE_HZ) -> tuple[float, float, tuple]:
    """PI on velocity around `inner` (acceleration setpoint -> acceleration) with an
    integrator to velocity: the largest P up to the one whose crossover is `target_wc`
    that meets the sensitivity and delay checks."""
    ts = 1.0 / rate_hz
    best = None
    for p in np.geomspace(0.1, 50.0, 80):
        i = p * target_wc / spec.i_ratio
        c = Tf.of([p, -p + i * ts], [1.0, -1.0])
        m = _acceptable(lambda k, c=c: (c * inner * integrator(ts)).delayed(
            spec.extra_delay_steps + k), spec.max_sensitivity, spec.extra_delay_steps, ts)
        if m is None or m[0] > target_wc:
            continue
        best = (float(p), float(i), m)
    if best is None:
        raise ValueError("no velocity gain meets the margins")
    return best


def derive_position_loops(airframe: Any, params: dict[str, float], roll: AxisLoop,
                          spec: PositionDesign = PositionDesign()) -> PositionLoops:
    """MPC_XY_* and MPC_Z_* gains around the designed attitude loop (horizontal: a = g tilt
    through the closed roll loop) and the motor lag (vertical)."""
    tau_m = ActuatorMap.from_airframe(airframe).motor_time_constant
    s, j = vehicle_axes(airframe, params)
    _, closed_rate = rate_loop(roll.p, roll.i, roll.d, s[0], j[0], tau_m,
                               params["IMU_GYRO_CUTOFF"], params["IMU_DGYRO_CUTOFF"])
    att = attitude_closed(roll.att_p, closed_rate)  # tilt = a / g in, a = g tilt out
    xy_p, xy_i, xy_m = _velocity_design(att, roll.att_crossover / spec.separation, spec)
    ts = 1.0 / RATE_HZ
    a = math.exp(-ts / tau_m) if tau_m > 0 else 0.0
    motor = Tf.of([1.0 - a], [1.0, -a])  # thrust follows the command with the motor lag
    z_target = 1.0 / (tau_m * spec.separation) if tau_m > 0 else roll.crossover / 4
    z_p, z_i, z_m = _velocity_design(motor, z_target, spec)
    sep = spec.position_separation
    return PositionLoops(xy_p, xy_i, xy_m[0] / sep, xy_m[0], xy_m[3],
                         z_p, z_i, z_m[0] / sep, z_m[0], z_m[3])


# PX4 v1.15's parameter bounds (metadata) on the position gains: a derived value outside is
# clamped to them
MPC_BOUNDS = {"MPC_XY_VEL_P_ACC": (1.2, 5.0), "MPC_XY_VEL_I_ACC": (0.0, 60.0),
              "MPC_XY_P": (0.0, 2.0), "MPC_Z_VEL_P_ACC": (2.0, 15.0),
              "MPC_Z_VEL_I_ACC": (0.2, 3.0), "MPC_Z_P": (0.0, 1.5)}


def _round(v: float, digits: int = 3) -> float:
    """Round to `digits` significant digits (parameter files stay readable)."""
    if v == 0.0:
        return 0.0
    return float(f"{v:.{digits}g}")


def derive_gains(airframe: Any, params: dict[str, float],
                 memo: Path | None | str = "default") -> dict[str, float]:
    """MC_* gains for PX4 from the vehicle model (see the module docstring). Memoised on
    every number the design reads, in this process and on disk (`memo`: the directory,
    "default" the user's cache of this source version, None none; octo_sitl/_disk_memo.py):
    the design takes 0.3 s and every autopilot start-up needs it."""
    tau_m = ActuatorMap.from_airframe(airframe).motor_time_constant
    s, j = vehicle_axes(airframe, params)
    key = repr((float(tau_m), tuple(map(float, s)), tuple(map(float, j)),
                float(params["IMU_GYRO_CUTOFF"]), float(params["IMU_DGYRO_CUTOFF"])))
    gains = _GAINS.get(key)
    if gains is None:
        where = _disk_memo.default_dir() if memo == "default" else memo
        gains = _disk_memo.load(where, "px4_gains", key)
        if not isinstance(gains, dict):
            gains = _derive_gains(airframe, params)
            _disk_memo.store(where, "px4_gains", key, gains)
        _GAINS[key] = gains
    return dict(gains)


_GAINS: dict[str, dict[str, float]] = {}  # derive_gains' in-process memo


def _derive_gains(airframe: Any, params: dict[str, float]) -> dict[str, float]:
    loops = derive_axis_loops(airframe, params)
    out: dict[str, float] = {}
    for name, lp in zip(("ROLL", "PITCH", "YAW"), loops, strict=True):
        out[f"MC_{name}RATE_P"] = _round(lp.p)
        out[f"MC_{name}RATE_I"] = _round(lp.i)
        out[f"MC_{name}RATE_D"] = _round(lp.d)
        out[f"MC_{name}_P"] = _round(lp.att_p)
    pos = derive_position_loops(airframe, params, loops[0])
    derived = {"MPC_XY_VEL_P_ACC": pos.xy_vel_p, "MPC_XY_VEL_I_ACC": pos.xy_vel_i,
               "MPC_XY_P": pos.xy_p, "MPC_Z_VEL_P_ACC": pos.z_vel_p,
               "MPC_Z_VEL_I_ACC": pos.z_vel_i, "MPC_Z_P": pos.z_p}
    for k, v in derived.items():
        lo, hi = MPC_BOUNDS[k]
        out[k] = _round(min(hi, max(lo, v)))
    out["MPC_XY_VEL_D_ACC"] = 0.0
    return out
