"""PX4 v1.15 control allocation and motor output for multirotors, as a model (the allocation
half of `px4_multicopter`, which re-exports these names).

Follows PX4-Autopilot v1.15 (read, not copied; relative to its `src/`):
- allocation, `modules/control_allocator/` (ActuatorEffectivenessRotors,
  ControlAllocationPseudoInverse, ControlAllocationSequentialDesaturation with MC_AIRMODE 0):
  effectiveness per rotor thrust CT (0, 0, -1), moment CT (r x axis) - CT KM axis; mix =
  pinv(E) with the roll and pitch columns divided by one common scale (the larger of
  sqrt(|col|^2 / (n_nonzero / 2))), the yaw column by its largest entry, the thrust column by
  its mean |entry|; entries below 1e-3 set to 0. Then: roll, pitch and thrust mixed, thrust
  reduced (never raised) to unsaturate, roll then pitch reduced, yaw added with a 15 % margin
  above the maximum, thrust reduced again; clipped to [0, 1].
- motor output, `lib/mixer_module/functions/FunctionMotors.hpp`: THR_MDL_FAC f inverts
  thrust = f u^2 + (1 - f) u, u = (-(1 - f) + sqrt((1 - f)^2 + 4 f x)) / (2 f) for x > 0;
  u is the motor control in [0, 1] that PX4 SITL sends in HIL_ACTUATOR_CONTROLS. The mixer
  module maps it to an integer PWM value in 1000..2000 us and simulator_mavlink back to
  [0, 1], so PX4 SITL's controls come in steps of 1/1000 (measured on v1.15.4: every control
  a multiple of 0.001, hover 0.5713 sent as 0.571); `output_steps` (default 1000, 0 = off)
  rounds likewise.
Body FRD; normalised torque and thrust; actuators in [0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numba as nb
import numpy as np

from octo_sitl.errors import ConfigError

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

MAX_ROTORS = 12
YAW_MARGIN = 0.15  # MINIMUM_YAW_MARGIN of ControlAllocationSequentialDesaturation


def effectiveness_matrix(params: Mapping[str, float]) -> np.ndarray:
    """PX4's rotor effectiveness (6 x n: moments x, y, z in N m, forces x, y, z in N per unit
    actuator) from CA_ROTOR_COUNT and CA_ROTORn_PX/PY/PZ/KM/CT (axis (0, 0, -1))."""
    n = int(params.get("CA_ROTOR_COUNT", 0))
    if not 1 <= n <= MAX_ROTORS:
        raise ConfigError(f"CA_ROTOR_COUNT must be 1..{MAX_ROTORS}, got {n}")
    e = np.zeros((6, n))
    axis = np.array([0.0, 0.0, -1.0])
    for i in range(n):
        r = np.array([float(params.get(f"CA_ROTOR{i}_P{a}", 0.0)) for a in "XYZ"])
        ct = float(params.get(f"CA_ROTOR{i}_CT", 0.0))
        km = float(params.get(f"CA_ROTOR{i}_KM", 0.0))
        e[0:3, i] = ct * np.cross(r, axis) - ct * km * axis
        e[3:6, i] = ct * axis
    return e


def normalised_mix(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mix (n x 6), scale (6,)) of ControlAllocationPseudoInverse for multirotors: pinv(E)
    with PX4's roll/pitch, yaw and thrust normalisation; physical = normalised / scale."""
    mix = np.linalg.pinv(e)
    scale = np.ones(6)
    nr = int(np.sum(np.abs(mix[:, 0]) > 1e-3))
    npi = int(np.sum(np.abs(mix[:, 1]) > 1e-3))
    sr = math.sqrt(float(mix[:, 0] @ mix[:, 0]) / (nr / 2.0)) if nr else 1.0
    sp = math.sqrt(float(mix[:, 1] @ mix[:, 1]) / (npi / 2.0)) if npi else 1.0
    scale[0] = scale[1] = max(sr, sp)
    scale[2] = float(np.max(mix[:, 2]))
    scale[5] = 1.0
    for ax in (5, 4, 3):
        col = np.abs(mix[:, ax])
        nz = int(np.sum(col > np.finfo(np.float32).eps))
        scale[ax] = float(col.sum()) / nz if nz else scale[5]
    out = mix.copy()
    if scale[0] > 1e-7:
        out[:, 0] /= scale[0]
        out[:, 1] /= scale[1]
    if scale[2] > 1e-7:
        out[:, 2] /= scale[2]
    for ax in (3, 4, 5):
        if scale[ax] > 1e-7:
            out[:, ax] /= scale[ax]
    out[np.abs(out) < 1e-3] = 0.0
    return out, scale


@nb.njit(**_JIT)
def _desat_gain(vec, act, lo, hi, n):
    k_min = 0.0
    k_max = 0.0
    for i in range(n):
        v = vec[i]
        if abs(v) < 1.1920929e-07:
            continue
        if act[i] < lo[i]:
            k = (lo[i] - act[i]) / v
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if act[i] > hi[i]:
            k = (hi[i] - act[i]) / v
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


@nb.njit(**_JIT)
def _desaturate(act, vec, lo, hi, n, increase_only):
    g = _desat_gain(vec, act, lo, hi, n)
    if increase_only and g < 0.0:
        return
    for i in range(n):
        act[i] += g * vec[i]
    g = 0.5 * _desat_gain(vec, act, lo, hi, n)
    for i in range(n):
        act[i] += g * vec[i]


@nb.njit(**_JIT)
def allocate(torque, thrust, mix, eff, p, act, unalloc):
    """Sequential desaturation (MC_AIRMODE 0) of normalised torque (3) and thrust in [0, 1]
    -> actuators `act` (n) in [0, 1], clipped; `unalloc` (3) = torque - allocated torque."""
    n = mix.shape[0]
    lo = np.zeros(n)
    hi = np.ones(n)
    tz = -thrust
    for i in range(n):
        act[i] = mix[i, 0] * torque[0] + mix[i, 1] * torque[1] + mix[i, 3] * tz
    _desaturate(act, mix[:, 3], lo, hi, n, True)
    _desaturate(act, mix[:, 0], lo, hi, n, False)
    _desaturate(act, mix[:, 1], lo, hi, n, False)
    for i in range(n):
        act[i] += mix[i, 2] * torque[2]
    hi_yaw = np.full(n, 1.0 + YAW_MARGIN)
    _desaturate(act, mix[:, 2], lo, hi_yaw, n, False)
    _desaturate(act, mix[:, 3], lo, hi, n, True)
    for i in range(n):
        act[i] = min(1.0, max(0.0, act[i]))
    for j in range(3):
        a = 0.0
        for i in range(n):
            a += eff[j, i] * act[i]
        unalloc[j] = torque[j] - a


@nb.njit(**_JIT)
def motor_controls(act, fac, n, out, steps=0.0):
    """FunctionMotors: THR_MDL_FAC inversion of normalised thrusts -> motor controls
    (rounded to 1 / steps when steps > 0)."""
    if fac > 0.0:
        b = 1.0 - fac
        t1 = b / (2.0 * fac)
        t2 = b * b / (4.0 * fac * fac)
        for i in range(n):
            x = act[i]
            out[i] = -t1 + math.sqrt(t2 + x / fac) if x > 0.0 else 0.0
    else:
        for i in range(n):
            out[i] = act[i]
    for i in range(n):
        u = min(1.0, max(0.0, out[i]))
        if steps > 0.0:
            u = math.floor(u * steps + 0.5) / steps
        out[i] = u
