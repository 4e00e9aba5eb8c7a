"""Actuator commands from the autopilot -> rotor speed commands (the `actuators:` YAML section).

PX4 sends HIL_ACTUATOR_CONTROLS with controls[i] = output i+1 (PWM_MAIN_FUNC(i+1) = 101 + i =
motor i+1), motors in [0, 1] and all 0 while disarmed (SPEC §7). `channels[k]` is the controls
index that drives rotor m(k+1) of the airframe (default: 0..7, motor k+1 = paper m(k+1)).

Maps u in [0, 1] -> rotor speed omega (omega_min, omega_max = motors.speed_min/max_rpm):
- `linear_speed` (default): omega = omega_min + u (omega_max - omega_min), so thrust grows as
  (omega_min + u delta)^2: PX4's THR_MDL_FAC models that curve (px4/airframe_files.py);
- `linear_thrust`: omega^2 = omega_min^2 + u (omega_max^2 - omega_min^2) (THR_MDL_FAC = 0).
When the armed bit (128) of `mode` is clear every rotor command is 0 (the plant then holds the
rotors at its minimum speed). NaN controls count as 0 (PX4's NaN means "motor stopped"),
+-inf and values outside [0, 1] are clamped; each such channel value is counted, never
integrated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from octo_sitl.errors import ConfigError

N_ROTORS = 8
N_CONTROLS = 16  # HIL_ACTUATOR_CONTROLS.controls
MODE_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
MAPS = ("linear_speed", "linear_thrust")
DEFAULT_MOTOR_TIME_CONSTANT = 0.02  # s, SITL default (issue 3)


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """A decoded HIL_ACTUATOR_CONTROLS: autopilot time (us), 16 controls, mode and flags."""

    time_usec: int
    controls: tuple[float, ...]
    mode: int
    flags: int

    @property
    def armed(self) -> bool:
        """The armed bit of `mode`."""
        return bool(self.mode & MODE_ARMED)


@dataclass(frozen=True)
class ActuatorMap:
    """How controls become rotor speed commands (SI: rad/s)."""

    kind: str
    speed_min: float  # rad/s
    speed_max: float  # rad/s
    channels: tuple[int, ...]  # controls index for rotors m1..m8
    motor_time_constant: float  # s

    @classmethod
    def from_airframe(cls, airframe: Any) -> ActuatorMap:
        """Parse the `actuators:` section (defaults when absent); errors name file and key."""
        where = str(getattr(airframe, "source", "?"))
        doc = (getattr(airframe, "document", {}) or {}).get("actuators", {})
        if doc is None:
            doc = {}
        if not isinstance(doc, dict):
            raise ConfigError(f"{where}: actuators must be a mapping, got {doc!r}")
        kind = doc.get("map", "linear_speed")
        if kind not in MAPS:
            raise ConfigError(f"{where}: actuators.map must be one of {MAPS}, got {kind!r}")
        channels = doc.get("channels", list(range(N_ROTORS)))
        if (not isinstance(channels, list) or len(channels) != N_ROTORS
                or not all(isinstance(c, int) and not isinstance(c, bool)
                           and 0 <= c < N_CONTROLS for c in channels)
                or len(set(channels)) != N_ROTORS):
            raise ConfigError(f"{where}: actuators.channels must list 8 distinct controls "
                              f"indices in [0, 15] (rotors m1..m8), got {channels!r}")
        tau = doc.get("motor_time_constant_s", DEFAULT_MOTOR_TIME_CONSTANT)
        if (isinstance(tau, bool) or not isinstance(tau, int | float) or not math.isfinite(tau)
                or tau < 0):
            raise ConfigError(f"{where}: actuators.motor_time_constant_s must be a number "
                              f">= 0, got {tau!r}")
        return cls(kind, float(airframe.rotor_speed_min), float(airframe.rotor_speed_max),
                   tuple(channels), float(tau))

    def speed(self, u: float) -> float:
        """Rotor speed command (rad/s) for a control u in [0, 1]."""
        lo, hi = self.speed_min, self.speed_max
        if self.kind == "linear_speed":
            return lo + u * (hi - lo)
        return math.sqrt(lo * lo + u * (hi * hi - lo * lo))

    def control(self, speed: float) -> float:
        """The control u that commands rotor speed `speed` (rad/s), inverse of `speed`."""
        lo, hi = self.speed_min, self.speed_max
        if self.kind == "linear_speed":
            return (speed - lo) / (hi - lo)
        return (speed * speed - lo * lo) / (hi * hi - lo * lo)

    def controls(self, speeds: np.ndarray) -> list[float]:
        """`control` of each speed (of an array: on its doubles, so the same results)."""
        lo, hi = self.speed_min, self.speed_max
        ws = speeds.tolist() if isinstance(speeds, np.ndarray) else list(speeds)
        if self.kind == "linear_speed":
            d = hi - lo
            return [(w - lo) / d for w in ws]
        lo2, d2 = lo * lo, hi * hi - lo * lo
        return [(w * w - lo2) / d2 for w in ws]

    def relative_thrust(self, u: np.ndarray | float) -> np.ndarray:
        """Rotor thrust at control u over thrust at u = 1 (thrust ~ omega^2)."""
        u = np.asarray(u, dtype=np.float64)
        lo, hi = self.speed_min, self.speed_max
        if self.kind == "linear_speed":
            w = lo + u * (hi - lo)
            return w * w / (hi * hi)
        return (lo * lo + u * (hi * hi - lo * lo)) / (hi * hi)


@dataclass(frozen=True, slots=True)
class RotorCommand:
    """What the plant applies for one step: rotor speeds (rad/s), controls used, armed."""

    rotor_speed: np.ndarray  # (8,) rad/s
    controls: tuple[float, ...]  # (8,) after clamping, rotors m1..m8
    armed: bool
    clamped: int  # channel values clamped in this command


class Actuators:
    """Applies an ActuatorMap to commands and counts what it had to clamp."""

    def __init__(self, amap: ActuatorMap) -> None:
        self.map = amap
        self.reset()

    def reset(self) -> None:
        """Zero the counters."""
        self.nan_count = 0
        self.inf_count = 0
        self.range_count = 0
        self.commands = 0

    @property
    def clamped_total(self) -> int:
        """Channel values clamped so far (NaN + inf + out of range)."""
        return self.nan_count + self.inf_count + self.range_count

    def idle(self) -> RotorCommand:
        """Disarmed: every rotor commanded to 0 rad/s."""
        return RotorCommand(np.zeros(N_ROTORS), (0.0,) * N_ROTORS, False, 0)

    def apply(self, cmd: ActuatorCommand) -> RotorCommand:
        """Rotor speed commands for `cmd` (zero when disarmed); bad values clamped, counted."""
        self.commands += 1
        controls = cmd.controls
        used = []
        clamped = 0
        for ch in self.map.channels:
            u = controls[ch] if ch < len(controls) else 0.0
            if u != u:  # NaN
                self.nan_count += 1
                clamped += 1
                u = 0.0
            elif u < 0.0 or u > 1.0:
                if math.isinf(u):
                    self.inf_count += 1
                else:
                    self.range_count += 1
                clamped += 1
                u = 0.0 if u < 0.0 else 1.0
            used.append(u)
        if not cmd.armed:
            return RotorCommand(np.zeros(N_ROTORS), (0.0,) * N_ROTORS, False, clamped)
        m = self.map
        lo, hi = m.speed_min, m.speed_max
        if m.kind == "linear_speed":
            d = hi - lo
            w = [lo + u * d for u in used]
        else:
            lo2, d2 = lo * lo, hi * hi - lo * lo
            w = [math.sqrt(lo2 + u * d2) for u in used]
        return RotorCommand(np.array(w), tuple(used), True, clamped)
