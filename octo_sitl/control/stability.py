"""A sampled-loop stability check of the PIV velocity terms (SPEC §4, *measured*).

The velocity gain kv acts on the rate of an axis whose inertia is J (or m): with a control
period T the inner loop behaves like omega[k+1] = (1 - kv T / J) omega[k], which diverges
once kv T / J > 2. The paper's gains (kv/J about 1,000 to 5,700 1/s) need about 10 kHz.
"""

from __future__ import annotations

from dataclasses import dataclass

from octo_sitl.control.airframe_tables import ControlledAirframe
from octo_sitl.control.fuzzy import SYSTEMS

KV = 1  # index of kv among (kp, kv, ki)


@dataclass(frozen=True)
class LoopMargin:
    """kv T / inertia of one axis at the largest kv the gain set can produce."""

    axis: str
    kv_max: float  # N m s / rad or N s / m
    inertia: float  # kg m^2 or kg
    ratio: float  # kv T / inertia; >= 2 is unstable
    min_rate: float  # Hz at which the ratio reaches 2

    @property
    def stable(self) -> bool:
        return self.ratio < 2.0


def velocity_loop_margins(airframe: ControlledAirframe, control_rate: float,
                          fuzzy: bool) -> list[LoopMargin]:
    """Margins of the six axes (attitude against J's diagonal, translation against m)."""
    inertia = {"roll": airframe.inertia[0, 0], "pitch": airframe.inertia[1, 1],
               "yaw": airframe.inertia[2, 2]}
    out = []
    for i, name in enumerate(SYSTEMS):
        kv = (float(airframe.fuzzy.output_max[i, KV]) if fuzzy
              else float(airframe.fixed_gains[i, KV]))
        j = inertia.get(name, airframe.mass)
        ratio = kv / (j * control_rate)
        out.append(LoopMargin(name, kv, j, ratio, kv / (2.0 * j)))
    return out


def stability_warnings(airframe: ControlledAirframe, control_rate: float,
                       fuzzy: bool) -> list[str]:
    """One line per axis whose velocity loop is unstable at `control_rate` Hz."""
    return [
        f"{m.axis}: kv T / J = {m.ratio:.2f} >= 2 at {control_rate:g} Hz (kv up to {m.kv_max:g}, "
        f"inertia {m.inertia:g}): this gain set is unstable below about {m.min_rate:,.0f} Hz "
        f"(SPEC §4)"
        for m in velocity_loop_margins(airframe, control_rate, fuzzy)
        if not m.stable
    ]
