"""Injected rotor faults (the plant's truth): rotor k lost, stuck at its speed, or at reduced
efficiency from a sim time on.

A fault is data (`RotorFault`), parsed from `K@T` (rotor mK lost at T s: no thrust and no
drag torque), `K@T:stuck` (the rotor holds the speed it had at T whatever it is commanded)
or `K@T:E` (efficiency E in [0, 1): thrust and drag torque scaled by E). `write_faults`
packs them into the dynamics parameter array (`dynamics.P_FAULT_*`); the compiled physics
applies each one at the first physics step at or after its time. The controller never reads
these: it has to detect a failure from what it measures (control/failure_detector.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from octo_sitl.errors import ConfigError
from octo_sitl.physics import dynamics as dyn

MODES = ("loss", "stuck", "efficiency")


@dataclass(frozen=True)
class RotorFault:
    """Rotor `rotor` (1..8, SPEC §2 numbering) fails at sim time `time` (s)."""

    rotor: int
    time: float
    mode: str = "loss"  # loss | stuck | efficiency
    efficiency: float = 0.0  # thrust/torque factor after the fault (loss 0, stuck 1)

    def __post_init__(self) -> None:
        if isinstance(self.rotor, bool) or not isinstance(self.rotor, int | np.integer) \
                or not 1 <= self.rotor <= dyn.N_ROTORS:
            raise ConfigError(f"rotor failure: rotor must be 1..{dyn.N_ROTORS}, "
                              f"got {self.rotor!r}")
        if not (isinstance(self.time, int | float) and math.isfinite(self.time)
                and self.time >= 0.0):
            raise ConfigError(f"rotor failure: time must be a number >= 0 s, got {self.time!r}")
        if self.mode not in MODES:
            raise ConfigError(f"rotor failure: mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "efficiency" and not (0.0 <= self.efficiency < 1.0):
            raise ConfigError(f"rotor failure: efficiency must be in [0, 1), "
                              f"got {self.efficiency!r}")

    @property
    def factor(self) -> float:
        """Thrust and drag-torque factor after the fault."""
        return {"loss": 0.0, "stuck": 1.0}.get(self.mode, self.efficiency)

    def as_dict(self) -> dict[str, Any]:
        """For metrics.json."""
        return {"rotor": int(self.rotor), "time_s": float(self.time), "mode": self.mode,
                "thrust_factor": self.factor}

    def __str__(self) -> str:
        tail = {"loss": "", "stuck": ":stuck"}.get(self.mode, f":{self.efficiency:g}")
        return f"{self.rotor}@{self.time:g}{tail}"


def parse_rotor_fault(text: str) -> RotorFault:
    """`K@T`, `K@T:stuck` or `K@T:E` -> RotorFault; ConfigError naming the problem."""
    head, _, mode = str(text).strip().partition(":")
    rotor_s, at, time_s = head.partition("@")
    if not at:
        raise ConfigError(f"rotor failure {text!r}: expected K@T, K@T:stuck or K@T:E "
                          f"(rotor K 1..8 at T s)")
    try:
        rotor = int(rotor_s)
    except ValueError:
        raise ConfigError(f"rotor failure {text!r}: rotor must be an integer 1..8") from None
    try:
        t = float(time_s)
    except ValueError:
        raise ConfigError(f"rotor failure {text!r}: time must be a number of seconds") from None
    mode = mode.strip().lower()
    if mode in ("", "loss"):
        return RotorFault(rotor, t, "loss", 0.0)
    if mode == "stuck":
        return RotorFault(rotor, t, "stuck", 1.0)
    try:
        e = float(mode)
    except ValueError:
        raise ConfigError(f"rotor failure {text!r}: mode must be 'stuck', 'loss' or an "
                          f"efficiency in [0, 1)") from None
    if not 0.0 <= e < 1.0:
        raise ConfigError(f"rotor failure {text!r}: efficiency must be in [0, 1), got {e:g}")
    return RotorFault(rotor, t, "loss" if e == 0.0 else "efficiency", e)


def write_faults(faults: tuple[RotorFault, ...] | list[RotorFault], p: np.ndarray) -> None:
    """Pack `faults` into the dynamics parameter array `p` (all rotors healthy first).

    One fault per rotor: a second one for the same rotor is a ConfigError."""
    p[dyn.P_HEALTH : dyn.P_HEALTH + dyn.N_ROTORS] = 1.0
    p[dyn.P_FAULT_T : dyn.P_FAULT_T + dyn.N_ROTORS] = math.inf
    p[dyn.P_FAULT_H : dyn.P_FAULT_H + dyn.N_ROTORS] = 1.0
    p[dyn.P_FAULT_STUCK : dyn.P_FAULT_STUCK + dyn.N_ROTORS] = 0.0
    p[dyn.P_STUCK_W : dyn.P_STUCK_W + dyn.N_ROTORS] = -1.0
    p[dyn.P_N_STUCK] = 0.0
    seen = set()
    for f in faults:
        if f.rotor in seen:
            raise ConfigError(f"rotor failure: rotor {f.rotor} is given more than one fault")
        seen.add(f.rotor)
        k = f.rotor - 1
        p[dyn.P_FAULT_T + k] = f.time
        p[dyn.P_FAULT_H + k] = f.factor
        p[dyn.P_FAULT_STUCK + k] = 1.0 if f.mode == "stuck" else 0.0
    p[dyn.P_NEXT_FAULT] = min((f.time for f in faults), default=math.inf)


def rotor_health(p: np.ndarray) -> np.ndarray:
    """Health per rotor now, as logged: the thrust/torque factor (1 healthy, 0 lost), or -1
    for a rotor stuck at its speed."""
    h = p[dyn.P_HEALTH : dyn.P_HEALTH + dyn.N_ROTORS].copy()
    h[p[dyn.P_STUCK_W : dyn.P_STUCK_W + dyn.N_ROTORS] >= 0.0] = -1.0
    return h
