"""Tests of the Mamdani gain schedulers (paper Sec. 4, Tables 1-5; SPEC §5).

Reference: scikit-fuzzy's `skfuzzy.control` (Mamdani, AND = min, clip implication, max
aggregation, centroid), built from the same YAML tables. Its universes are a uniform 1001-point grid
plus every term vertex (and vertex +-1e-9 of the range), so that its fuzzification is exact and
its remaining discretisation error (edge crossings between grid points) is ~3e-6 of the output
range, far below the 0.2 % tolerance.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from octo_sitl.control.fuzzy import (
    OUTPUTS,
    SYSTEMS,
    TERMS,
    FuzzyTables,
    schedule,
    schedule_all,
)
from octo_sitl.control.fuzzy_config import parse_fuzzy
from octo_sitl.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
AIRFRAME = ROOT / "airframe" / "octo_mini.yaml"
WHERE = "airframe/octo_mini.yaml"
TOL = 0.002  # 0.2 % of the output range

# skfuzzy 0.5 calls np.maximum(a, b, out) positionally, deprecated (but still working) in NumPy 2.4.
pytestmark = pytest.mark.filterwarnings(
    "ignore:Passing more than 2 positional arguments:DeprecationWarning"
)


def _fresh_section() -> dict[str, Any]:
    """The YAML `fuzzy` section as plain, unaliased dicts (YAML anchors share objects)."""
    with open(AIRFRAME) as f:
        return json.loads(json.dumps(yaml.safe_load(f)["fuzzy"]))


@pytest.fixture(scope="module")
def tables() -> FuzzyTables:
    return parse_fuzzy(_fresh_section(), WHERE)


# --------------------------------------------------------------------------------------------
# Reference: scikit-fuzzy
# --------------------------------------------------------------------------------------------


def _universe(terms: np.ndarray, vmax: float, n: int = 1001) -> np.ndarray:
    """Uniform grid plus every vertex and its neighbours at +-1e-9 of the range.

    The neighbours make vertical edges (shoulders inside the universe, e.g. Table 4 ki BP
    ending at 1.44 in [0, 6.41]) vertical to 1e-9 instead of one grid step.
    """
    v = terms.ravel()
    eps = 1e-9 * vmax
    pts = np.clip(np.concatenate([v - eps, v, v + eps]), 0.0, vmax)
    return np.union1d(np.linspace(0.0, vmax, n), pts)


def _skfuzzy_sim(ft: FuzzyTables, s: int) -> Any:
    """One ControlSystemSimulation for system s with the nine Table 1 rules, three outputs."""
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    def mf(u: np.ndarray, p: np.ndarray) -> np.ndarray:
        if p[1] == p[2]:
            return fuzz.trimf(u, [p[0], p[1], p[3]])
        return fuzz.trapmf(u, p)

    e = ctrl.Antecedent(_universe(ft.inputs[s, 0], ft.input_max[s, 0]), "error")
    r = ctrl.Antecedent(_universe(ft.inputs[s, 1], ft.input_max[s, 1]), "rate_error")
    outs = [
        ctrl.Consequent(_universe(ft.outputs[s, o], ft.output_max[s, o]), OUTPUTS[o],
                        defuzzify_method="centroid")
        for o in range(3)
    ]
    for var, terms in [(e, ft.inputs[s, 0]), (r, ft.inputs[s, 1])] + [
        (outs[o], ft.outputs[s, o]) for o in range(3)
    ]:
        for t, name in enumerate(TERMS):
            var[name] = mf(var.universe, terms[t])
    rules = [
        ctrl.Rule(e[TERMS[i]] & r[TERMS[j]], [o[TERMS[ft.rules[i, j]]] for o in outs],
                  and_func=np.fmin)
        for i in range(3)
        for j in range(3)
    ]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), clip_to_bounds=True,
                                        cache=False)


def _test_inputs(ft: FuzzyTables, s: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """|error|, |rate error| samples: uniform up to 1.3 x max, vertex values, and their grid."""
    emax, rmax = ft.input_max[s]
    ev = np.union1d(ft.inputs[s, 0].ravel(), [0.0, emax])
    rv = np.union1d(ft.inputs[s, 1].ravel(), [0.0, rmax])
    n, m = 300, 100  # skfuzzy's simulation costs ~10 ms a point: the vertices carry the rest
    e = [rng.uniform(0.0, 1.3 * emax, n), rng.choice(ev, m), rng.uniform(0.0, emax, m)]
    r = [rng.uniform(0.0, 1.3 * rmax, n), rng.uniform(0.0, rmax, m), rng.choice(rv, m)]
    ge, gr = np.meshgrid(ev, rv)
    e.append(ge.ravel())
    r.append(gr.ravel())
    e.append(np.array([1e6 * emax, 2.0 * emax]))
    r.append(np.array([2.0 * rmax, 1e6 * rmax]))
    return np.concatenate(e), np.concatenate(r)


@pytest.mark.parametrize("system", SYSTEMS)
def test_matches_skfuzzy(tables: FuzzyTables, system: str) -> None:
    s = SYSTEMS.index(system)
    rng = np.random.default_rng(1234 + s)
    e, r = _test_inputs(tables, s, rng)
    assert e.size >= 500

    sim = _skfuzzy_sim(tables, s)
    sim.input["error"] = e
    sim.input["rate_error"] = r
    sim.compute()
    ref = np.stack([np.asarray(sim.output[o], dtype=float) for o in OUTPUTS], axis=1)

    # Random signs: the scheduler takes |error|.
    sign_e = rng.choice([-1.0, 1.0], e.size)
    sign_r = rng.choice([-1.0, 1.0], r.size)
    ours = np.array([tables.evaluate(system, se * a, sr * b)
                     for a, b, se, sr in zip(e, r, sign_e, sign_r, strict=True)])

    err = np.abs(ours - ref) / tables.output_max[s]
    worst = err.max(axis=0)
    assert np.all(worst <= TOL), f"{system}: max |ours - skfuzzy| / range = {worst}"

    # The scalar (non-array) skfuzzy path on a few inputs, too.
    sim1 = _skfuzzy_sim(tables, s)
    for k in rng.choice(e.size, 20, replace=False):
        sim1.input["error"] = float(e[k])
        sim1.input["rate_error"] = float(r[k])
        sim1.compute()
        ref1 = np.array([sim1.output[o] for o in OUTPUTS])
        assert np.all(np.abs(ours[k] - ref1) <= TOL * tables.output_max[s])


# --------------------------------------------------------------------------------------------
# Hand-checked cases
# --------------------------------------------------------------------------------------------


def _trapezoid_centroid(p: np.ndarray) -> float:
    """Centroid of the whole trapezoid [a, b, c, d]: rising triangle + rectangle + falling one."""
    a, b, c, d = (float(v) for v in p)
    parts = [((b - a) / 2.0, a + 2.0 * (b - a) / 3.0),
             (c - b, (b + c) / 2.0),
             ((d - c) / 2.0, c + (d - c) / 3.0)]
    area = sum(w for w, _ in parts)
    return sum(w * x for w, x in parts) / area


def _pieces_centroid(pieces: list[tuple[float, float, float, float]]) -> float:
    """Centroid of a membership given as linear pieces (x0, x1, mu(x0), mu(x1))."""
    area = sum((x1 - x0) * (m0 + m1) / 2.0 for x0, x1, m0, m1 in pieces)
    moment = sum((x1 - x0) / 6.0 * (m0 * (2 * x0 + x1) + m1 * (x0 + 2 * x1))
                 for x0, x1, m0, m1 in pieces)
    return moment / area


def test_roll_zero_inputs_by_hand(tables: FuzzyTables) -> None:
    # (0, 0): only (Z, Z) -> Z fires, at 1. kp Z = [0, 0, 64.8, 129.6]: a rectangle of area 64.8
    # (centroid 32.4) and a triangle of area 32.4 (centroid 64.8 + 64.8 / 3 = 86.4).
    kp, kv, ki = tables.evaluate("roll", 0.0, 0.0)
    assert kp == pytest.approx((64.8 * 32.4 + 32.4 * 86.4) / (64.8 + 32.4), rel=1e-12)
    assert kp == pytest.approx(50.4, rel=1e-12)
    assert kv == pytest.approx(5.04, rel=1e-12)
    # ki Z = [0, 0, 0.45, 1.3]: rectangle 0.45 (centroid 0.225), triangle 0.425 (0.45 + 0.85/3).
    ki_hand = (0.45 * 0.225 + 0.425 * (0.45 + 0.85 / 3.0)) / (0.45 + 0.425)
    assert ki == pytest.approx(ki_hand, rel=1e-12)


@pytest.mark.parametrize("system", SYSTEMS)
def test_zero_and_max_give_z_and_bp_centroids(tables: FuzzyTables, system: str) -> None:
    s = SYSTEMS.index(system)
    z = tables.evaluate(system, 0.0, 0.0)
    emax, rmax = tables.input_max[s]
    bp = tables.evaluate(system, emax, rmax)
    beyond = tables.evaluate(system, -10.0 * emax, 10.0 * rmax)
    for o in range(3):
        assert z[o] == pytest.approx(_trapezoid_centroid(tables.outputs[s, o, 0]), rel=1e-12)
        assert bp[o] == pytest.approx(_trapezoid_centroid(tables.outputs[s, o, 2]), rel=1e-12)
        assert beyond[o] == bp[o]


def test_z_kp_bp_falling_edge(tables: FuzzyTables) -> None:
    # Table 5 kp BP [720, 960, 1200, 2400]: triangle 120 @ 880, rectangle 240 @ 1080,
    # triangle 600 @ 1600 -> 1324800 / 960 = 1380.
    kp, _, _ = tables.evaluate("z", 5.0, 10.0)
    assert kp == pytest.approx(1380.0, rel=1e-12)


def _synthetic(error: list, rate: list, out: list) -> dict[str, Any]:
    sec = _fresh_section()
    for name in SYSTEMS:
        sec["systems"][name] = {
            "error": dict(zip(TERMS, error, strict=True)),
            "rate_error": dict(zip(TERMS, rate, strict=True)),
            "kp": dict(zip(TERMS, out, strict=True)),
            "kv": dict(zip(TERMS, out, strict=True)),
            "ki": dict(zip(TERMS, out, strict=True)),
        }
    return sec


UNIT = [[0, 0, 1, 2], [1, 2, 2, 3], [2, 3, 4, 4]]


def test_two_clipped_terms_by_hand() -> None:
    # Error 0.5 -> Z = 1; rate 2.3 -> SP = 0.7, BP = 0.3. Rules (Z, SP) -> Z at 0.7 and
    # (Z, BP) -> SP at 0.3. Output Z = [0 0 1 2] clipped at 0.7, SP = [1 2 2 3] at 0.3:
    # 0.7 on [0, 1.3]; Z's edge 2 - x down to 0.3 at 1.7 (SP's edge x - 1 is below it there);
    # 0.3 on [1.7, 2.7]; SP's edge 3 - x down to 0 at 3.
    ft = parse_fuzzy(_synthetic(UNIT, UNIT, UNIT), "synthetic")
    pieces = [(0.0, 1.3, 0.7, 0.7), (1.3, 1.7, 0.7, 0.3), (1.7, 2.7, 0.3, 0.3),
              (2.7, 3.0, 0.3, 0.0)]
    area = 0.7 * 1.3 + 0.5 * 0.4 + 0.3 * 1.0 + 0.045
    assert area == pytest.approx(1.455)
    kp, kv, ki = ft.evaluate("x", 0.5, 2.3)
    assert kp == pytest.approx(_pieces_centroid(pieces), rel=1e-12)
    assert kv == kp and ki == kp


def test_crossing_of_sloped_edges_by_hand() -> None:
    # Output SP = [1, 2.5, 2.5, 3] so that the edges cross below the clip levels:
    # Z's edge 2 - x meets SP's edge (x - 1) / 1.5 at x = 1.6, mu = 0.4.
    # Error 0.5 -> Z = 1; rate 2.5 -> SP = BP = 0.5: Z clipped at 0.5, SP clipped at 0.5.
    out = [[0, 0, 1, 2], [1, 2.5, 2.5, 3], [2, 3, 4, 4]]
    ft = parse_fuzzy(_synthetic(UNIT, UNIT, out), "synthetic")
    pieces = [(0.0, 1.5, 0.5, 0.5), (1.5, 1.6, 0.5, 0.4), (1.6, 1.75, 0.4, 0.5),
              (1.75, 2.75, 0.5, 0.5), (2.75, 3.0, 0.5, 0.0)]
    kp, _, _ = ft.evaluate("yaw", 0.5, 2.5)
    assert kp == pytest.approx(_pieces_centroid(pieces), rel=1e-12)


def _dense_centroid(ft: FuzzyTables, s: int, e: float, r: float, n: int = 200_001) -> np.ndarray:
    """Brute-force Mamdani on a very fine grid (trapezoid rule), independent of the kernels."""

    def mu(x: np.ndarray, p: np.ndarray) -> np.ndarray:
        a, b, c, d = p
        y = np.zeros_like(x, dtype=float)
        if b > a:
            m = (x > a) & (x < b)
            y[m] = (x[m] - a) / (b - a)
        if d > c:
            m = (x > c) & (x < d)
            y[m] = (d - x[m]) / (d - c)
        y[(x >= b) & (x <= c)] = 1.0
        return y

    e = min(abs(e), ft.input_max[s, 0])
    r = min(abs(r), ft.input_max[s, 1])
    me = [float(mu(np.array([e]), ft.inputs[s, 0, t])[0]) for t in range(3)]
    mr = [float(mu(np.array([r]), ft.inputs[s, 1, t])[0]) for t in range(3)]
    w = np.zeros(3)
    for i in range(3):
        for j in range(3):
            w[ft.rules[i, j]] = max(w[ft.rules[i, j]], min(me[i], mr[j]))
    res = np.empty(3)
    for o in range(3):
        x = np.linspace(0.0, ft.output_max[s, o], n)
        agg = np.max([np.minimum(w[k], mu(x, ft.outputs[s, o, k])) for k in range(3)], axis=0)
        res[o] = np.trapezoid(x * agg, x) / np.trapezoid(agg, x)
    return res


def test_vertical_edges_and_odd_shapes_against_dense_integration() -> None:
    # Interior shoulders (vertical edges inside the universe), a trapezoidal SP, and an output
    # SP above BP (like Table 4 ki): the exact centroid must match a 2e5-point integration
    # (whose own error is ~1e-6 of the range).
    err = [[0, 0, 1, 1.5], [1, 1, 2, 3], [2.5, 2.5, 4, 4]]
    rate = [[0, 0, 0.2, 0.3], [0.25, 0.4, 0.5, 0.6], [0.5, 0.7, 1, 1]]
    out = [[0, 0, 3, 3], [5, 6, 8, 8.5], [2, 4, 4, 6]]
    ft = parse_fuzzy(_synthetic(err, rate, out), "synthetic")
    rng = np.random.default_rng(7)
    for e, r in list(zip(rng.uniform(0, 4.2, 25), rng.uniform(0, 1.1, 25), strict=True)) + [
        (1.0, 0.25), (2.5, 0.5), (1.25, 0.55), (3.0, 0.275)
    ]:
        ours = np.array(ft.evaluate("z", e, r))
        dense = _dense_centroid(ft, 2, e, r)
        assert np.all(np.abs(ours - dense) <= 1e-5 * ft.output_max[2]), (e, r, ours, dense)


# --------------------------------------------------------------------------------------------
# NaN, kernels, tables
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("system", SYSTEMS)
def test_nan_and_inf_inputs_are_finite(tables: FuzzyTables, system: str) -> None:
    s = SYSTEMS.index(system)
    emax, rmax = tables.input_max[s]
    for e, r in [(math.nan, 0.0), (0.0, math.nan), (math.nan, math.nan), (math.inf, -math.inf)]:
        g = tables.evaluate(system, e, r)
        assert all(math.isfinite(v) for v in g)
        # NaN is treated as the universe max (BP side).
        e2 = emax if not math.isfinite(e) else e
        r2 = rmax if not math.isfinite(r) else r
        assert g == tables.evaluate(system, e2, r2)


def test_kernels_match_evaluate(tables: FuzzyTables) -> None:
    rng = np.random.default_rng(99)
    gains = np.empty((6, 3))
    out = np.empty(3)
    for _ in range(200):
        e = rng.uniform(-1.2, 1.2, 6) * tables.input_max[:, 0]
        r = rng.uniform(-1.2, 1.2, 6) * tables.input_max[:, 1]
        e[rng.random(6) < 0.05] = np.nan
        schedule_all(tables.inputs, tables.outputs, tables.rules, tables.input_max,
                     np.abs(e), np.abs(r), gains)
        assert np.all(np.isfinite(gains))
        np.testing.assert_array_equal(gains, tables.evaluate_all(e, r))
        for s, name in enumerate(SYSTEMS):
            schedule(tables.inputs[s], tables.outputs[s], tables.rules, tables.input_max[s],
                     abs(e[s]), abs(r[s]), out)
            np.testing.assert_array_equal(out, gains[s])
            assert tuple(gains[s]) == tables.evaluate(name, e[s], r[s])
            assert tuple(gains[s]) == tables.evaluate(s, e[s], r[s])


def test_callable_from_jitted_code(tables: FuzzyTables) -> None:
    # The controller calls the kernels from its own numba loop.
    import numba

    @numba.njit
    def loop(inputs, outputs, rules, input_max, errors, rates, gains):  # type: ignore[no-untyped-def]
        for k in range(errors.shape[0]):
            schedule_all(inputs, outputs, rules, input_max, errors[k], rates[k], gains[k])

    rng = np.random.default_rng(5)
    errors = np.abs(rng.normal(0.0, 1.0, (50, 6))) * tables.input_max[:, 0]
    rates = np.abs(rng.normal(0.0, 1.0, (50, 6))) * tables.input_max[:, 1]
    gains = np.empty((50, 6, 3))
    loop(tables.inputs, tables.outputs, tables.rules, tables.input_max, errors, rates, gains)
    for k in range(50):
        np.testing.assert_array_equal(gains[k], tables.evaluate_all(errors[k], rates[k]))


def test_tables_layout(tables: FuzzyTables) -> None:
    assert SYSTEMS == ("x", "y", "z", "roll", "pitch", "yaw")
    assert tables.inputs.shape == (6, 2, 3, 4) and tables.inputs.dtype == np.float64
    assert tables.outputs.shape == (6, 3, 3, 4) and tables.outputs.dtype == np.float64
    assert tables.rules.dtype == np.int64
    # Table 1.
    np.testing.assert_array_equal(tables.rules, [[0, 0, 1], [0, 1, 2], [1, 2, 2]])
    # Table 2 run-together numbers as read in SPEC §5; Table 5 kp BP as printed.
    np.testing.assert_array_equal(tables.inputs[3, 0, 2], [0.17, 0.22, 0.3142, 0.3142])
    np.testing.assert_array_equal(tables.outputs[2, 0, 2], [720, 960, 1200, 2400])
    np.testing.assert_array_equal(tables.input_max[5], [3.142, 0.314])
    np.testing.assert_array_equal(tables.output_max[2], [2400, 480, 0.6])
    np.testing.assert_array_equal(tables.output_max[0], [28.8, 8.64, 6.41])
    np.testing.assert_array_equal(tables.inputs[0], tables.inputs[1])
    np.testing.assert_array_equal(tables.outputs[3], tables.outputs[4])
    with pytest.raises(ValueError):
        tables.inputs[0, 0, 0, 0] = 1.0  # read-only
    with pytest.raises(KeyError):
        tables.evaluate("rol", 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _set(path: str, value: Any) -> Any:
    """A mutation setting fuzzy.<path> (dot-separated; rules use integer indices)."""

    def mutate(sec: dict[str, Any]) -> None:
        keys = path.split(".")
        node: Any = sec
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value

    return mutate


def _del(path: str) -> Any:
    def mutate(sec: dict[str, Any]) -> None:
        keys = path.split(".")
        node: Any = sec
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]

    return mutate


BAD_CASES = [
    (_del("systems.yaw"), ["fuzzy.systems", "missing yaw"]),
    (_set("systems.rol", {}), ["fuzzy.systems", "unknown", "rol"]),
    (_del("systems.y.kv"), ["fuzzy.systems.y:", "missing kv"]),
    (_del("systems.pitch.error.SP"), ["fuzzy.systems.pitch.error:", "missing SP"]),
    (_set("systems.roll.kp.SP", [97.2, 162, 226.8]), ["fuzzy.systems.roll.kp.SP", "4 points"]),
    (_set("systems.z.ki.BP", [0.38, "x", 0.6, 0.6]), ["fuzzy.systems.z.ki.BP", "numbers"]),
    (_set("systems.z.ki.BP", [0.38, True, 0.6, 0.6]), ["fuzzy.systems.z.ki.BP", "numbers"]),
    (_set("systems.z.ki.BP", 0.5), ["fuzzy.systems.z.ki.BP", "list of 4"]),
    (_set("systems.yaw.kv.Z", [0, 0, math.inf, 49.5]), ["fuzzy.systems.yaw.kv.Z", "finite"]),
    (_set("systems.yaw.kv.Z", [0, 0, math.nan, 49.5]), ["fuzzy.systems.yaw.kv.Z", "finite"]),
    (_set("systems.x.error.Z", [-1, 0, 0.75, 1.2]), ["fuzzy.systems.x.error.Z", ">= 0"]),
    (_set("systems.roll.kp.SP", [3, 2, 2, 4]),
     ["fuzzy.systems.roll.kp.SP: points must be non-decreasing, got [3, 2, 2, 4]"]),
    (_set("rules.1.2", "XX"), ["fuzzy.rules[1][2]", "unknown term 'XX'"]),
    (_set("rules", [["Z", "Z", "SP"], ["Z", "SP", "BP"]]), ["fuzzy.rules", "3 rows of 3"]),
    (_set("rules.0", ["Z", "Z"]), ["fuzzy.rules", "3 rows of 3"]),
    (_del("rules"), ["fuzzy.rules", "missing"]),
    (_set("terms", ["Z", "P", "BP"]), ["fuzzy.terms"]),
    (_set("systems.roll.kv.SP", [16, 16, 16, 16]), ["fuzzy.systems.roll.kv.SP", "zero width"]),
    (_set("systems.roll.error.SP", [0.15, 0.15, 0.15, 0.15]),
     ["fuzzy.systems.roll.error.SP", "zero width"]),
    # Gaps: between Z (ends 0.14) and SP (starts 0.15); at a single point; at the universe max.
    (_set("systems.roll.error.SP", [0.15, 0.16, 0.16, 0.2]),
     ["fuzzy.systems.roll.error:", "gap", "on [0.14, 0.15]"]),
    (_set("systems.z.rate_error.SP", [4, 5, 5, 7.5]),
     ["fuzzy.systems.z.rate_error:", "gap", "x = 4"]),
    (_set("systems.yaw.rate_error.BP", [0.19, 0.24, 0.3, 0.314]),
     ["fuzzy.systems.yaw.rate_error:", "gap", "x = 0.314"]),
    (_set("systems.x.kp", [1, 2]), ["fuzzy.systems.x.kp", "mapping"]),
    (_set("extra", 1), ["fuzzy:", "unknown", "extra"]),
]


@pytest.mark.parametrize("mutate,needles", BAD_CASES)
def test_bad_tables_raise_config_error(mutate: Any, needles: list[str]) -> None:
    sec = _fresh_section()
    mutate(sec)
    with pytest.raises(ConfigError) as info:
        parse_fuzzy(sec, WHERE)
    msg = str(info.value)
    assert msg.startswith(f"{WHERE}: ")
    for needle in needles:
        assert needle in msg, msg


def test_not_a_mapping() -> None:
    with pytest.raises(ConfigError, match="fuzzy: expected a mapping"):
        parse_fuzzy([1, 2], WHERE)  # type: ignore[arg-type]


def test_printed_oddities_are_accepted(tables: FuzzyTables) -> None:
    # Table 4 ki SP above BP and Table 5 kp BP [720 960 1200 2400] are valid data (SPEC §5).
    assert tables.outputs[0, 2, 1, 0] > tables.outputs[0, 2, 2, 3]
    assert tables.outputs[2, 0, 2, 3] == 2400.0


# --------------------------------------------------------------------------------------------
# The default flight schedules on the paper's inputs
# --------------------------------------------------------------------------------------------


def test_default_fly_logs_the_skfuzzy_gains_of_the_paper_inputs(paper_flight) -> None:
    """The default `octo-sitl fly` (paper's tables, 10 kHz): its logged roll and pitch kp, kv,
    ki equal an independent scikit-fuzzy evaluation of SPEC §5 (tools/skfuzzy_gains.py: the
    YAML read with PyYAML, `skfuzzy.control` Mamdani, universe grid 2001 + vertices, about
    2e-7 of range off the exact centroid) at the logged |phi~| = |phi_ref - phi| and |p~| =
    |p| (Omega_d = 0), within 1e-6 of each gain's range. Checked on every 40th row and the
    rows of the largest errors and rates. With the filtered rate reference of px4_250hz the
    same check was off by 0.34 of the range."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("skfuzzy_gains",
                                                  ROOT / "tools" / "skfuzzy_gains.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    log = paper_flight.log
    n = len(log["t"])
    assert n == 30_000
    big = [np.argsort(np.abs(np.asarray(log[c])))[-20:] for c in ("p", "q")]
    big += [np.argsort(np.abs(np.asarray(log[f"{a}_ref"]) - np.asarray(log[a])))[-20:]
            for a in ("phi", "theta")]
    rows = np.union1d(np.arange(0, n, 40), np.concatenate(big))
    with open(AIRFRAME) as f:
        doc = yaml.safe_load(f)["fuzzy"]
    worst = tool.check_log(log, doc, rows)
    assert set(worst) == {f"{g}_{a}" for g in OUTPUTS for a in ("phi", "theta")}
    assert max(worst.values()) <= 1e-6, worst
    # the flight does move the attitude gains (the check is not on constants)
    kp = np.asarray(log["kp_phi"])
    assert kp.max() - kp.min() > 0.2 * tables_max(doc, "roll", "kp")


def tables_max(doc: dict, system: str, gain: str) -> float:
    return max(max(v) for v in doc["systems"][system][gain].values())
