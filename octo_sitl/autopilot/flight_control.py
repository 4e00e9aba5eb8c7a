"""Setpoints -> octo-sitl's fuzzy-PIV cascade -> rotor speeds -> normalised motor controls.

Four output levels (SI inside, NED / FRD):
- position: reference position, velocity and acceleration (NED) and yaw -> both cascade layers
  (`position_control` then `attitude_control`). The acceleration enters as feedforward between
  the layers (beyond the paper, as PX4's position controller does; weight OCT_ACC_FF):
  tilt += (-a_N cos psi - a_E sin psi, -a_N sin psi + a_E cos psi) / g for (theta, phi) (the
  NED-corrected Eq. 26 applied to a / g), thrust += -m a_D / (cos phi cos theta); the tilt
  limit is applied again after it.
- attitude: Euler angles (or body rates, rates-only) and collective thrust -> PX4 v1.15's own
  multicopter law (`octo_sitl.control.px4_multicopter`: mc_att_control's quaternion attitude
  law with MC_YAW_WEIGHT and the rate limits, mc_rate_control's PID, control_allocator's
  normalised pseudo-inverse with sequential desaturation on the CA_ROTORn_* geometry,
  THR_MDL_FAC and PX4 SITL's 1/1000 output steps), on the parameters given to
  `configure_px4` (the autopilot's MC_* / CA_* / THR_MDL_FAC, defaulting to our PX4 airframe
  file), so a companion sees the same vehicle as on real PX4. SET_ATTITUDE_TARGET's
  normalised thrust is PX4's: thrust_N = thrust * 8 c_T omega_max^2 (`collective_thrust_max`,
  51.0 N for octo_mini; hover needs MPC_THR_HOVER = 0.34 through PX4's thrust model). With an
  attitude, the body yaw rate is PX4's yaw_sp_move_rate feedforward (roll/pitch rates unused);
  rates only: PX4's rate loop. No tilt limit (PX4 applies none in offboard attitude).
- actuators: eight motor controls passed through (clamped to [0, 1], NaN -> 0).
- idle (armed on the ground): every motor at control 0 = the minimum rotor speed.
Disarmed: all zero (the plant holds its rotors stopped/at minimum).

Rotor speeds become controls with the inverse of the airframe's actuator map
(`ActuatorMap.control`: linear_speed u = (omega - omega_min) / (omega_max - omega_min), or
linear_thrust on omega^2), placed at the controls index `channels[k]` of rotor m(k+1).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from octo_sitl.actuators import ActuatorMap
from octo_sitl.control import cascade as ctl
from octo_sitl.control import px4_multicopter as px4
from octo_sitl.control.feedforward import add_acceleration_feedforward
from octo_sitl.errors import ConfigError
from octo_sitl.px4.airframe_files import px4_params
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import collective_thrust_max

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

# map parameters: kind (0 linear_speed, 1 linear_thrust), omega_min, omega_max (rad/s)
M_KIND, M_LO, M_HI = 0, 1, 2


@nb.njit(**_JIT)
def _controls(w_cmd, amap, out):
    """Inverse actuator map: rotor speed commands (rad/s) -> controls in [0, 1]."""
    lo, hi = amap[M_LO], amap[M_HI]
    for k in range(8):
        w = w_cmd[k]
        if amap[M_KIND] == 0.0:
            u = (w - lo) / (hi - lo)
        else:
            u = (w * w - lo * lo) / (hi * hi - lo * lo)
        if not (u > 0.0):  # also NaN
            u = 0.0
        elif u > 1.0:
            u = 1.0
        out[k] = u


@nb.njit(**_JIT)
def position_step(t, meas, ref, acc, ff, dt, cp, pinv, fz_in, fz_out, rules, in_max, integ,
                  gains, att_sp, gamma, w_cmd, aux, amap, out):
    """Both layers with acceleration feedforward `acc` (NED m/s^2, weight ff) -> controls."""
    ctl.position_control(meas, ref, dt, True, cp, fz_in, fz_out, rules, in_max, integ, gains,
                         att_sp)
    add_acceleration_feedforward(meas, acc, ff, cp, att_sp)
    ctl.attitude_control(t, meas, att_sp, dt, True, cp, pinv, fz_in, fz_out, rules, in_max,
                         integ, gains, gamma, w_cmd, aux)
    _controls(w_cmd, amap, out)


@nb.njit(**_JIT)
def _speeds(u, amap, w_cmd):
    """Actuator map: controls in [0, 1] -> rotor speed commands (rad/s)."""
    lo, hi = amap[M_LO], amap[M_HI]
    for k in range(8):
        if amap[M_KIND] == 0.0:
            w_cmd[k] = lo + u[k] * (hi - lo)
        else:
            w_cmd[k] = math.sqrt(lo * lo + u[k] * (hi * hi - lo * lo))


@nb.njit(**_JIT)
def _direct(motors, amap, w_cmd, out):
    """Motor controls passed through (clamped, NaN -> 0); w_cmd = the speeds they command."""
    for k in range(8):
        u = motors[k]
        if not (u > 0.0):
            u = 0.0
        elif u > 1.0:
            u = 1.0
        out[k] = u
    _speeds(out, amap, w_cmd)


def quaternion_to_euler(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """ZYX Euler angles (rad) of a body -> NED quaternion (w, x, y, z); normalised first."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"quaternion {q} has no direction")
    w, x, y, z = w / n, x / n, y / n, z / n
    phi = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - x * z))))
    psi = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


class FlightControl:
    """The cascade with its state, and the output mapping; one call per control step."""

    IDLE, POSITION, ATTITUDE, ACTUATORS, OFF = range(5)

    def __init__(self, airframe: Airframe, amap: ActuatorMap, *, tilt_max: float | None = None,
                 fuzzy: bool = True, scales: np.ndarray | None = None) -> None:
        self.amap = amap
        self.thrust_max = collective_thrust_max(airframe)  # N at normalised thrust 1
        self.mass = airframe.mass
        self.hover_thrust = airframe.hover_thrust  # N
        self.thrust_coefficient = airframe.thrust_coefficient
        self._amap = np.array([0.0 if amap.kind == "linear_speed" else 1.0, amap.speed_min,
                               amap.speed_max])
        self._channels = amap.channels
        self._width = 8 if max(amap.channels) < 8 else 16
        self.integ = np.zeros(ctl.N_INTEG)
        self.att_sp = np.zeros(ctl.N_ATT_SP)
        self.gamma = np.zeros(4)
        self.w_cmd = np.zeros(8)
        self.aux = np.zeros(4)
        self.out = np.zeros(8)
        self.ref = np.zeros(7)
        self.acc = np.zeros(3)
        self._motors = np.zeros(8)
        self.feedforward = 1.0
        self.landed = True  # for PX4's rate integrator (frozen while landed)
        self._q = np.zeros(4)
        self._q_sp = np.zeros(4)
        self._px4_params: dict[str, float] | None = None
        self.px4 = px4.Px4MulticopterControl(px4.Px4McModel.from_params(
            px4_params(airframe)))
        self.configure(airframe, tilt_max=tilt_max, fuzzy=fuzzy, scales=scales)
        self.reset()

    def configure_px4(self, params: dict[str, float]) -> None:
        """PX4 parameters (names as PX4's) of the attitude level; rebuilt only on a change
        (states kept). Raises ConfigError for values the model cannot use."""
        if params == self._px4_params:
            return
        model = px4.Px4McModel.from_params(params)
        if model.rotor_count != 8:
            raise ConfigError(f"CA_ROTOR_COUNT must be 8 for this vehicle, got "
                              f"{model.rotor_count}")
        self.px4.configure(model)
        self._px4_params = dict(params)

    def configure(self, airframe: Airframe, *, tilt_max: float | None = None,
                  fuzzy: bool = True, scales: np.ndarray | None = None) -> None:
        """(Re)build the controller arrays: `airframe` with its gain set applied, tilt limit
        (rad), fuzzy or fixed gains, `scales` (6, 3) extra factors on kp, kv, ki per system.
        The integrators and scheduled gains are kept (a change in flight is bumpless in the
        states, not in the gains)."""
        model = ctl.ControllerModel.build(airframe, fuzzy=fuzzy, tilt_max=tilt_max)
        s = np.ones((6, 3)) if scales is None else np.asarray(scales, dtype=np.float64)
        self.model = model
        self._fz_out = np.ascontiguousarray(model.fuzzy_outputs * s[:, :, None, None])
        self._fixed = np.ascontiguousarray(model.fixed_gains * s)
        if not hasattr(self, "gains"):
            self.gains = self._fixed.copy()
        elif not fuzzy:
            self.gains[:] = self._fixed

    def reset(self) -> None:
        """Zero the integrators and the commands (on the ground, at arming)."""
        self.integ[:] = 0.0
        self.gamma[:] = 0.0
        self.w_cmd[:] = 0.0
        self.out[:] = 0.0
        self.gains[:] = self._fixed
        self.px4.reset()

    # -- outputs

    def _pack(self) -> tuple[float, ...]:
        o = self.out.tolist()
        if self._width == 8 and self._channels == (0, 1, 2, 3, 4, 5, 6, 7):
            return tuple(o)
        c = [0.0] * self._width
        for k, ch in enumerate(self._channels):
            c[ch] = o[k]
        return tuple(c)

    def off(self) -> tuple[float, ...]:
        """Disarmed: every control 0, no thrust."""
        self.px4.reset()
        self.out[:] = 0.0
        self.w_cmd[:] = 0.0
        self.gamma[:] = 0.0
        return (0.0,) * self._width

    def idle(self) -> tuple[float, ...]:
        """Armed on the ground: motors at control 0 (minimum speed); integrators held at 0."""
        self.integ[:] = 0.0
        self.out[:] = 0.0
        self.w_cmd[:] = self.amap.speed_min
        self.gamma[:] = 0.0
        self.gamma[0] = 8 * self.thrust_coefficient * self.amap.speed_min ** 2
        return (0.0,) * self._width

    def position(self, t: float, meas: np.ndarray, dt: float) -> tuple[float, ...]:
        """Track `self.ref` (x, y, z, psi, vx, vy, vz) with feedforward `self.acc`."""
        m = self.model
        position_step(t, meas, self.ref, self.acc, self.feedforward, dt, m.params, m.pinv,
                      m.fuzzy_inputs, self._fz_out, m.fuzzy_rules, m.fuzzy_input_max,
                      self.integ, self.gains, self.att_sp, self.gamma, self.w_cmd, self.aux,
                      self._amap, self.out)
        return self._pack()

    def attitude(self, t: float, meas: np.ndarray, dt: float,
                 euler: tuple[float, float, float] | None,
                 rates: tuple[float, float, float] | None, thrust_n: float) -> tuple[float, ...]:
        """PX4's attitude and rate law: Euler angles (rad; None: rates only) with body-rate
        setpoint (rates only) or yaw-rate feedforward (rates[2], with an attitude; rad/s) and
        collective thrust (N; normalised by `thrust_max` as PX4's thrust)."""
        c = self.px4
        thrust = min(1.0, max(0.0, thrust_n / self.thrust_max)) if thrust_n == thrust_n else 0.0
        gyro = meas[9:12]
        if euler is None:
            motors = c.rates(gyro, rates if rates is not None else (0.0, 0.0, 0.0), thrust,
                             self.landed, dt)
        else:
            self._q[:] = px4.euler_to_quaternion(meas[6], meas[7], meas[8])
            self._q_sp[:] = px4.euler_to_quaternion(euler[0], euler[1], euler[2])
            yaw_rate = rates[2] if rates is not None else 0.0
            motors = c.attitude(self._q, gyro, self._q_sp, thrust, yaw_rate, self.landed, dt)
        self.out[:] = motors
        _speeds(motors, self._amap, self.w_cmd)
        ts = c.model.torque_scale
        tq = c.state[px4.S_TORQUE:px4.S_TORQUE + 3]
        self.gamma[0] = self.thrust_coefficient * float(np.dot(self.w_cmd, self.w_cmd))
        self.gamma[1], self.gamma[2], self.gamma[3] = tq[0] * ts[0], tq[1] * ts[1], tq[2] * ts[2]
        return self._pack()

    def actuators(self, motors: tuple[float, ...]) -> tuple[float, ...]:
        """Motors 1..8 directly (clamped to [0, 1], NaN -> 0, missing -> 0)."""
        mo = self._motors
        if len(motors) == 8:
            mo[:] = motors  # (float64 of each, as float() below)
        else:
            for k in range(8):
                mo[k] = float(motors[k]) if k < len(motors) else 0.0
        _direct(mo, self._amap, self.w_cmd, self.out)
        w2 = self.w_cmd * self.w_cmd
        self.gamma[0] = self.thrust_coefficient * float(w2.sum())
        return self._pack()

    def thrust_from_normalised(self, thrust: float) -> float:
        """SET_ATTITUDE_TARGET thrust in [0, 1] -> collective thrust, N (NaN -> 0)."""
        if not thrust == thrust:
            return 0.0
        return min(1.0, max(0.0, thrust)) * self.thrust_max

    @property
    def commanded_thrust(self) -> float:
        """Collective thrust of the last command (N)."""
        return float(self.gamma[0])

    @property
    def rotor_thrusts(self) -> np.ndarray:
        """Thrust of each rotor at the last command, N."""
        return self.thrust_coefficient * self.w_cmd * self.w_cmd
