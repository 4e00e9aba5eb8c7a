"""Flight scenarios: reference changes and the roll disturbance (paper Sec. 5.3, SPEC §6).

A scenario is data (YAML); the paper's ships as `octo_sitl/data/paper_scenario.yaml`.
References are the sum of transitions: each change moves one axis by `delta` from time
`t0`, either as a step or as a quintic of duration `transition_s` (zero velocity and
acceleration at both ends). The disturbance itself is physics/disturbance.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from octo_sitl import yaml_io
from octo_sitl.errors import ConfigError
from octo_sitl.physics.disturbance import PLACEMENTS, Disturbance
from octo_sitl.sim.references import N_REF, reference_at

REFERENCE_AXES = ("x", "y", "z", "psi")
PROFILES = ("smooth", "step")


@dataclass(frozen=True)
class ReferenceChange:
    """At `t` seconds the reference of `axis` moves to `value` (m, or rad for psi)."""

    t: float
    axis: str
    value: float


@dataclass(frozen=True)
class Scenario:
    """A reference flight: initial references, changes, profile and disturbance."""

    name: str
    duration: float
    initial: dict[str, float]
    changes: tuple[ReferenceChange, ...]
    profile: str = "smooth"
    transition_time: float = 2.0
    disturbance: Disturbance = field(default_factory=Disturbance)

    def with_options(self, **kw) -> Scenario:
        """A copy with fields replaced (validated again)."""
        s = replace(self, **kw)
        s.validate("options")
        return s

    def validate(self, where: str) -> None:
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ConfigError(f"{where}: duration_s must be a positive number, got {self.duration}")
        if self.profile not in PROFILES:
            raise ConfigError(f"{where}: profile must be one of {PROFILES}, got {self.profile!r}")
        if self.profile == "smooth" and not self.transition_time > 0:
            raise ConfigError(f"{where}: transition_s must be > 0, got {self.transition_time}")
        d = self.disturbance
        if d.placement not in PLACEMENTS:
            raise ConfigError(
                f"{where}: disturbance.placement must be one of {PLACEMENTS}, got {d.placement!r}"
            )
        if not (d.width > 0 and all(map(math.isfinite, (d.amplitude, d.peak_time, d.width)))):
            raise ConfigError(f"{where}: disturbance needs finite values and width_s > 0")

    def change_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(axis index, t0, delta, base) for the fast reference kernel; base = initial values."""
        current = dict(self.initial)
        axis_idx, t0, delta = [], [], []
        for c in sorted(self.changes, key=lambda c: c.t):
            axis_idx.append(REFERENCE_AXES.index(c.axis))
            t0.append(c.t)
            delta.append(c.value - current[c.axis])
            current[c.axis] = c.value
        base = np.array([self.initial[a] for a in REFERENCE_AXES], dtype=np.float64)
        return (
            np.array(axis_idx, dtype=np.int64),
            np.array(t0, dtype=np.float64),
            np.array(delta, dtype=np.float64),
            base,
        )

    def change_times(self, axis: str) -> list[float]:
        """Times at which the reference of `axis` changes (s), in order."""
        return sorted(c.t for c in self.changes if c.axis == axis)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(x, y, z, psi) reference and (vx, vy, vz) reference rate at time t (s)."""
        ref = np.zeros(N_REF)
        reference_at(t, *self.change_arrays(), self.transition_duration, ref)
        return ref[:4], ref[4:]

    @property
    def transition_duration(self) -> float:
        """Duration of each reference transition, s (0 for steps)."""
        return self.transition_time if self.profile == "smooth" else 0.0


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    return v


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario YAML (the paper's when `path` is None); errors name file and key."""
    if path is None:
        ref = resources.files("octo_sitl.data").joinpath("paper_scenario.yaml")
        text, where = ref.read_text(), "paper_scenario.yaml"
    else:
        where = str(path)
        try:
            text = Path(path).read_text()
        except OSError as e:
            raise ConfigError(f"{where}: cannot read scenario: {e.strerror}") from None
    try:
        doc = yaml_io.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: not valid YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected a mapping at the top level")
    initial_doc = doc.get("initial", {}) or {}
    if not isinstance(initial_doc, dict):
        raise ConfigError(f"{where}: initial must be a mapping of axis -> value")
    for k in initial_doc:
        if k not in REFERENCE_AXES:
            raise ConfigError(f"{where}: initial.{k}: unknown axis (use {REFERENCE_AXES})")
    initial = {a: _number(initial_doc.get(a, 0.0), f"{where}: initial.{a}") for a in REFERENCE_AXES}
    changes_doc = doc.get("changes")
    if not isinstance(changes_doc, list):
        raise ConfigError(f"{where}: changes must be a list of {{t_s: ..., <axis>: value}}")
    changes = []
    for i, c in enumerate(changes_doc):
        key = f"{where}: changes[{i}]"
        if not isinstance(c, dict) or "t_s" not in c:
            raise ConfigError(f"{key} must be a mapping with t_s")
        t = _number(c["t_s"], f"{key}.t_s")
        axes = [k for k in c if k != "t_s"]
        if not axes:
            raise ConfigError(f"{key} changes no axis")
        for a in axes:
            if a not in REFERENCE_AXES:
                raise ConfigError(f"{key}.{a}: unknown axis (use {REFERENCE_AXES})")
            changes.append(ReferenceChange(t, a, _number(c[a], f"{key}.{a}")))
    dist_doc = doc.get("disturbance") or {"placement": "off"}
    if not isinstance(dist_doc, dict):
        raise ConfigError(f"{where}: disturbance must be a mapping")
    dkey = f"{where}: disturbance"
    dist = Disturbance(
        amplitude=_number(dist_doc.get("amplitude_N_m", 0.0), f"{dkey}.amplitude_N_m"),
        peak_time=_number(dist_doc.get("peak_time_s", 0.0), f"{dkey}.peak_time_s"),
        width=_number(dist_doc.get("width_s", 1.0), f"{dkey}.width_s"),
        placement=str(dist_doc.get("placement", "command")),
    )
    if "duration_s" not in doc:
        raise ConfigError(f"{where}: missing key duration_s")
    scenario = Scenario(
        name=str(doc.get("name", Path(where).stem)),
        duration=_number(doc["duration_s"], f"{where}: duration_s"),
        initial=initial,
        changes=tuple(changes),
        profile=str(doc.get("profile", "smooth")),
        transition_time=_number(doc.get("transition_s", 2.0), f"{where}: transition_s"),
        disturbance=dist,
    )
    scenario.validate(where)
    return scenario
