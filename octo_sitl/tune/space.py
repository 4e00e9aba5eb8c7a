"""The physical search space (TUNE.yaml `tune.physical`): per group of systems, the closed
loop's bandwidth, damping and integral rate at the fuzzy tables' Z level, turned into the
systems' kp, kv, ki factors.

At the Z level (small errors: where the scenario flies) each system is the loop
e'' = -b (kp e + kv e' + ki integral(e)) with b its plant gain: g (m/s^2 per rad of tilt) for
x and y, 1/m (m/s^2 per N) for z, 1/J_ii (rad/s^2 per N m) for roll, pitch, yaw (the airframe's
mass and inertia). A point (bandwidth w rad/s, damping zeta, integral rate w_i 1/s) sets

    kp = w^2 / b,   kv = 2 zeta w / b,   ki = w^2 w_i / b

(characteristic polynomial s^3 + 2 zeta w s^2 + w^2 s + w^2 w_i: for w_i << w the PD pair
at w, zeta and the integral's pole near -w_i). Each system's factor is that gain over its
unscaled table's Z-level gain (the Z term's centroid), so the SP and BP levels keep their
ratios to Z. The systems of a group share (w, zeta, w_i); each gets its own b, so roll,
pitch and yaw in one group are the same loop scaled by their inertia. Without `integral` a
group's ki factors stay the base set's.

`integral_ratio` r instead of `integral` (one or the other) gives the integral rate as a part
of the bandwidth, w_i = r w: the polynomial is s^3 + 2 zeta w s^2 + w^2 s + r w^3, stable
for r < 2 zeta whatever w (Routh), so a box in (w, zeta, r) is a box of loops of one shape
at every bandwidth, where a box in (w, zeta, w_i) holds a strong integral (w_i near w) only
on a thin diagonal.

    tune:
      physical:
        x+y:            {bandwidth: [0.3, 30], damping: [0.05, 5], integral: [0.001, 10]}
        z:              {bandwidth: [0.3, 30], damping: [0.05, 5], integral: [0.001, 10]}
        roll+pitch+yaw: {bandwidth: [1, 200], damping: [0.05, 20], integral_ratio: [0.001, 2]}

Sampled log-uniformly, but for an `integral_ratio` range from 0 (`[0, 2]`), sampled uniformly:
there a log scale spends half its draws on ratios below 1 % (no integral to speak of, all
alike), and the 250 Hz studies (docs/tuning.md) that found sets without an integral first
never left them; 0 is no integral (a ratio of 1e-6, the gain sets' factors being positive).
Trial 0 (the start point) is the base set read in these terms: each
group's values from its first system, clipped into the bounds (so it is the base set itself
only when those values lie inside the bounds and the group's systems agree).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from octo_sitl.control.fuzzy import OUTPUTS, SYSTEMS
from octo_sitl.errors import ConfigError

QUANTITIES = ("bandwidth", "damping", "integral", "integral_ratio")  # rad/s, 1, 1/s, 1
REQUIRED = ("bandwidth", "damping")
RATIO_FLOOR = 1e-6  # integral_ratio 0: no integral to within this (ki factors stay > 0)


@dataclass(frozen=True)
class Group:
    """Systems sharing one (bandwidth, damping, integral rate): each quantity's [lo, hi]
    (None: not tuned; only `integral` and `integral_ratio` may be None, and one of them is)."""

    key: str  # the TUNE.yaml key, e.g. "x+y"
    systems: tuple[str, ...]
    bandwidth: tuple[float, float]
    damping: tuple[float, float]
    integral: tuple[float, float] | None = None
    integral_ratio: tuple[float, float] | None = None  # w_i / w

    def params(self) -> dict[str, tuple[float, float]]:
        """Optuna parameter name -> bounds."""
        out = {f"{self.key}.{q}": getattr(self, q) for q in QUANTITIES}
        return {k: v for k, v in out.items() if v is not None}


def parse_physical(where: str, doc: Any, pair) -> tuple[Group, ...]:
    """`tune.physical` as Groups (ConfigError naming the key); `pair(where, key, v, zero_ok)`
    reads one [lo, hi] > 0 (integral_ratio: lo >= 0)."""
    if not isinstance(doc, Mapping) or not doc:
        raise ConfigError(f"{where}: tune.physical must be a mapping of system groups "
                          f"(e.g. x+y, z, roll+pitch+yaw), got {doc!r}")
    groups, seen = [], set()
    for key, q in doc.items():
        systems = tuple(str(key).split("+"))
        for s in systems:
            if s not in SYSTEMS:
                raise ConfigError(f"{where}: unknown system {s!r} in tune.physical.{key} "
                                  f"(systems: {', '.join(SYSTEMS)}, joined by +)")
            if s in seen:
                raise ConfigError(f"{where}: tune.physical: system {s} is in two groups")
            seen.add(s)
        if not isinstance(q, Mapping):
            raise ConfigError(f"{where}: tune.physical.{key} must be a mapping of "
                              f"{', '.join(QUANTITIES)}, got {q!r}")
        for k in q:
            if k not in QUANTITIES:
                raise ConfigError(f"{where}: unknown key tune.physical.{key}.{k} (expected "
                                  f"one of {', '.join(QUANTITIES)})")
        for k in REQUIRED:
            if k not in q:
                raise ConfigError(f"{where}: tune.physical.{key} needs {k}: [lo, hi]")
        if "integral" in q and "integral_ratio" in q:
            raise ConfigError(f"{where}: tune.physical.{key} sets both integral and "
                              "integral_ratio (choose one)")
        b = {k: pair(where, f"tune.physical.{key}.{k}", q[k], zero_ok=k == "integral_ratio")
             for k in q}
        groups.append(Group(str(key), systems, b["bandwidth"], b["damping"],
                            b.get("integral"), b.get("integral_ratio")))
    return tuple(groups)


def plant_gains(airframe) -> np.ndarray:
    """b (6,) in the order SYSTEMS: g, g, 1/m, 1/Jxx, 1/Jyy, 1/Jzz."""
    j = np.diag(np.asarray(airframe.inertia, dtype=float))
    g = float(airframe.gravity)
    return np.array([g, g, 1.0 / airframe.mass, 1.0 / j[0], 1.0 / j[1], 1.0 / j[2]])


def z_level(airframe, outputs: np.ndarray) -> np.ndarray:
    """(6, 3) kp, kv, ki of the unscaled tables `outputs` at zero error and rate error."""
    from dataclasses import replace

    tables = replace(airframe.fuzzy, outputs=np.asarray(outputs, dtype=float))
    return np.array([tables.evaluate(s, 0.0, 0.0) for s in SYSTEMS])


def gains(b: float, w: float, zeta: float, wi: float | None) -> tuple[float, float, float]:
    """(kp, kv, ki) of one system with plant gain b (ki NaN when wi is None)."""
    return w * w / b, 2.0 * zeta * w / b, (math.nan if wi is None else w * w * wi / b)


def integral_rate(grp: Group, params: Mapping[str, float], w: float) -> float | None:
    """The group's integral rate w_i (1/s) at `params` (None: its ki is not tuned)."""
    if grp.integral is not None:
        return params[f"{grp.key}.integral"]
    if grp.integral_ratio is not None:
        return max(params[f"{grp.key}.integral_ratio"], RATIO_FLOOR) * w
    return None


def multipliers(groups: tuple[Group, ...], b: np.ndarray, z: np.ndarray, scale: np.ndarray,
                params: Mapping[str, float]) -> dict[str, float]:
    """The "system.output" multipliers on the base set's factors `scale` (6, 3) that give
    each group's systems the gains of `params` (plant gains b, Z-level gains z)."""
    out: dict[str, float] = {}
    for grp in groups:
        w = params[f"{grp.key}.bandwidth"]
        zeta = params[f"{grp.key}.damping"]
        wi = integral_rate(grp, params, w)
        for system in grp.systems:
            s = SYSTEMS.index(system)
            for o, k in enumerate(gains(b[s], w, zeta, wi)):
                if math.isfinite(k):
                    out[f"{system}.{OUTPUTS[o]}"] = float(k / (z[s, o] * scale[s, o]))
    return out


def start_point(groups: tuple[Group, ...], b: np.ndarray, z: np.ndarray,
                scale: np.ndarray) -> dict[str, float]:
    """The base set (Z-level gains z x scale) in each group's terms, from its first system,
    clipped into the bounds."""
    out: dict[str, float] = {}
    for grp in groups:
        s = SYSTEMS.index(grp.systems[0])
        kp, kv, ki = z[s] * scale[s]
        w = math.sqrt(b[s] * kp)
        values = {"bandwidth": w, "damping": b[s] * kv / (2.0 * w), "integral": ki / kp,
                  "integral_ratio": ki / kp / w}
        for name, (lo, hi) in grp.params().items():
            out[name] = float(min(hi, max(lo, values[name.rsplit(".", 1)[1]])))
    return out
