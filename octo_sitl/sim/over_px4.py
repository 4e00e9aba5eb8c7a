"""The companion's `attitude` output level flown in process over a model of PX4 (design loop).

The navigation and altitude layers of the cascade (`cascade.position_control`, with a gain set
of layer "attitude"), plus the reference-acceleration feedforward the companion adds at that
level (`control/feedforward.py`), run at the telemetry rate on the state the autopilot
reports, late by the telemetry latency; their attitude setpoint and normalised thrust
(SET_ATTITUDE_TARGET, as `sim/companion.py` sends them) reach PX4 late by the setpoint
latency plus `extra_latency`.
PX4 is `control/px4_multicopter.py` (v1.15 mc_att_control + mc_rate_control + allocation +
THR_MDL_FAC) with the airframe file's parameters (`px4_params`), at the gyro rate (250 Hz) on
the true attitude and the gyro; its motor controls drive the plant through the airframe's
actuator map, with the plant's motor lag. Used to design and check the `px4_attitude` gain set
(docs/gain_sets.md); the real thing is `octo-sitl companion --output attitude` on PX4 SITL.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from octo_sitl.actuators import ActuatorMap
from octo_sitl.control import cascade as ctl
from octo_sitl.control.feedforward import add_acceleration_feedforward
from octo_sitl.control.px4_multicopter import Px4McModel, Px4MulticopterControl
from octo_sitl.errors import ConfigError
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.plant import PhysicsModel, Plant
from octo_sitl.px4.airframe_files import px4_params
from octo_sitl.scenario import Disturbance, Scenario
from octo_sitl.sim.references import N_REF, acceleration_at, reference_at
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import collective_thrust_max

PX4_RATE = 250.0  # Hz: PX4 SITL's gyro / control rate on our plant (lockstep)


@dataclass(frozen=True)
class OverPx4Config:
    """Rates, latencies and noise of the companion-over-PX4 loop."""

    telemetry_rate: float = 250.0  # Hz, LOCAL_POSITION_NED / ATTITUDE (a divisor of 250)
    telemetry_latency: float = 0.004  # s, estimate -> companion
    setpoint_latency: float = 0.004  # s, companion -> PX4's attitude loop
    extra_latency: float = 0.0  # s, added to the setpoint path (a slower link or host)
    motor_time_constant: float = 0.02  # s, the plant's rotor lag (SITL default)
    physics_rate: float = 1000.0  # Hz
    acc_feedforward: float = 1.0  # weight of the reference-acceleration feedforward (companion)
    # Noise (0: truth). gyro: white on PX4's gyro; position / velocity: first-order
    # Gauss-Markov errors of the reported estimate (EKF2 output with GPS-class sensors).
    gyro_noise_density: float = 0.0  # rad/s/sqrt(Hz)
    position_noise: float = 0.0  # m, stationary sigma per axis
    velocity_noise: float = 0.0  # m/s, stationary sigma per axis
    attitude_noise: float = 0.0  # rad, stationary sigma per axis
    noise_time_constant: float = 0.5  # s, correlation time of the estimate errors
    seed: int = 1
    # PX4 parameters by name overriding those of the airframe file (e.g. another MC_* tuning).
    px4_overrides: tuple[tuple[str, float], ...] = ()

    def steps(self) -> tuple[int, int, int]:
        """(250 Hz steps per telemetry sample, telemetry latency steps, setpoint latency
        steps); ConfigError for a rate that does not divide 250 Hz or a negative latency."""
        rate = self.telemetry_rate
        per = round(PX4_RATE / rate) if math.isfinite(rate) and rate > 0 else 0
        if per < 1 or abs(per * rate - PX4_RATE) > 1e-6:
            raise ConfigError(f"telemetry rate must divide {PX4_RATE:g} Hz, "
                              f"got {self.telemetry_rate!r}")
        lat = (self.telemetry_latency, self.setpoint_latency + self.extra_latency)
        if not all(math.isfinite(v) and v >= 0.0 for v in lat):
            raise ConfigError(f"latencies must be >= 0 s, got {lat}")
        return per, round(lat[0] * PX4_RATE), round(lat[1] * PX4_RATE)


@dataclass(frozen=True)
class OverPx4Result:
    t: np.ndarray  # s, 250 Hz
    position: np.ndarray  # (n, 3) truth, NED m
    reference: np.ndarray  # (n, 3) NED m
    euler: np.ndarray  # (n, 3) truth phi, theta, psi, rad
    setpoint: np.ndarray  # (n, 2) phi_d, theta_d sent (after the tilt limit), rad
    tilt_limited: np.ndarray  # (n,) bool: the tilt limit cut the sent setpoint
    saturated: float  # fraction of steps with a PX4 motor control at 0 or 1
    crash_time: float | None

    @property
    def rmse(self) -> np.ndarray:
        """Truth RMSE per axis x, y, z, m."""
        return np.sqrt(np.mean((self.position - self.reference) ** 2, axis=0))

    def tilt_limit_switches(self) -> int:
        """How often the tilt limit engaged (rising edges): chattering shows as many."""
        lim = self.tilt_limited.astype(np.int8)
        return int(np.sum(np.diff(lim) > 0))


def _gauss_markov(rng: np.random.Generator, n: int, sigma: float, tau: float, dt: float,
                  dims: int) -> np.ndarray:
    """(n, dims) stationary first-order Gauss-Markov samples every dt s (zeros if sigma 0)."""
    out = np.zeros((n, dims))
    if sigma <= 0.0:
        return out
    a = math.exp(-dt / tau)
    w = rng.normal(0.0, sigma * math.sqrt(1.0 - a * a), (n, dims))
    x = rng.normal(0.0, sigma, dims)
    for k in range(n):
        x = a * x + w[k]
        out[k] = x
    return out


def fly_over_px4(airframe: Airframe, scenario: Scenario,
                 config: OverPx4Config | None = None) -> OverPx4Result:
    """Fly `scenario` (its disturbance is ignored: it lives in our own attitude layer) with
    `airframe`'s gain set in the companion and PX4's control law below it."""
    config = config or OverPx4Config()
    per, tel_lat, sp_lat = config.steps()
    dt = 1.0 / PX4_RATE
    off = Disturbance(placement="off")
    cm = ctl.ControllerModel.build(airframe, disturbance=off)
    pm = PhysicsModel.build(airframe, motor_time_constant=config.motor_time_constant,
                            disturbance=off)
    plant = Plant(airframe, pm, physics_rate=config.physics_rate)
    params = {**px4_params(airframe), **dict(config.px4_overrides)}
    px4 = Px4MulticopterControl(Px4McModel.from_params(params, rate_hz=PX4_RATE))
    amap = ActuatorMap.from_airframe(airframe)
    f_max = collective_thrust_max(airframe)
    n = int(round(scenario.duration * PX4_RATE))
    rng = np.random.default_rng(config.seed)
    gyro_sigma = config.gyro_noise_density * math.sqrt(PX4_RATE)
    gyro_noise = rng.normal(0.0, gyro_sigma, (n, 3)) if gyro_sigma > 0 else np.zeros((n, 3))
    tau = config.noise_time_constant
    pos_err = _gauss_markov(rng, n, config.position_noise, tau, dt, 3)
    vel_err = _gauss_markov(rng, n, config.velocity_noise, tau, dt, 3)
    att_err = _gauss_markov(rng, n, config.attitude_noise, tau, dt, 3)

    r_axis, r_t0, r_delta, r_base = scenario.change_arrays()
    integ, gains = np.zeros(ctl.N_INTEG), cm.initial_gains()
    meas, ref, att_sp = np.zeros(12), np.zeros(N_REF), np.zeros(ctl.N_ATT_SP)
    q, q_sp = np.zeros(4), np.zeros(4)
    w_cmd = np.zeros(8)
    hover = airframe.mass * airframe.gravity / f_max
    # Telemetry in flight to the companion and setpoints in flight to PX4, each with the
    # step at which it arrives (oldest first).
    telemetry: deque[tuple[int, np.ndarray, float]] = deque()
    setpoints: deque[tuple[int, tuple[float, float, float, float]]] = deque()
    current = (0.0, 0.0, 0.0, hover)  # phi_d, theta_d, psi_d, normalised thrust
    out_t = np.arange(n) * dt
    position, reference, euler = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    sent, limited = np.zeros((n, 2)), np.zeros(n, dtype=bool)
    n_sat, crash = 0, None
    tilt = cm.params[ctl.C_TILT_MAX]
    ref_c = np.zeros(N_REF)
    acc = np.zeros(3)
    for k in range(n):
        t = k * dt
        s = plant.s
        ctl.measurement_from_state(s, meas)
        reference_at(t, r_axis, r_t0, r_delta, r_base, scenario.transition_duration, ref)
        position[k], reference[k], euler[k] = meas[0:3], ref[0:3], meas[6:9]
        # The autopilot's estimate, as LOCAL_POSITION_NED / ATTITUDE report it.
        if k % per == 0:
            est = meas.copy()
            est[0:3] += pos_err[k]
            est[3:6] += vel_err[k]
            est[6:9] += att_err[k]
            telemetry.append((k + tel_lat, est, t))
        # The companion's step on each telemetry sample that has arrived (scenario time of
        # the sample: the companion's clock is the autopilot's time stamps).
        while telemetry and telemetry[0][0] <= k:
            _, sample, t_sample = telemetry.popleft()
            reference_at(t_sample, r_axis, r_t0, r_delta, r_base, scenario.transition_duration,
                         ref_c)
            ctl.position_control(sample, ref_c, per * dt, True, cm.params, cm.fuzzy_inputs,
                                 cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max, integ,
                                 gains, att_sp)
            if config.acc_feedforward != 0.0:
                acceleration_at(t_sample, r_axis, r_t0, r_delta, scenario.transition_duration,
                                acc)
                add_acceleration_feedforward(sample, acc, config.acc_feedforward, cm.params,
                                             att_sp)
            setpoints.append((k + sp_lat, (att_sp[ctl.AS_PHI], att_sp[ctl.AS_THETA],
                                           att_sp[ctl.AS_PSI],
                                           min(1.0, att_sp[ctl.AS_THRUST] / f_max))))
        while setpoints and setpoints[0][0] <= k:
            current = setpoints.popleft()[1]
        sent[k] = current[0], current[1]
        limited[k] = max(abs(current[0]), abs(current[1])) >= tilt * (1.0 - 1e-9)
        # PX4 at the gyro rate on the true attitude and the (noisy) gyro.
        dyn.quat_from_euler(current[0], current[1], current[2], q_sp)
        q[:] = s[dyn.QUAT: dyn.QUAT + 4]
        gyro = s[dyn.OMEGA: dyn.OMEGA + 3] + gyro_noise[k]
        u = px4.attitude(q, gyro, q_sp, current[3], 0.0, landed=False, dt=dt)
        n_sat += bool(np.any(u <= 0.0) or np.any(u >= 1.0))
        for r in range(8):
            w_cmd[r] = amap.speed(float(u[amap.channels[r]]))
        if plant.step(w_cmd, dt) == dyn.STEP_CRASH:
            crash = t + dt
            n = k + 1
            break
    return OverPx4Result(out_t[:n], position[:n], reference[:n], euler[:n], sent[:n],
                         limited[:n], n_sat / max(n, 1), crash)
