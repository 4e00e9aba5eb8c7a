"""TUNE.yaml: what `octo-sitl tune` tunes, on which flights, for which objective.

    study: px4_250hz_lag          # Optuna study name (default: tune)
    airframe: airframe.yaml       # optional, relative to TUNE.yaml (default: octo_mini)
    base_gain_set: px4_250hz      # the set tuned around ('paper': Tables 2-5 unscaled)
    name: tuned_250hz             # the gain set written to DIR/airframe.yaml (default: tuned)
    control_rate_hz: 250          # the loop rate flown (default: the base set's, paper 10000)
    motor_lag_s: 0.02             # first-order motor lag (default: the base set's, paper 0)
    extra_delay_steps: 2          # link delay in control steps (FlightConfig, default 0)
    attitude_rate_input: filtered_setpoint_rate   # what the attitude schedulers read
                                  # (fuzzy.ATTITUDE_RATE_INPUTS; default: the base set's)
    seed: 0                       # the sampler's seed
    tune:
      scales:                     # multipliers on the base set's factors, [lo, hi] > 0
        x: {kp: [0.5, 2.0], kv: [0.5, 2.0]}
        z: {kp: [0.7, 1.5]}
      terms:                      # multipliers on an output term's points [a, b, c, d]
        x: {kv: {SP: [0.8, 1.2], BP: [0.9, 1.5]}}   # bounds must keep Z < SP < BP
      physical:                   # per group of systems: Z-level bandwidth (rad/s), damping,
        roll+pitch+yaw: {bandwidth: [1, 200], damping: [0.05, 20], integral: [0.001, 30]}
                                  # integral rate (1/s) -> kp, kv, ki (tune/space.py);
                                  # or integral_ratio: [0, 2] (w_i / w; from 0: uniform)
    flights:
      spec: {seed: 1, duration_s: 12, inputs: {...}}   # a campaign SPEC, or its path
      per_trial: 4                # flights 0..N-1 of the SPEC judge every trial
    objective:
      metrics: [rmse]             # one or more of METRICS (several: multi-objective)
      aggregate: cvar             # worst (default) or cvar: mean of the worst alpha part
      alpha: 0.25
      sampler: tpe                # tpe | cmaes (one metric) or nsga2 (default for several)
      penalty: {saturation: 0.1}  # per flight, weight x metric added to every objective
                                  # (here 0.1 m per unit of saturated fraction)
      constraints: {saturation: 0.005}  # a metric's worst over the flights at most the
                                  # limit: feasible trials rank first, the others by how far
                                  # over (Optuna constraints_func; tpe and nsga2)

The SPEC's control_rate_hz, motor_lag_s, gain_set and controller inputs are set by the tuner
(they are what a trial changes or fixes). Every error is a ConfigError naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl.campaign.spec import CampaignSpec, load_spec, read_yaml
from octo_sitl.control.fuzzy import ATTITUDE_RATE_INPUTS, OUTPUTS, SYSTEMS
from octo_sitl.errors import ConfigError
from octo_sitl.tune.space import Group, parse_physical

# Per-flight metric -> (campaign row -> value, unit). Lower is better for every one.
METRICS = {
    "rmse": "largest position RMSE of x, y, z (m)",
    "overshoot": "worst overshoot over the reference changes (%)",
    "settling": "worst 2 % settling time over the reference changes (s)",
    "saturation": "fraction of control steps with a rotor at a limit",
    "crashes": "1 for a crash, flip or error, else 0",
    "false_detections": "1 when the failure detector named a rotor that did not fail (or "
                        "before it failed), else 0",
}
AGGREGATES = ("worst", "cvar")
SAMPLERS = ("tpe", "cmaes", "nsga2")
TOP_KEYS = ("study", "airframe", "base_gain_set", "name", "control_rate_hz", "motor_lag_s",
            "extra_delay_steps", "attitude_rate_input", "seed", "tune", "flights",
            "objective")
FIXED_INPUTS = ("control_rate_hz", "motor_lag_s", "gain_set", "controller")
DEFAULT_SPEC = {"seed": 0, "duration_s": 12.0,
                "inputs": {"mass_scale": {"uniform": [0.9, 1.1]},
                           "inertia_scale": {"uniform": [0.8, 1.2]}}}


@dataclass(frozen=True)
class Bound:
    """One tuned multiplier, low and high (> 0): on a system's output universe (kp/kv/ki:
    `term` None), or on the points of one output term (Z, SP, BP) of it."""

    system: str
    output: str
    lo: float
    hi: float
    term: str | None = None

    @property
    def param(self) -> str:
        tail = "" if self.term is None else f".{self.term}"
        return f"{self.system}.{self.output}{tail}"


@dataclass(frozen=True)
class TuneConfig:
    """A parsed TUNE.yaml."""

    study: str
    airframe: str | None
    base_gain_set: str
    name: str
    control_rate_hz: float | None
    motor_lag_s: float | None
    extra_delay_steps: int
    seed: int
    bounds: tuple[Bound, ...]
    spec: CampaignSpec
    per_trial: int
    metrics: tuple[str, ...]
    aggregate: str
    alpha: float
    sampler: str
    document: dict = field(default_factory=dict)
    attitude_rate_input: str | None = None  # None: the base set's (fuzzy.ATTITUDE_RATE_INPUTS)
    physical: tuple[Group, ...] = ()  # tune.physical (tune/space.py)
    penalty: tuple[tuple[str, float], ...] = ()  # objective.penalty: (metric, weight)
    # objective.constraints: (metric, limit): a trial is feasible when the metric's worst
    # over its flights is at most the limit
    constraints: tuple[tuple[str, float], ...] = ()

    @property
    def params(self) -> dict[str, tuple[float, float]]:
        """Every Optuna parameter the study samples -> its [lo, hi] (log-uniform; uniform
        when lo is 0)."""
        out = {b.param: (b.lo, b.hi) for b in self.bounds}
        for g in self.physical:
            out.update(g.params())
        return out


def _mapping(where: str, key: str, v: Any) -> Mapping:
    if not isinstance(v, Mapping):
        raise ConfigError(f"{where}: {key} must be a mapping, got {v!r}")
    return v


def _known(where: str, key: str, m: Mapping, keys: tuple[str, ...]) -> None:
    for k in m:
        if k not in keys:
            raise ConfigError(f"{where}: unknown key {key + '.' if key else ''}{k} "
                              f"(expected one of {', '.join(keys)})")


def _number(where: str, key: str, v: Any, lo: float = -math.inf, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
            or (v <= lo if lo_open else v < lo):
        rel = ">" if lo_open else ">="
        raise ConfigError(f"{where}: {key} must be a finite number {rel} {lo:g}, got {v!r}")
    return float(v)


def _int(where: str, key: str, v: Any, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{where}: {key} must be an integer >= {lo}, got {v!r}")
    return v


def _name(where: str, key: str, v: Any) -> str:
    if not isinstance(v, str) or not v or not v.replace("_", "").replace("-", "").isalnum():
        raise ConfigError(f"{where}: {key} must be a name (letters, digits, _ or -), got {v!r}")
    return v


def _pair(where: str, key: str, b: Any, zero_ok: bool = False) -> tuple[float, float]:
    """[lo, hi] with 0 < lo < hi (`zero_ok`: 0 <= lo; a range from 0 is sampled uniformly)."""
    if not (isinstance(b, list | tuple) and len(b) == 2):
        raise ConfigError(f"{where}: {key} must be [lo, hi], got {b!r}")
    lo = _number(where, f"{key}[0]", b[0], 0.0, lo_open=not zero_ok)
    hi = _number(where, f"{key}[1]", b[1], 0.0, lo_open=True)
    if not lo < hi:
        raise ConfigError(f"{where}: {key} needs lo < hi, got [{lo:g}, {hi:g}]")
    return lo, hi


def _term_bounds(where: str, doc: Any) -> list[Bound]:
    from octo_sitl.control.fuzzy import TERMS

    out = []
    for system, outs in _mapping(where, "tune.terms", doc).items():
        if system not in SYSTEMS:
            raise ConfigError(f"{where}: unknown key tune.terms.{system} (systems: "
                              f"{', '.join(SYSTEMS)})")
        for output, terms in _mapping(where, f"tune.terms.{system}", outs).items():
            if output not in OUTPUTS:
                raise ConfigError(f"{where}: unknown key tune.terms.{system}.{output} "
                                  f"(outputs: {', '.join(OUTPUTS)})")
            for term, b in _mapping(where, f"tune.terms.{system}.{output}", terms).items():
                key = f"tune.terms.{system}.{output}.{term}"
                if term not in TERMS:
                    raise ConfigError(f"{where}: unknown key {key} (terms: {', '.join(TERMS)})")
                out.append(Bound(system, output, *_pair(where, key, b), term=term))
    return out


def _bounds(where: str, doc: Any) -> tuple[tuple[Bound, ...], tuple[Group, ...]]:
    tune = _mapping(where, "tune", doc)
    _known(where, "tune", tune, ("scales", "terms", "physical"))
    out = _term_bounds(where, tune["terms"]) if tune.get("terms") is not None else []
    scales = _mapping(where, "tune.scales", tune.get("scales") or {})
    for system, outs in scales.items():
        if system not in SYSTEMS:
            raise ConfigError(f"{where}: unknown key tune.scales.{system} (systems: "
                              f"{', '.join(SYSTEMS)})")
        outs = _mapping(where, f"tune.scales.{system}", outs)
        for output, b in outs.items():
            key = f"tune.scales.{system}.{output}"
            if output not in OUTPUTS:
                raise ConfigError(f"{where}: unknown key {key} (outputs: {', '.join(OUTPUTS)})")
            out.append(Bound(system, output, *_pair(where, key, b)))
    physical = parse_physical(where, tune["physical"], _pair) \
        if tune.get("physical") is not None else ()
    for g in physical:
        for b in out:
            if b.term is None and b.system in g.systems:
                raise ConfigError(f"{where}: tune.scales.{b.system} and tune.physical.{g.key} "
                                  f"both set {b.system}'s factors (choose one)")
    if not out and not physical:
        raise ConfigError(f"{where}: tune names nothing to tune (tune.scales, tune.terms, "
                          "tune.physical)")
    return tuple(out), physical


def _flights(where: str, base: Path, doc: Any) -> tuple[CampaignSpec, int]:
    m = _mapping(where, "flights", doc if doc is not None else {})
    _known(where, "flights", m, ("spec", "per_trial"))
    per_trial = _int(where, "flights.per_trial", m.get("per_trial", 4), 1)
    raw = m.get("spec", DEFAULT_SPEC)
    if isinstance(raw, str):
        p = Path(raw).expanduser()
        spec = load_spec(p if p.is_absolute() else base / p)
    else:
        spec = CampaignSpec.from_doc(raw, f"{where}: flights.spec").with_files(base)
    for k in FIXED_INPUTS:
        if k in spec.inputs:
            raise ConfigError(f"{where}: flights.spec.inputs.{k} is set by the tuner "
                              f"(TUNE.yaml's control_rate_hz, motor_lag_s, base_gain_set)")
    return spec, per_trial


def _objective(where: str, doc: Any) -> tuple[tuple[str, ...], str, float, str]:
    m = _mapping(where, "objective", doc if doc is not None else {})
    _known(where, "objective", m, ("metrics", "aggregate", "alpha", "sampler", "penalty",
                                   "constraints"))
    metrics = m.get("metrics", ["rmse"])
    if isinstance(metrics, str):
        metrics = [metrics]
    if not isinstance(metrics, list) or not metrics or len(set(metrics)) != len(metrics):
        raise ConfigError(f"{where}: objective.metrics must be a list of distinct metrics")
    for k in metrics:
        if k not in METRICS:
            raise ConfigError(f"{where}: unknown objective metric {k!r} (metrics: "
                              f"{', '.join(METRICS)})")
    agg = m.get("aggregate", "worst")
    if agg not in AGGREGATES:
        raise ConfigError(f"{where}: objective.aggregate must be worst or cvar, got {agg!r}")
    alpha = _number(where, "objective.alpha", m.get("alpha", 0.25), 0.0, lo_open=True)
    if alpha > 1.0:
        raise ConfigError(f"{where}: objective.alpha must be in (0, 1], got {alpha:g}")
    sampler = m.get("sampler", "nsga2" if len(metrics) > 1 else "tpe")
    if sampler not in SAMPLERS:
        raise ConfigError(f"{where}: objective.sampler must be one of {', '.join(SAMPLERS)}, "
                          f"got {sampler!r}")
    if sampler == "cmaes" and len(metrics) > 1:
        raise ConfigError(f"{where}: objective.sampler cmaes takes one metric; nsga2 or tpe "
                          "for several")
    return tuple(metrics), agg, alpha, sampler


def _penalty(where: str, doc: Any) -> tuple[tuple[str, float], ...]:
    """objective.penalty: {metric: weight >= 0}."""
    if doc is None:
        return ()
    out = []
    for k, w in _mapping(where, "objective.penalty", doc).items():
        if k not in METRICS:
            raise ConfigError(f"{where}: unknown objective.penalty metric {k!r} (metrics: "
                              f"{', '.join(METRICS)})")
        out.append((k, _number(where, f"objective.penalty.{k}", w, 0.0)))
    return tuple(out)


def _constraints(where: str, doc: Any, sampler: str) -> tuple[tuple[str, float], ...]:
    """objective.constraints: {metric: limit >= 0}; the sampler must take constraints."""
    if doc is None:
        return ()
    out = []
    for k, limit in _mapping(where, "objective.constraints", doc).items():
        if k not in METRICS:
            raise ConfigError(f"{where}: unknown objective.constraints metric {k!r} (metrics: "
                              f"{', '.join(METRICS)})")
        out.append((k, _number(where, f"objective.constraints.{k}", limit, 0.0)))
    if out and sampler == "cmaes":
        raise ConfigError(f"{where}: objective.constraints needs sampler tpe or nsga2 "
                          "(Optuna's CMA-ES takes no constraints)")
    return tuple(out)


def parse_tune(doc: Any, where: str, base: Path) -> TuneConfig:
    """A TuneConfig from a loaded TUNE.yaml (`base`: the folder relative paths start from)."""
    if doc is None:
        doc = {}
    m = _mapping(where, "the top level", doc)
    _known(where, "", m, TOP_KEYS)
    airframe = m.get("airframe")
    if airframe is not None:
        if not isinstance(airframe, str) or not airframe:
            raise ConfigError(f"{where}: airframe must be a YAML path, got {airframe!r}")
        p = Path(airframe).expanduser()
        airframe = str(p if p.is_absolute() else base / p)
    base_set = m.get("base_gain_set", "paper")
    if not isinstance(base_set, str) or not base_set:
        raise ConfigError(f"{where}: base_gain_set must be a gain set name, got {base_set!r}")
    rate = m.get("control_rate_hz")
    rate = None if rate is None else _number(where, "control_rate_hz", rate, 1.0)
    lag = m.get("motor_lag_s")
    lag = None if lag is None else _number(where, "motor_lag_s", lag, 0.0)
    rate_input = m.get("attitude_rate_input")
    if rate_input is not None and rate_input not in ATTITUDE_RATE_INPUTS:
        raise ConfigError(f"{where}: attitude_rate_input must be one of "
                          f"{', '.join(ATTITUDE_RATE_INPUTS)}, got {rate_input!r}")
    spec, per_trial = _flights(where, base, m.get("flights"))
    metrics, agg, alpha, sampler = _objective(where, m.get("objective"))
    bounds, physical = _bounds(where, m.get("tune"))
    penalty = _penalty(where, (m.get("objective") or {}).get("penalty"))
    constraints = _constraints(where, (m.get("objective") or {}).get("constraints"), sampler)
    return TuneConfig(
        study=_name(where, "study", m.get("study", "tune")),
        airframe=airframe,
        base_gain_set=base_set,
        name=_name(where, "name", m.get("name", "tuned")),
        control_rate_hz=rate,
        motor_lag_s=lag,
        extra_delay_steps=_int(where, "extra_delay_steps", m.get("extra_delay_steps", 0), 0),
        seed=_int(where, "seed", m.get("seed", 0), 0),
        bounds=bounds, physical=physical, penalty=penalty, constraints=constraints,
        spec=spec, per_trial=per_trial, metrics=metrics, aggregate=agg, alpha=alpha,
        sampler=sampler, document=dict(m), attitude_rate_input=rate_input)


def load_tune(path: str | Path | None) -> TuneConfig:
    """The TUNE.yaml at `path` (None: tune every kp/kv of the paper's sets in [0.5, 2] at
    10 kHz on the default flights); ConfigError naming the file and key."""
    if path is None:
        doc = {"tune": {"scales": {s: {"kp": [0.5, 2.0], "kv": [0.5, 2.0]} for s in SYSTEMS}}}
        return parse_tune(doc, "default TUNE", Path("."))
    p = Path(path)
    return parse_tune(read_yaml(p, "TUNE.yaml"), str(p), p.parent)


def aggregate(values: list[float], how: str, alpha: float) -> float:
    """Worst case (max) or CVaR_alpha (mean of the worst ceil(alpha n) values) of per-flight
    values (lower is better)."""
    v = np.sort(np.asarray(values, dtype=float))[::-1]
    if how == "worst":
        return float(v[0])
    k = max(1, math.ceil(alpha * len(v)))
    return float(v[:k].mean())


def with_inputs(spec: CampaignSpec, **inputs: Any) -> CampaignSpec:
    """`spec` with constant inputs set (the tuner's fixed ones). The seed is `spec.seed`,
    written into the document too: a worker rebuilds the SPEC from the document (payload),
    so a seed set with dataclasses.replace alone would not reach the flights' draws."""
    doc = dict(spec.document)
    doc["seed"] = spec.seed
    doc["inputs"] = {**(doc.get("inputs") or {}), **inputs}
    new = CampaignSpec.from_doc(doc)
    return replace(new, scenario_file=spec.scenario_file, scenario_text=spec.scenario_text)
