"""Formations: N slots that move with a formation reference (issue 15, docs/swarm.md).

The formation reference is a scenario's reference point (the paper's square path by default,
sim/references.py). Slot i's reference is that point plus the slot's horizontal offset
(north, east, m), which may change during the flight (`changes`, with the scenario's
transition profile), at the reference's altitude or at the slot's own cruise altitude
(`altitude_m`: the reference's vertical changes scaled so that its highest point is that
altitude; take-off and landing stay smooth). Every slot is a scenario's change arrays, so the
compiled `reference_at` flies it unchanged.

Built in: N slots on a circle of radius r around the reference point, slot i at the angle
2 pi i / N from north towards east. A YAML file gives others (see `load_formation`).

The planner check (`check_separation`) samples the slot trajectories before flight and
refuses a formation whose slots come closer than its minimum separation, by default twice the
hull radius plus `SEPARATION_MARGIN_M`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from octo_sitl import yaml_io
from octo_sitl.errors import ConfigError
from octo_sitl.scenario import REFERENCE_AXES, Scenario
from octo_sitl.sim.references import N_REF, reference_at

SEPARATION_MARGIN_M = 0.2  # m, added to two hull radii for the default minimum separation
CHECK_RATE_HZ = 100.0  # samples per second of the planner check
_TOP_KEYS = ("name", "description", "min_separation_m", "circle_radius_m", "slots")
_SLOT_KEYS = ("north_m", "east_m", "altitude_m", "changes")
_CHANGE_KEYS = ("t_s", "north_m", "east_m")


@dataclass(frozen=True)
class SlotChange:
    """At `t` s the slot's offset on `axis` ('x' north or 'y' east) moves to `value` m."""

    t: float
    axis: str
    value: float


@dataclass(frozen=True)
class Slot:
    """A place in the formation: offset (north, east, m) from the reference point."""

    north: float
    east: float
    altitude: float | None = None  # m above ground at cruise; None: the reference's
    changes: tuple[SlotChange, ...] = ()


@dataclass(frozen=True)
class Formation:
    """N slots and the separation the planner keeps (m)."""

    name: str
    slots: tuple[Slot, ...]
    min_separation: float  # m
    source: str = "built-in"

    @property
    def n(self) -> int:
        return len(self.slots)


@dataclass(frozen=True)
class SlotReference:
    """One slot's reference as the arrays of `reference_at` (see Scenario.change_arrays)."""

    axis: np.ndarray  # int64, 0..3 = x, y, z, psi
    t0: np.ndarray  # s
    delta: np.ndarray  # m or rad
    base: np.ndarray  # (4,) initial x, y, z, psi


def default_min_separation(hull_radius: float) -> float:
    """Two hull radii plus SEPARATION_MARGIN_M, m."""
    return 2.0 * hull_radius + SEPARATION_MARGIN_M


def default_circle_radius(n: int, min_separation: float) -> float:
    """Radius (m) of the built-in circle: neighbours 1.5 minimum separations apart, at least
    1 m (0 for one vehicle: it flies the reference itself)."""
    if n <= 1:
        return 0.0
    return max(1.0, 1.5 * min_separation / (2.0 * math.sin(math.pi / n)))


def circle(n: int, radius: float, min_separation: float) -> Formation:
    """The built-in formation: slot i at angle 2 pi i / n (from north towards east)."""
    slots = tuple(Slot(radius * math.cos(2.0 * math.pi * i / n),
                       radius * math.sin(2.0 * math.pi * i / n)) for i in range(n))
    return Formation(f"circle r={radius:g} m", slots, min_separation)


def _num(value, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{where} must be > 0, got {value!r}")
    return float(value)


def _keys(doc: dict, allowed: tuple[str, ...], where: str) -> None:
    for k in doc:
        if k not in allowed:
            raise ConfigError(f"{where}: unknown key {k!r} (use {', '.join(allowed)})")


def _slot(doc, where: str) -> Slot:
    if not isinstance(doc, dict):
        raise ConfigError(f"{where} must be a mapping of {', '.join(_SLOT_KEYS)}")
    _keys(doc, _SLOT_KEYS, where)
    alt = doc.get("altitude_m")
    changes = doc.get("changes") or []
    if not isinstance(changes, list):
        raise ConfigError(f"{where}.changes must be a list of {{t_s, north_m, east_m}}")
    out = []
    for j, c in enumerate(changes):
        w = f"{where}.changes[{j}]"
        if not isinstance(c, dict) or "t_s" not in c:
            raise ConfigError(f"{w} must be a mapping with t_s and north_m and/or east_m")
        _keys(c, _CHANGE_KEYS, w)
        t = _num(c["t_s"], f"{w}.t_s")
        if t < 0:
            raise ConfigError(f"{w}.t_s must be >= 0, got {t:g}")
        moved = [(a, k) for a, k in (("x", "north_m"), ("y", "east_m")) if k in c]
        if not moved:
            raise ConfigError(f"{w} moves nothing: give north_m and/or east_m")
        out += [SlotChange(t, a, _num(c[k], f"{w}.{k}")) for a, k in moved]
    return Slot(_num(doc.get("north_m", 0.0), f"{where}.north_m"),
                _num(doc.get("east_m", 0.0), f"{where}.east_m"),
                None if alt is None else _num(alt, f"{where}.altitude_m", positive=True),
                tuple(out))


def load_formation(path: str | Path, n_vehicles: int, hull_radius: float) -> Formation:
    """A formation YAML (schema: docs/swarm.md); one-line ConfigError naming file and key for
    unreadable or broken YAML, unknown keys, bad values, or a slot count other than
    `n_vehicles`."""
    where = str(path)
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ConfigError(f"{where}: cannot read formation: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{where}: not a text file") from None
    doc = yaml_io.load_mapping(text, where)
    _keys(doc, _TOP_KEYS, where)
    name = str(doc.get("name", Path(path).stem))
    sep = doc.get("min_separation_m")
    sep = (default_min_separation(hull_radius) if sep is None
           else _num(sep, f"{where}: min_separation_m", positive=True))
    has_slots, has_circle = "slots" in doc, "circle_radius_m" in doc
    if has_slots == has_circle:
        raise ConfigError(f"{where}: give either slots (a list) or circle_radius_m")
    if has_circle:
        r = _num(doc["circle_radius_m"], f"{where}: circle_radius_m", positive=True)
        f = circle(n_vehicles, r, sep)
        return Formation(name, f.slots, sep, where)
    slots = doc["slots"]
    if not isinstance(slots, list) or not slots:
        raise ConfigError(f"{where}: slots must be a non-empty list of mappings")
    if len(slots) != n_vehicles:
        raise ConfigError(f"{where}: {len(slots)} slots for {n_vehicles} vehicles "
                          f"(--vehicles must match)")
    return Formation(name, tuple(_slot(s, f"{where}: slots[{i}]") for i, s in enumerate(slots)),
                     sep, where)


def start_positions(formation: Formation, origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    ) -> tuple[tuple[float, float, float], ...]:
    """Start pose of each slot's vehicle (m, NED): `origin` (the reference point's start)
    moved by the slot's offset at t = 0, so each vehicle starts under its slot."""
    x0, y0, z0 = origin
    return tuple((x0 + s.north, y0 + s.east, z0) for s in formation.slots)


def _cruise_altitude(scenario: Scenario) -> float:
    """Highest altitude (m, -z) the scenario's reference reaches."""
    axis, t0, delta, base = scenario.change_arrays()
    z = base[2] + np.cumsum(np.where(axis == REFERENCE_AXES.index("z"), delta, 0.0))
    return float(max(-base[2], *(-z))) if len(z) else float(-base[2])


def slot_reference(scenario: Scenario, slot: Slot) -> SlotReference:
    """The slot's reference arrays: the scenario's, its z changes scaled to the slot's
    altitude, the base moved by the offset, then the slot's own offset changes."""
    axis, t0, delta, base = scenario.change_arrays()
    base = base.copy()
    base[0] += slot.north
    base[1] += slot.east
    delta = delta.copy()
    if slot.altitude is not None:
        cruise = _cruise_altitude(scenario)
        if cruise <= 0.0:
            raise ConfigError(f"slot altitude {slot.altitude:g} m: the scenario "
                              f"'{scenario.name}' never leaves the ground")
        delta[axis == 2] *= slot.altitude / cruise
    if slot.changes:
        current = {"x": slot.north, "y": slot.east}
        extra = []
        for c in sorted(slot.changes, key=lambda c: c.t):
            extra.append((REFERENCE_AXES.index(c.axis), c.t, c.value - current[c.axis]))
            current[c.axis] = c.value
        axis = np.concatenate([axis, np.array([e[0] for e in extra], dtype=np.int64)])
        t0 = np.concatenate([t0, np.array([e[1] for e in extra])])
        delta = np.concatenate([delta, np.array([e[2] for e in extra])])
    return SlotReference(axis, t0, delta, base)


def slot_positions(formation: Formation, scenario: Scenario, times: np.ndarray) -> np.ndarray:
    """(n slots, len(times), 3) reference positions (m, NED) of every slot."""
    out = np.zeros((formation.n, len(times), 3))
    ref = np.zeros(N_REF)
    dur = scenario.transition_duration
    for i, slot in enumerate(formation.slots):
        r = slot_reference(scenario, slot)
        for k, t in enumerate(times):
            reference_at(float(t), r.axis, r.t0, r.delta, r.base, dur, ref)
            out[i, k] = ref[:3]
    return out


@dataclass(frozen=True)
class Approach:
    """The closest two slots (or vehicles) come: pair (i < j), distance m, time s."""

    i: int
    j: int
    distance: float
    t: float


def closest_approach(times: np.ndarray, pos: np.ndarray) -> Approach | None:
    """The closest approach over all pairs of positions `pos` (n, len(times), 3, m; NaN
    ignored); None for fewer than two."""
    n = pos.shape[0]
    best = None
    for i in range(n - 1):
        d = np.linalg.norm(pos[i + 1:] - pos[i], axis=2)  # (n - i - 1, T)
        d = np.where(np.isnan(d), np.inf, d)
        j, k = np.unravel_index(int(np.argmin(d)), d.shape)
        if best is None or d[j, k] < best.distance:
            best = Approach(i, i + 1 + int(j), float(d[j, k]), float(times[k]))
    return best


def first_below(times: np.ndarray, pos: np.ndarray, limit: float) -> Approach | None:
    """The first time any pair is closer than `limit` (m), with that pair and distance."""
    n = pos.shape[0]
    first = None
    for i in range(n - 1):
        d = np.linalg.norm(pos[i + 1:] - pos[i], axis=2)
        hit = np.argwhere(d < limit)
        if len(hit):
            k = int(hit[:, 1].min())
            j = int(hit[hit[:, 1] == k][0, 0])
            if first is None or times[k] < first.t:
                first = Approach(i, i + 1 + j, float(d[j, k]), float(times[k]))
    return first


def check_separation(formation: Formation, scenario: Scenario) -> Approach:
    """The planner check before flight: sample the slots at CHECK_RATE_HZ over the scenario;
    a one-line ConfigError naming the slots and the time when two come closer than the
    formation's minimum separation. Returns the closest approach (pair 0, 0 at inf m for
    one slot)."""
    times = np.arange(0.0, scenario.duration + 0.5 / CHECK_RATE_HZ, 1.0 / CHECK_RATE_HZ)
    pos = slot_positions(formation, scenario, times)
    bad = first_below(times, pos, formation.min_separation)
    if bad is not None:
        low = closest_approach(times, pos)
        raise ConfigError(
            f"formation '{formation.name}': slots {bad.i} and {bad.j} are {bad.distance:.2f} m "
            f"apart at t = {bad.t:.2f} s, below the minimum separation "
            f"{formation.min_separation:.2f} m (closest: slots {low.i} and {low.j}, "
            f"{low.distance:.2f} m at t = {low.t:.2f} s); --no-separation-check flies it "
            f"anyway")
    low = closest_approach(times, pos)
    return low or Approach(0, 0, math.inf, 0.0)
