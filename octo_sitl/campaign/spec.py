"""A Monte Carlo campaign's SPEC.yaml: which inputs of a flight are uncertain and how each is
sampled, seeded per flight.

    seed: 0                  # campaign seed (int)
    scenario: paper          # 'paper' or a scenario YAML path (relative to the SPEC file)
    duration_s: 30           # optional: shorten the scenario
    world: room              # optional: a built-in world or a world YAML (relative to the
                             # SPEC file); its walls, pipes and ceiling meet the hull
    inputs:                  # any of INPUTS; an input left out takes its default
      mass_scale: {uniform: [0.9, 1.1]}
      failure_rotor: {choice: [0, 1, 2, 3, 4, 5, 6, 7, 8]}   # 0: no failure
      controller: fixed                                     # a constant
      payload_kg: {uniform: [0.0, 0.9]}                     # heavy cargo, kg

An input is a constant or a one-key mapping: `uniform: [lo, hi]`, `normal: [mean, sd]`
(numbers only) or `choice: [a, b, ...]` (optionally `weights: [...]` beside it). Flight i
draws input j from its own stream `numpy.random.default_rng([seed, i, j])`, so every engine,
worker count and order of execution gives the same inputs for flight i, and changing one
input's distribution leaves the others' draws alone.

Every flight's inputs are drawn and checked before anything flies: an unknown key, a
distribution that cannot be sampled or a value outside its input's domain (a rotor index
outside 0..8) is a ConfigError naming the key. The scenario file is read by the driver and
its text goes to the workers with the SPEC, so a flight on any engine flies the file the
driver read (and `fingerprint` covers it); a world file likewise. A flight that hits the
world's geometry above the hull's crash speed is a `crash` (its row's `world_contacts` counts
the contacts, that one included).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from octo_sitl import yaml_io
from octo_sitl.errors import ConfigError

Check = Callable[[Any], bool]


def _num(lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False,
         hi_open: bool = False) -> Check:
    def ok(v: Any) -> bool:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
        return (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    return ok


def _one_of(*options: Any) -> Check:
    return lambda v: isinstance(v, str | int) and not isinstance(v, bool) and v in options


def _boolean(v: Any) -> bool:
    return isinstance(v, bool)


def _name(v: Any) -> bool:
    return isinstance(v, str) and bool(v)


@dataclass(frozen=True)
class Input:
    """One uncertain input: its default, its domain and what the domain means."""

    default: Any
    check: Check
    domain: str
    numeric: bool = True  # uniform/normal allowed


# In sampling order; new inputs go at the end (existing streams stay as they are).
INPUTS: dict[str, Input] = {
    "mass_scale": Input(1.0, _num(0.0, lo_open=True), "a number > 0"),
    "inertia_scale": Input(1.0, _num(0.0, lo_open=True), "a number > 0"),
    "motor_lag_s": Input(0.0, _num(0.0, 1.0), "a number of seconds in [0, 1]"),
    "disturbance_amplitude_N_m": Input(4.0, _num(-100.0, 100.0), "a number in [-100, 100]"),
    "disturbance_time_s": Input(9.0, _num(0.0), "a number of seconds >= 0"),
    "disturbance_placement": Input("command", _one_of("command", "body", "off"),
                                   "command, body or off", numeric=False),
    "wind_speed_m_s": Input(0.0, _num(0.0, 30.0), "a number in [0, 30] m/s"),
    "wind_from_deg": Input(0.0, _num(-360.0, 360.0), "a number of degrees in [-360, 360]"),
    "gust_intensity": Input("none", _one_of("none", "light", "moderate", "severe"),
                            "none, light, moderate or severe", numeric=False),
    "failure_rotor": Input(0, _one_of(*range(9)), "a rotor 1..8, or 0 for none",
                           numeric=False),
    "failure_time_s": Input(12.0, _num(0.0), "a number of seconds >= 0"),
    "failure_mode": Input("loss", _one_of("loss", "stuck", "efficiency"),
                          "loss, stuck or efficiency", numeric=False),
    "failure_efficiency": Input(0.5, _num(0.0, 1.0, hi_open=True), "a number in [0, 1)"),
    "controller": Input("fuzzy", _one_of("fuzzy", "fixed"), "fuzzy or fixed", numeric=False),
    "gain_set": Input("auto", _name, "a gain set name, or auto", numeric=False),
    "control_rate_hz": Input(10_000.0, _num(1.0, 100_000.0), "a rate in [1, 100000] Hz"),
    "reallocation": Input(True, _boolean, "true or false", numeric=False),
    # Heavy cargo (physics/payload.py): payload_kg at the centre of gravity, picked up at
    # payload_t_s (0: carried from the start) or, with payload_drop, released then; at most
    # 2 x the airframe's mass, a change no later than the flight's end (check_flights).
    "payload_kg": Input(0.0, _num(0.0), "a number of kg >= 0"),
    "payload_t_s": Input(0.0, _num(0.0), "a number of seconds >= 0"),
    "payload_drop": Input(False, _boolean, "true or false", numeric=False),
}
TOP_KEYS = ("seed", "scenario", "duration_s", "inputs", "world")

# With no SPEC: the paper's scenario (Table 6 vehicle, 10 kHz fuzzy PIV, command
# disturbance) with Table 6's mass and inertia uncertain by 10 % and 20 %, motor lag up to
# 5 ms, the disturbance's peak anywhere in [0, 6] N m between 6 and 20 s, and a rotor lost
# (or none: 0) at a time in [5, 25] s.
DEFAULT_SPEC: dict[str, Any] = {
    "seed": 0,
    "scenario": "paper",
    "inputs": {
        "mass_scale": {"uniform": [0.9, 1.1]},
        "inertia_scale": {"uniform": [0.8, 1.2]},
        "motor_lag_s": {"uniform": [0.0, 0.005]},
        "disturbance_amplitude_N_m": {"uniform": [0.0, 6.0]},
        "disturbance_time_s": {"uniform": [6.0, 20.0]},
        "failure_rotor": {"choice": list(range(9))},
        "failure_time_s": {"uniform": [5.0, 25.0]},
    },
}


@dataclass(frozen=True)
class Distribution:
    """How one input is drawn: `kind` constant | uniform | normal | choice."""

    kind: str
    args: tuple
    weights: tuple[float, ...] | None = None

    def draw(self, rng: np.random.Generator) -> Any:
        if self.kind == "constant":
            return self.args[0]
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            return float(rng.normal(self.args[0], self.args[1]))
        i = int(rng.choice(len(self.args), p=self.weights))
        return self.args[i]

    @property
    def varies(self) -> bool:
        return self.kind != "constant" and not (self.kind == "choice" and len(self.args) == 1)


def _finite_numbers(v: Any, n: int) -> bool:
    return (isinstance(v, list | tuple) and len(v) == n
            and all(_num()(x) for x in v))


def parse_distribution(key: str, doc: Any) -> Distribution:
    """A Distribution from the YAML value of input `key`; ConfigError naming the key."""
    spec = INPUTS[key]
    where = f"inputs.{key}"
    if not isinstance(doc, Mapping):
        if not spec.check(doc):
            raise ConfigError(f"{where}: must be {spec.domain}, got {doc!r}")
        return Distribution("constant", (doc,))
    kinds = [k for k in doc if k != "weights"]
    if len(kinds) != 1 or kinds[0] not in ("uniform", "normal", "choice"):
        raise ConfigError(f"{where}: expected a value or one of uniform: [lo, hi], "
                          f"normal: [mean, sd], choice: [...], got {dict(doc)!r}")
    kind = kinds[0]
    args = doc[kind]
    if "weights" in doc and kind != "choice":
        raise ConfigError(f"{where}: weights only go with choice")
    if kind in ("uniform", "normal"):
        if not spec.numeric:
            raise ConfigError(f"{where}: {kind} cannot sample {spec.domain}; use choice")
        if not _finite_numbers(args, 2):
            raise ConfigError(f"{where}: {kind} needs two finite numbers, got {args!r}")
        a, b = float(args[0]), float(args[1])
        if kind == "uniform":
            if b < a:
                raise ConfigError(f"{where}: uniform needs lo <= hi, got [{a:g}, {b:g}]")
            for v in (a, b):
                if not spec.check(v):
                    raise ConfigError(f"{where}: uniform bound {v:g} is outside {spec.domain}")
        elif b < 0:
            raise ConfigError(f"{where}: normal needs sd >= 0, got {b:g}")
        return Distribution(kind, (a, b))
    if not isinstance(args, list | tuple) or not args:
        raise ConfigError(f"{where}: choice needs a non-empty list, got {args!r}")
    for v in args:
        if not spec.check(v):
            raise ConfigError(f"{where}: choice {v!r} is not {spec.domain}")
    weights = None
    if "weights" in doc:
        w = doc["weights"]
        if not (_finite_numbers(w, len(args)) and all(x >= 0 for x in w) and sum(w) > 0):
            raise ConfigError(f"{where}: weights must be {len(args)} numbers >= 0 with a "
                              f"positive sum, got {w!r}")
        weights = tuple(float(x) / sum(w) for x in w)
    return Distribution("choice", tuple(args), weights)


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed SPEC: seed, scenario, optional duration, and a Distribution per input."""

    seed: int
    scenario: str
    duration: float | None
    inputs: dict[str, Distribution] = field(default_factory=dict)
    document: dict = field(default_factory=dict)  # as given (for campaign.json)
    scenario_file: str | None = None  # the scenario YAML's resolved path (None: paper)
    scenario_text: str | None = None  # its text, as the driver read it
    world: str | None = None  # a built-in world's name or a world YAML path (None: outdoor)
    world_file: str | None = None  # the world YAML's resolved path (None: built-in or none)
    world_text: str | None = None  # its text, as the driver read it
    # Hook for `octo-sitl tune` (octo_sitl/tune/), empty for a campaign: "airframe_text"
    # (the airframe YAML every flight flies, with the trial's gain set), "extra_delay_steps"
    # (FlightConfig's link delay) and "step_metrics" (rows also get the worst overshoot and
    # 2 % settling time over the scenario's reference changes).
    overrides: dict = field(default_factory=dict)

    def with_files(self, base: str | Path = ".") -> CampaignSpec:
        """This SPEC with its scenario file read, a relative path taken from `base` (the
        SPEC file's folder); ConfigError naming the file when it cannot be read."""
        out = self
        if self.scenario != "paper" and self.scenario_text is None:
            p = Path(self.scenario).expanduser()
            if not p.is_absolute():
                p = Path(base) / p
            text = read_text(p, f"scenario {self.scenario!r}")
            out = replace(out, scenario_file=str(p.resolve()), scenario_text=text)
        if self.world is not None and self.world_text is None:
            from octo_sitl.physics.world import builtin_worlds

            if self.world not in builtin_worlds():
                p = Path(self.world).expanduser()
                if not p.is_absolute():
                    p = Path(base) / p
                text = read_text(p, f"world {self.world!r}")
                out = replace(out, world_file=str(p.resolve()), world_text=text)
        return out

    def load_world(self):
        """The World of this SPEC (None: outdoor, no geometry); ConfigError naming it."""
        from octo_sitl import yaml_io
        from octo_sitl.physics.world import load_world, parse_world

        if self.world is None:
            return None
        if self.world_text is None:
            return load_world(self.world)
        where = self.world_file or self.world
        return parse_world(yaml_io.load_mapping(self.world_text, where), where)

    def payload(self) -> str:
        """What a worker needs to fly any flight of this SPEC (JSON: the SPEC and the text of
        the files it names)."""
        doc = {"spec": self.document, "scenario_file": self.scenario_file,
               "scenario_text": self.scenario_text, "world_file": self.world_file,
               "world_text": self.world_text}
        if self.overrides:
            doc["overrides"] = self.overrides
        return json.dumps(doc, sort_keys=True)

    @classmethod
    def from_payload(cls, payload: str) -> CampaignSpec:
        d = json.loads(payload)
        return replace(cls.from_doc(d["spec"]), scenario_file=d["scenario_file"],
                       scenario_text=d["scenario_text"], world_file=d.get("world_file"),
                       world_text=d.get("world_text"), overrides=d.get("overrides", {}))

    def fingerprint(self) -> str:
        """sha256 over everything that decides a flight: the SPEC and the content of the
        files it names (not their paths' spelling)."""
        files = {"scenario": None if self.scenario_text is None else
                 hashlib.sha256(self.scenario_text.encode()).hexdigest()}
        if self.world_text is not None:  # a world file: its content, not its path
            files["world"] = hashlib.sha256(self.world_text.encode()).hexdigest()
        doc = {k: v for k, v in self.document.items()
               if k != "scenario" and not (k == "world" and self.world_text is not None)}
        text = json.dumps({"spec": doc, "files": files}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    @classmethod
    def from_doc(cls, doc: Any, where: str = "SPEC") -> CampaignSpec:
        if doc is None:
            doc = {}
        if not isinstance(doc, Mapping):
            raise ConfigError(f"{where}: expected a mapping of {', '.join(TOP_KEYS)}")
        for k in doc:
            if k not in TOP_KEYS:
                raise ConfigError(f"{where}: unknown key {k!r} (expected one of "
                                  f"{', '.join(TOP_KEYS)})")
        seed = doc.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"{where}: seed must be an integer >= 0, got {seed!r}")
        scenario = doc.get("scenario", "paper")
        if not isinstance(scenario, str) or not scenario:
            raise ConfigError(f"{where}: scenario must be 'paper' or a YAML path")
        duration = doc.get("duration_s")
        if duration is not None and not _num(0.0, lo_open=True)(duration):
            raise ConfigError(f"{where}: duration_s must be a number > 0, got {duration!r}")
        world = doc.get("world")
        if world is not None and (not isinstance(world, str) or not world):
            raise ConfigError(f"{where}: world must be a built-in world's name or a world "
                              f"YAML path, got {world!r}")
        raw = doc.get("inputs") or {}
        if not isinstance(raw, Mapping):
            raise ConfigError(f"{where}: inputs must be a mapping")
        inputs = {}
        for k, v in raw.items():
            if k not in INPUTS:
                raise ConfigError(f"{where}: unknown key inputs.{k} (inputs: "
                                  f"{', '.join(INPUTS)})")
            inputs[k] = parse_distribution(k, v)
        return cls(seed, scenario, None if duration is None else float(duration), inputs,
                   dict(doc), world=world)

    def sample(self, flight: int) -> dict[str, Any]:
        """The inputs of flight `flight` (every input, in INPUTS order); ConfigError when a
        draw falls outside its input's domain."""
        out = {}
        for j, (key, spec) in enumerate(INPUTS.items()):
            dist = self.inputs.get(key)
            if dist is None:
                out[key] = spec.default
                continue
            v = dist.draw(np.random.default_rng([self.seed, flight, j]))
            if not spec.check(v):
                raise ConfigError(f"inputs.{key}: flight {flight} drew {v!r}, which is not "
                                  f"{spec.domain}")
            out[key] = v
        return out

    def varying(self) -> list[str]:
        """The inputs that vary between flights."""
        return [k for k, d in self.inputs.items() if d.varies]

    def varying_kinds(self) -> dict[str, bool]:
        """The inputs that vary -> whether they are categorical (a choice, or not a number)."""
        return {k: d.kind == "choice" or not INPUTS[k].numeric
                for k, d in self.inputs.items() if d.varies}


def read_text(p: Path, what: str) -> str:
    """The text of file `p`; ConfigError naming `what` when unreadable or not text."""
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read {what}: {e.strerror}") from None
    if b"\0" in data:
        raise ConfigError(f"{p}: {what} is not a text file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: {what} is not UTF-8 text") from None


def read_yaml(p: Path, what: str) -> Any:
    """The YAML document in file `p` (None when empty); ConfigError naming the file and, for
    invalid YAML, the line (the SPEC and TUNE.yaml loaders share it)."""
    text = read_text(p, what)
    try:
        return yaml_io.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{p}: not valid YAML{at}") from None


def load_spec(path: str | Path | None) -> CampaignSpec:
    """The SPEC at `path` (its scenario file read, relative to the SPEC's folder), or
    DEFAULT_SPEC; ConfigError naming the file and key. An empty SPEC file is refused (it
    would fly N identical flights)."""
    if path is None:
        return CampaignSpec.from_doc(DEFAULT_SPEC, "default SPEC")
    p = Path(path)
    doc = read_yaml(p, "the SPEC")
    if doc is None or doc == {}:
        raise ConfigError(f"{p}: the SPEC is empty (give seed, scenario, duration_s, inputs; "
                          "without a SPEC the built-in default flies)")
    return CampaignSpec.from_doc(doc, str(p)).with_files(p.parent)
