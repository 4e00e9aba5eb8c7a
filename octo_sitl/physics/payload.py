"""Heavy cargo (the plant's truth): a payload of KG kilograms carried at the centre of gravity,
picked up at sim time T or, with `drop`, carried from the start and released at T.

Model: a solid sphere of PAYLOAD_RADIUS_M centred on the vehicle's centre of gravity, so the
centre of gravity does not move and the inertia grows by (2/5) KG r^2 on each diagonal entry
(body FRD). `write_payload` packs the mass and inertia at t = 0 and after T into the dynamics
parameter array (`dynamics.P_PAYLOAD*`); the compiled physics switches them at the first
physics step at or after T and records that time. The controller never reads these: it flies
the airframe it was designed for and has to reject the extra weight.

Text form (`--payload`): `KG` (carried from the start), `KG@T` (picked up at T s), `KG@T:drop`
(carried from the start, released at T s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from octo_sitl.errors import ConfigError
from octo_sitl.physics import dynamics as dyn

PAYLOAD_RADIUS_M = 0.05  # the cargo sphere's radius (a 1 kg lump of about water's density)
MAX_MASS_RATIO = 2.0  # the heaviest payload accepted, times the vehicle's mass
FORM = "KG, KG@T or KG@T:drop (T in s)"


@dataclass(frozen=True)
class Payload:
    """`mass` kg at the centre of gravity, picked up (or with `drop` released) at `time` s."""

    mass: float
    time: float = 0.0
    drop: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.mass, bool) or not isinstance(self.mass, int | float) \
                or not math.isfinite(self.mass) or self.mass < 0.0:
            raise ConfigError(f"payload: mass must be a number >= 0 kg, got {self.mass!r}")
        if isinstance(self.time, bool) or not isinstance(self.time, int | float) \
                or not math.isfinite(self.time) or self.time < 0.0:
            raise ConfigError(f"payload: time must be a number >= 0 s, got {self.time!r}")
        if self.drop and self.time == 0.0 and self.mass > 0.0:
            raise ConfigError("payload: a drop needs its time > 0 s (KG@T:drop)")

    @property
    def initial(self) -> float:
        """kg carried at t = 0."""
        return self.mass if (self.drop or self.time == 0.0) else 0.0

    @property
    def final(self) -> float:
        """kg carried from `time` on."""
        return 0.0 if self.drop else self.mass

    @property
    def changes(self) -> bool:
        """Whether the carried mass changes during the flight."""
        return self.initial != self.final

    def check(self, vehicle_mass: float, duration: float | None = None) -> Payload:
        """Itself; ConfigError when heavier than MAX_MASS_RATIO x `vehicle_mass` or (with
        `duration`) changing after the flight's end."""
        if self.mass > MAX_MASS_RATIO * vehicle_mass:
            raise ConfigError(f"payload: {self.mass:g} kg is more than {MAX_MASS_RATIO:g} x "
                              f"the vehicle's {vehicle_mass:g} kg")
        if duration is not None and self.changes and self.time > duration:
            raise ConfigError(f"payload: time {self.time:g} s is after the flight's end "
                              f"({duration:g} s)")
        return self

    def as_dict(self) -> dict[str, Any]:
        """For metrics.json."""
        return {"mass_kg": float(self.mass), "time_s": float(self.time), "drop": self.drop,
                "model": f"solid sphere r = {PAYLOAD_RADIUS_M:g} m at the centre of gravity"}

    def __str__(self) -> str:
        """The text form, exact (parse_payload(str(p)) == p)."""
        kg, t = _exact(self.mass), _exact(self.time)
        if self.drop:
            return f"{kg}@{t}:drop"
        return kg if self.time == 0.0 else f"{kg}@{t}"


def _exact(v: float) -> str:
    short = f"{v:g}"
    return short if float(short) == v else repr(float(v))


def parse_payload(text: str) -> Payload:
    """`KG`, `KG@T` or `KG@T:drop` -> Payload; ConfigError naming the problem."""
    head, colon, tail = str(text).strip().partition(":")
    if colon and tail.strip().lower() != "drop":
        raise ConfigError(f"payload {text!r}: expected {FORM}")
    kg_s, at, t_s = head.partition("@")
    try:
        kg = float(kg_s)
        t = float(t_s) if at else 0.0
    except ValueError:
        raise ConfigError(f"payload {text!r}: expected {FORM}") from None
    if not math.isfinite(kg) or kg < 0.0:
        raise ConfigError(f"payload {text!r}: the mass must be a number >= 0 kg")
    if not math.isfinite(t) or t < 0.0:
        raise ConfigError(f"payload {text!r}: the time must be a number >= 0 s")
    return Payload(kg, t, bool(colon))


def payload_inertia(kg: float) -> float:
    """The payload sphere's moment of inertia about any axis through its centre, kg m^2."""
    return 0.4 * kg * PAYLOAD_RADIUS_M ** 2


def write_payload(payload: Payload | None, vehicle_mass: float, inertia: np.ndarray,
                  p: np.ndarray) -> np.ndarray:
    """Pack `payload` into the dynamics parameters `p` given the bare vehicle's mass (kg) and
    inertia (3, 3); returns the inertia at t = 0 (p[P_MASS] is set to the mass at t = 0)."""
    p[dyn.P_PAYLOAD_T] = math.inf
    p[dyn.P_PAYLOAD_APPLIED_T] = math.nan
    pl = payload or Payload(0.0)
    eye = np.eye(3)
    j0 = inertia + payload_inertia(pl.initial) * eye
    j1 = inertia + payload_inertia(pl.final) * eye
    p[dyn.P_MASS] = vehicle_mass + pl.initial
    p[dyn.P_PAYLOAD_KG] = pl.initial
    p[dyn.P_PAYLOAD_KG_AFTER] = pl.final
    p[dyn.P_PAYLOAD_MASS_AFTER] = vehicle_mass + pl.final
    p[dyn.P_PAYLOAD_J : dyn.P_PAYLOAD_J + 9] = j1.ravel()
    p[dyn.P_PAYLOAD_JINV : dyn.P_PAYLOAD_JINV + 9] = np.linalg.inv(j1).ravel()
    if pl.changes:
        p[dyn.P_PAYLOAD_T] = pl.time
    return j0


def applied_time(p: np.ndarray) -> float | None:
    """Sim time (s) at which the payload change took effect, None when it has not (yet)."""
    t = p[dyn.P_PAYLOAD_APPLIED_T]
    return None if math.isnan(t) else float(t)
