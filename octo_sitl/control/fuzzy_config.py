"""The fuzzy schedulers' tables from the airframe YAML (paper Tables 1-5; SPEC §5): each term
[a, b, c, d] checked (order, finite, inside the universe), the input universes covered, the
keys exact, into the compiled kernels' FuzzyTables (control/fuzzy.py). Errors are one
ConfigError line naming the file and key."""

from __future__ import annotations

import math
from collections.abc import Mapping
from numbers import Real
from typing import Any

import numpy as np

from octo_sitl.control.fuzzy import (
    ATTITUDE_RATE_INPUTS,
    INPUTS,
    OUTPUTS,
    RATE_INPUT_KEY,
    SYSTEMS,
    TERMS,
    FuzzyTables,
    _trap,
)
from octo_sitl.errors import ConfigError


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _parse_term(where: str, key: str, value: Any, is_input: bool) -> np.ndarray:
    """Validate one term [a, b, c, d] at `key`; return it as float64 (4,)."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{where}: {key}: expected a list of 4 numbers [a, b, c, d], "
                          f"got {value!r}")
    if len(value) != 4:
        raise ConfigError(f"{where}: {key}: expected 4 points [a, b, c, d] (a triangle repeats "
                          f"its peak), got {len(value)}: {list(value)}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, Real):
            raise ConfigError(f"{where}: {key}: points must be numbers, got {list(value)}")
        if not math.isfinite(float(v)):
            raise ConfigError(f"{where}: {key}: points must be finite, got {list(value)}")
    p = np.array([float(v) for v in value])
    if np.any(p < 0.0):
        raise ConfigError(f"{where}: {key}: points must be >= 0 (the inputs are absolute "
                          f"values, the gains positive), got {list(value)}")
    if np.any(np.diff(p) < 0.0):
        raise ConfigError(f"{where}: {key}: points must be non-decreasing, got {list(value)}")
    if p[0] == p[3]:
        if not is_input:
            raise ConfigError(f"{where}: {key}: term has zero width (a == d), so no area for "
                              f"the centroid, got {list(value)}")
        if p[0] != 0.0:
            raise ConfigError(f"{where}: {key}: degenerate term of zero width (a == d) away "
                              f"from 0, got {list(value)}")
    return p


def _check_coverage(where: str, key: str, terms: np.ndarray, vmax: float) -> None:
    """Raise if some x in [0, vmax] has membership 0 in every term (no rule would fire there).

    The max of the memberships is linear between consecutive vertices and >= 0, so it vanishes
    somewhere iff it vanishes at a vertex or at the midpoint between two consecutive vertices.
    """
    if vmax <= 0.0:
        raise ConfigError(f"{where}: {key}: the input universe [0, max of its terms] has zero "
                          f"width")
    verts = np.union1d(np.clip(terms.ravel(), 0.0, vmax), [0.0, vmax])
    mids = 0.5 * (verts[:-1] + verts[1:])
    cand = np.empty(2 * verts.size - 1)
    cand[0::2] = verts
    cand[1::2] = mids
    zero = [max(_trap.py_func(float(x), *terms[t]) for t in range(3)) == 0.0 for x in cand]
    if not any(zero):
        return
    # Report the first maximal gap; odd candidates are midpoints, so their gap ends are open.
    i0 = zero.index(True)
    i1 = i0
    while i1 + 1 < len(cand) and zero[i1 + 1]:
        i1 += 1
    lo, lo_open = (cand[i0], False) if i0 % 2 == 0 else (cand[i0 - 1], True)
    hi, hi_open = (cand[i1], False) if i1 % 2 == 0 else (cand[i1 + 1], True)
    if lo == hi:
        at = f"at x = {_fmt(lo)}"
    else:
        at = f"on {'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
    raise ConfigError(f"{where}: {key}: the terms leave a gap in the universe [0, {_fmt(vmax)}]: "
                      f"every term is 0 {at}, so no rule would fire there")


def _mapping(where: str, key: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: {key}: expected a mapping, got {value!r}")
    return value


def _check_keys(where: str, key: str, m: Mapping[str, Any], expected: tuple[str, ...]) -> None:
    missing = [k for k in expected if k not in m]
    if missing:
        raise ConfigError(f"{where}: {key}: missing {', '.join(missing)} "
                          f"(expected {', '.join(expected)})")
    unknown = [str(k) for k in m if k not in expected]
    if unknown:
        raise ConfigError(f"{where}: {key}: unknown key(s) {', '.join(unknown)} "
                          f"(expected {', '.join(expected)})")


def parse_attitude_rate_input(where: str, key: str, value: Any) -> str:
    """The value of an `attitude_rate_input` key (`ATTITUDE_RATE_INPUTS`), else ConfigError."""
    if not isinstance(value, str) or value not in ATTITUDE_RATE_INPUTS:
        raise ConfigError(f"{where}: {key} must be one of {', '.join(ATTITUDE_RATE_INPUTS)}, "
                          f"got {value!r}")
    return value


def parse_fuzzy(section: dict, where: str) -> FuzzyTables:
    """Validate the `fuzzy` section of an airframe file and build the tables.

    `section` is the mapping under `fuzzy:` (keys `terms`, optional, must be [Z, SP, BP];
    `rules`, 3x3 term names, Table 1; `systems`, one mapping per name in `SYSTEMS`, each with
    `error`, `rate_error`, `kp`, `kv`, `ki` mapping term -> [a, b, c, d]; `attitude_rate_input`,
    optional, default the paper's "rate_error"). `where` names the file in messages. Raises
    ConfigError naming the key path on any invalid entry.
    """
    sec = _mapping(where, "fuzzy", section)
    allowed = ("terms", "rules", "systems", RATE_INPUT_KEY)
    unknown = [str(k) for k in sec if k not in allowed]
    if unknown:
        raise ConfigError(f"{where}: fuzzy: unknown key(s) {', '.join(unknown)} "
                          f"(expected {', '.join(allowed)})")

    if "terms" in sec:
        terms = sec["terms"]
        if not isinstance(terms, (list, tuple)) or [str(t) for t in terms] != list(TERMS):
            raise ConfigError(f"{where}: fuzzy.terms: must be [{', '.join(TERMS)}] (Eq. 29), "
                              f"got {terms!r}")

    # Table 1 rules.
    if "rules" not in sec:
        raise ConfigError(f"{where}: fuzzy.rules: missing (3x3 list of term names, Table 1)")
    rules_in = sec["rules"]
    if (not isinstance(rules_in, (list, tuple)) or len(rules_in) != 3
            or any(not isinstance(row, (list, tuple)) or len(row) != 3 for row in rules_in)):
        raise ConfigError(f"{where}: fuzzy.rules: expected 3 rows of 3 term names "
                          f"(error term x rate-error term, Table 1), got {rules_in!r}")
    rules = np.zeros((3, 3), dtype=np.int64)
    for i, row in enumerate(rules_in):
        for j, name in enumerate(row):
            if not isinstance(name, str) or name not in TERMS:
                raise ConfigError(f"{where}: fuzzy.rules[{i}][{j}]: unknown term {name!r} "
                                  f"(expected one of {', '.join(TERMS)})")
            rules[i, j] = TERMS.index(name)

    if "systems" not in sec:
        raise ConfigError(f"{where}: fuzzy.systems: missing (expected {', '.join(SYSTEMS)})")
    systems = _mapping(where, "fuzzy.systems", sec["systems"])
    _check_keys(where, "fuzzy.systems", systems, SYSTEMS)

    inputs = np.zeros((6, 2, 3, 4))
    outputs = np.zeros((6, 3, 3, 4))
    for s, sname in enumerate(SYSTEMS):
        skey = f"fuzzy.systems.{sname}"
        sysmap = _mapping(where, skey, systems[sname])
        _check_keys(where, skey, sysmap, INPUTS + OUTPUTS)
        for v, vname in enumerate(INPUTS + OUTPUTS):
            vkey = f"{skey}.{vname}"
            vmap = _mapping(where, vkey, sysmap[vname])
            _check_keys(where, vkey, vmap, TERMS)
            is_input = v < len(INPUTS)
            for t, tname in enumerate(TERMS):
                p = _parse_term(where, f"{vkey}.{tname}", vmap[tname], is_input)
                if is_input:
                    inputs[s, v, t] = p
                else:
                    outputs[s, v - len(INPUTS), t] = p
        for v, vname in enumerate(INPUTS):
            _check_coverage(where, f"{skey}.{vname}", inputs[s, v], float(inputs[s, v].max()))

    rate_input = parse_attitude_rate_input(where, f"fuzzy.{RATE_INPUT_KEY}",
                                           sec.get(RATE_INPUT_KEY, ATTITUDE_RATE_INPUTS[0]))
    return FuzzyTables(
        inputs=inputs,
        outputs=outputs,
        rules=rules,
        input_max=inputs.max(axis=(2, 3)),
        output_max=outputs.max(axis=(2, 3)),
        attitude_rate_input=rate_input,
    )
