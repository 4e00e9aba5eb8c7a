"""Gain sets: the paper's fuzzy PIV tables rescaled for a real loop rate (SPEC §4).

The paper's velocity gains are stiff against the inertia (kv/J about 1,000 to 17,000 1/s), so
its tables need a control loop of about 10 kHz. A gain set keeps the fuzzy structure (inputs,
terms, Table 1 rules) and multiplies every term point of each output universe (kp, kv, ki) of
each system by a positive factor: the scheduled gain scales by exactly that factor, because
the centroid of a universe scaled by s is s times the centroid. Input universes are unchanged.
A set may also replace some output terms (`terms`, written by `octo-sitl tune`) before the
scale applies.

Gain sets are data, in the airframe YAML (derivation: `docs/gain_sets.md`)::

    gain_sets:
      px4_250hz:
        description: ...
        control_rate_hz: 250         # the loop rate it was designed for, Hz
        motor_time_constant_s: 0.02  # the motor lag it was designed for, s
        tilt_max_deg: 20             # optional: tilt limit to fly it with, deg
        layer: actuators             # optional: actuators (default) or attitude (see LAYERS)
        attitude_rate_input: filtered_setpoint_rate  # optional: what the roll, pitch and yaw
                                     # schedulers read (fuzzy.ATTITUDE_RATE_INPUTS); default:
                                     # the tables' (fuzzy.attitude_rate_input, the paper's)
        scale:                       # factors on the paper's output universes, per system
          roll: {kp: ..., kv: ..., ki: ...}
          ...                        # all six systems of SYSTEMS
        terms:                       # optional: output membership functions replacing the
          x: {kp: {SP: [a, b, c, d]}}  # airframe's (before the scale), per system/output/term

The name "paper" is reserved for the unscaled tables.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from numbers import Real
from typing import Any

import numpy as np

from octo_sitl.control.airframe_tables import ControlledAirframe
from octo_sitl.control.fuzzy import (
    OUTPUTS,
    RATE_INPUT_KEY,
    SYSTEMS,
    FuzzyTables,
)
from octo_sitl.control.fuzzy_config import parse_attitude_rate_input
from octo_sitl.control.stability import LoopMargin, velocity_loop_margins
from octo_sitl.errors import ConfigError
from octo_sitl.vehicle.airframe import Airframe

PAPER = "paper"  # the unscaled tables of the paper
SECTION = "gain_sets"
_KEYS = ("description", "control_rate_hz", "motor_time_constant_s", "tilt_max_deg", "layer",
         RATE_INPUT_KEY, "scale", "terms", "auto")
# What a set drives: "actuators", the whole cascade down to the rotors (our attitude loop and
# allocation); "attitude", only the navigation and altitude layers, whose attitude setpoint and
# thrust an external attitude controller (PX4's mc_att_control / mc_rate_control) flies.
LAYERS = ("actuators", "attitude")


@dataclass(frozen=True, eq=False)
class GainSet:
    """A named rescaling of the paper's fuzzy output universes (and fixed gains).

    `scale` (6, 3): factor on kp, kv, ki (columns, `OUTPUTS`) of each system (rows, `SYSTEMS`).
    `control_rate` (Hz) and `motor_time_constant` (s) are what the set was designed for;
    `tilt_max` (rad) is the tilt limit to fly it with, None to keep the airframe's.
    `layer` is what it drives (`LAYERS`): only "actuators" sets are chosen automatically,
    and only those with `auto` (YAML `auto: false`: flown by name only, e.g. a tuned set
    beside the hand-derived one the automatic choice keeps).
    `attitude_rate_input` is what its attitude schedulers read (fuzzy.ATTITUDE_RATE_INPUTS),
    None to keep the tables' (the paper's `rate_error`).
    """

    name: str
    description: str
    control_rate: float  # Hz
    motor_time_constant: float  # s
    scale: np.ndarray  # (6, 3), dimensionless
    tilt_max: float | None = None  # rad
    layer: str = "actuators"
    attitude_rate_input: str | None = None
    # Output terms replacing the airframe's (system, output, term) -> [a, b, c, d], before
    # the scale (`octo-sitl tune` writes them); empty: the airframe's.
    terms: tuple[tuple[int, int, int, tuple[float, ...]], ...] = ()
    auto: bool = True  # select_gain_set may choose it

    def __post_init__(self) -> None:
        if self.attitude_rate_input is not None:
            parse_attitude_rate_input("GainSet", "attitude_rate_input", self.attitude_rate_input)
        if self.layer not in LAYERS:
            raise ValueError(f"GainSet.layer: {self.layer!r}, expected one of {LAYERS}")
        s = np.array(self.scale, dtype=np.float64)
        if s.shape != (len(SYSTEMS), len(OUTPUTS)):
            raise ValueError(f"GainSet.scale: shape {s.shape}, expected (6, 3)")
        s.flags.writeable = False
        object.__setattr__(self, "scale", s)


def _number(where: str, key: str, value: Any, *, positive: bool = False,
            nonneg: bool = False) -> float:
    """A finite number at `key`, optionally > 0 or >= 0."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        raise ConfigError(f"{where}: {key} must be a finite number, got {value!r}")
    v = float(value)
    if positive and not v > 0.0:
        raise ConfigError(f"{where}: {key} must be > 0, got {value!r}")
    if nonneg and v < 0.0:
        raise ConfigError(f"{where}: {key} must be >= 0, got {value!r}")
    return v


def _mapping(where: str, key: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: {key} must be a mapping, got {value!r}")
    return value


def _parse_set(where: str, name: str, doc: Any) -> GainSet:
    key = f"{SECTION}.{name}"
    m = _mapping(where, key, doc)
    unknown = [str(k) for k in m if k not in _KEYS]
    if unknown:
        raise ConfigError(f"{where}: {key}: unknown key(s) {', '.join(unknown)} "
                          f"(expected {', '.join(_KEYS)})")
    for k in ("control_rate_hz", "motor_time_constant_s", "scale"):
        if k not in m:
            raise ConfigError(f"{where}: missing key {key}.{k}")
    rate = _number(where, f"{key}.control_rate_hz", m["control_rate_hz"], positive=True)
    tau = _number(where, f"{key}.motor_time_constant_s", m["motor_time_constant_s"], nonneg=True)
    tilt = None
    if "tilt_max_deg" in m:
        tilt_deg = _number(where, f"{key}.tilt_max_deg", m["tilt_max_deg"], positive=True)
        if tilt_deg >= 90.0:
            raise ConfigError(f"{where}: {key}.tilt_max_deg must be < 90, got {tilt_deg:g}")
        tilt = math.radians(tilt_deg)
    layer = m.get("layer", LAYERS[0])
    if layer not in LAYERS:
        raise ConfigError(f"{where}: {key}.layer must be one of {', '.join(LAYERS)}, "
                          f"got {layer!r}")
    rate_input = None
    if RATE_INPUT_KEY in m:
        rate_input = parse_attitude_rate_input(where, f"{key}.{RATE_INPUT_KEY}",
                                               m[RATE_INPUT_KEY])
    desc = m.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(f"{where}: {key}.description must be text, got {desc!r}")

    scale_doc = _mapping(where, f"{key}.scale", m["scale"])
    unknown = [str(k) for k in scale_doc if k not in SYSTEMS]
    if unknown:
        raise ConfigError(f"{where}: {key}.scale: unknown system(s) {', '.join(unknown)} "
                          f"(expected {', '.join(SYSTEMS)})")
    scale = np.ones((len(SYSTEMS), len(OUTPUTS)))
    for s, system in enumerate(SYSTEMS):
        skey = f"{key}.scale.{system}"
        if system not in scale_doc:
            raise ConfigError(f"{where}: missing key {skey} (every system needs its factors)")
        sm = _mapping(where, skey, scale_doc[system])
        unknown = [str(k) for k in sm if k not in OUTPUTS]
        if unknown:
            raise ConfigError(f"{where}: {skey}: unknown output(s) {', '.join(unknown)} "
                              f"(expected {', '.join(OUTPUTS)})")
        for o, output in enumerate(OUTPUTS):
            if output not in sm:
                raise ConfigError(f"{where}: missing key {skey}.{output}")
            scale[s, o] = _number(where, f"{skey}.{output}", sm[output], positive=True)
    terms = _parse_terms(where, key, m.get("terms"))
    auto = m.get("auto", True)
    if not isinstance(auto, bool):
        raise ConfigError(f"{where}: {key}.auto must be true or false, got {auto!r}")
    return GainSet(name, desc.strip(), rate, tau, scale, tilt, layer,
                   attitude_rate_input=rate_input, terms=terms, auto=auto)


def _parse_terms(where: str, key: str, doc: Any) -> tuple:
    """The optional `terms` of a set: system -> output -> term -> [a, b, c, d]."""
    from octo_sitl.control.fuzzy import TERMS
    from octo_sitl.control.fuzzy_config import _parse_term

    if doc is None:
        return ()
    out = []
    for system, outs in _mapping(where, f"{key}.terms", doc).items():
        if system not in SYSTEMS:
            raise ConfigError(f"{where}: {key}.terms: unknown system {system!r}")
        for output, terms in _mapping(where, f"{key}.terms.{system}", outs).items():
            if output not in OUTPUTS:
                raise ConfigError(f"{where}: {key}.terms.{system}: unknown output {output!r}")
            for term, points in _mapping(where, f"{key}.terms.{system}.{output}",
                                         terms).items():
                tkey = f"{key}.terms.{system}.{output}.{term}"
                if term not in TERMS:
                    raise ConfigError(f"{where}: {tkey}: unknown term (expected "
                                      f"{', '.join(TERMS)})")
                p = _parse_term(where, tkey, points, is_input=False)
                out.append((SYSTEMS.index(system), OUTPUTS.index(output), TERMS.index(term),
                            tuple(float(v) for v in p)))
    return tuple(out)


def load_gain_sets(airframe: Airframe) -> dict[str, GainSet]:
    """The gain sets of `airframe.document["gain_sets"]` by name (empty if the section is absent).

    Raises ConfigError naming `airframe.source` and the key for an invalid entry (not a
    mapping, unknown key or system, missing factor, non-positive or non-finite number, the
    reserved name "paper").
    """
    where = airframe.source
    doc = airframe.document.get(SECTION, {})
    if doc is None:
        return {}
    sets: dict[str, GainSet] = {}
    for name, body in _mapping(where, SECTION, doc).items():
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}: {SECTION}: gain set names must be text, got {name!r}")
        if name == PAPER:
            raise ConfigError(f"{where}: {SECTION}.{PAPER}: the name is reserved for the "
                              f"paper's unscaled tables")
        sets[name] = _parse_set(where, name, body)
    return sets


def apply_gain_set(airframe: ControlledAirframe, gain_set: GainSet) -> ControlledAirframe:
    """A new airframe flying `gain_set`: every term point of each system's kp, kv and ki output
    universe, and the fixed gains, multiplied by the set's factors; inputs and rules unchanged.
    The set's tilt limit and attitude schedulers' rate input, if it has them, replace the
    airframe's."""
    f = airframe.fuzzy
    scale = gain_set.scale
    outputs = np.array(f.outputs)
    for s, o, t, points in gain_set.terms:
        outputs[s, o, t] = points
    fuzzy = FuzzyTables(
        inputs=f.inputs,
        outputs=outputs * scale[:, :, None, None],
        rules=f.rules,
        input_max=f.input_max,
        output_max=outputs.max(axis=(2, 3)) * scale,
        attitude_rate_input=gain_set.attitude_rate_input or f.attitude_rate_input,
    )
    tilt = airframe.tilt_max if gain_set.tilt_max is None else gain_set.tilt_max
    return replace(airframe, fuzzy=fuzzy, fixed_gains=airframe.fixed_gains * scale,
                   tilt_max=tilt)


def _unstable(margins: list[LoopMargin]) -> list[LoopMargin]:
    return [m for m in margins if not m.stable]


def _describe(margins: list[LoopMargin], rate: float) -> str:
    return "; ".join(
        f"{m.axis} kv T / J = {m.ratio:.2f} >= 2 at {rate:g} Hz (needs >= {m.min_rate:,.0f} Hz)"
        for m in margins
    )


def select_gain_set(
    airframe: ControlledAirframe,
    control_rate: float,
    motor_time_constant: float | None,
    requested: str | None = None,
    *,
    fuzzy: bool = True,
) -> tuple[str, ControlledAirframe, list[str]]:
    """Choose the gains to fly at `control_rate` (Hz) with motors of `motor_time_constant` (s).

    `motor_time_constant` None means the airframe's own (`motors.time_constant_s`).
    Returns (name, airframe to fly, notes). `requested` names a set ("paper" for the unscaled
    tables, always valid); an unknown name raises ConfigError listing the choices. A requested
    set that is unstable at the rate is still returned, with a warning in the notes.

    Automatic choice (`requested` None), by the sampled-loop check kv T / J < 2 of
    `velocity_loop_margins` at the largest kv each table can produce (`fuzzy`: the fuzzy
    universes, else the fixed gains):
    1. the paper's tables when all six velocity loops are stable at `control_rate`;
    2. else the "actuators" set (not `auto: false`) designed for the highest rate not above
       `control_rate` (a set designed at 250 Hz keeps its margins when run faster, but loses
       them when run slower) whose loops are stable there; ties go to the set whose design
       motor lag is closest;
    3. else the paper's tables, with a warning naming each unstable axis, its kv T / J and
       the rate it needs.
    The kv T / J check does not see the motor lag: a set used with a motor lag other than its
    design value gets a note.
    """
    if not (isinstance(control_rate, Real) and math.isfinite(control_rate) and control_rate > 0):
        raise ConfigError(f"control rate must be a positive number of Hz, got {control_rate!r}")
    if motor_time_constant is None:
        motor_time_constant = airframe.motor_time_constant
    sets = load_gain_sets(airframe)
    notes: list[str] = []

    def fly_set(gs: GainSet, why: str) -> tuple[str, ControlledAirframe, list[str]]:
        af = apply_gain_set(airframe, gs)
        notes.append(f"gain set {gs.name!r} ({why}): designed for {gs.control_rate:g} Hz and "
                     f"a motor lag of {gs.motor_time_constant * 1e3:g} ms")
        bad = _unstable(velocity_loop_margins(af, control_rate, fuzzy))
        if bad:
            notes.append(f"warning: gain set {gs.name!r} is unstable at {control_rate:g} Hz: "
                         f"{_describe(bad, control_rate)}")
        if not math.isclose(motor_time_constant, gs.motor_time_constant, rel_tol=0.25,
                            abs_tol=1e-3):
            notes.append(f"note: gain set {gs.name!r} was designed for a motor lag of "
                         f"{gs.motor_time_constant * 1e3:g} ms, flown with "
                         f"{motor_time_constant * 1e3:g} ms")
        return gs.name, af, notes

    paper_bad = _unstable(velocity_loop_margins(airframe, control_rate, fuzzy))
    if requested is not None:
        if requested == PAPER:
            if paper_bad:
                notes.append(f"warning: the paper's gains are unstable at {control_rate:g} Hz: "
                             f"{_describe(paper_bad, control_rate)} (SPEC §4)")
            return PAPER, airframe, notes
        if requested not in sets:
            choices = ", ".join([PAPER, *sets])
            raise ConfigError(f"{airframe.source}: unknown gain set {requested!r} "
                              f"(choices: {choices})")
        return fly_set(sets[requested], "requested")

    if not paper_bad:
        return PAPER, airframe, notes
    candidates = [
        gs for gs in sets.values()
        if gs.layer == "actuators" and gs.auto and gs.control_rate <= control_rate * (1.0 + 1e-9)
        and not _unstable(velocity_loop_margins(apply_gain_set(airframe, gs), control_rate,
                                                fuzzy))
    ]
    if candidates:
        best = min(candidates, key=lambda gs: (control_rate - gs.control_rate,
                                               abs(gs.motor_time_constant - motor_time_constant)))
        notes.append(f"the paper's gains are unstable at {control_rate:g} Hz: "
                     f"{_describe(paper_bad, control_rate)} (SPEC §4)")
        return fly_set(best, "selected for the control rate")
    others = ", ".join(f"{gs.name} ({gs.control_rate:g} Hz)" for gs in sets.values()) or "none"
    notes.append(f"warning: flying the paper's gains, which are unstable at {control_rate:g} Hz: "
                 f"{_describe(paper_bad, control_rate)}; no gain set is designed for "
                 f"<= {control_rate:g} Hz and stable there (gain sets: {others}); raise the "
                 f"control rate to >= {max(m.min_rate for m in paper_bad):,.0f} Hz or add a "
                 f"gain set (SPEC §4)")
    return PAPER, airframe, notes
