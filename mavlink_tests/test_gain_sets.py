"""Gain sets for real loop rates (docs/gain_sets.md): the 250 Hz set flies the paper's scenario,
also with one and two extra control steps of transport delay and gyro noise (issue 7 item 5),
the paper's tables do not, and the YAML section is validated."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from octo_sitl.control.fuzzy import SYSTEMS
from octo_sitl.control.gain_sets import (
    PAPER,
    GainSet,
    apply_gain_set,
    load_gain_sets,
    select_gain_set,
)
from octo_sitl.control.stability import velocity_loop_margins
from octo_sitl.errors import ConfigError
from octo_sitl.physics.sensors import SensorConfig
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.loop import FlightConfig, FlightResult, fly
from octo_sitl.vehicle.airframe import Airframe

SET = "px4_250hz"
RATE = 250.0  # Hz
LAG = 0.02  # s


def _config(**kw) -> FlightConfig:
    """250 Hz control, physics at 1 kHz, log and scheduling at the control rate, 20 ms lag."""
    return FlightConfig(control_rate=RATE, physics_rate=1000.0, log_rate=RATE,
                        schedule_rate=RATE, motor_time_constant=LAG, **kw)


def _rmse(result: FlightResult, axis: str) -> float:
    err = result.log[axis] - result.log[f"{axis}_ref"]
    return math.sqrt(float(np.mean(err**2)))


@pytest.fixture(scope="module")
def gain_set_flight(airframe: Airframe) -> FlightResult:
    name, flown, _ = select_gain_set(airframe, RATE, LAG, None)
    assert name == SET
    return fly(flown, load_scenario(), _config())


def _with_sets(airframe: Airframe, sets) -> Airframe:
    doc = dict(airframe.document)
    doc["gain_sets"] = sets
    return replace(airframe, document=doc)


def _set_doc(**scale_overrides) -> dict:
    scale = {s: {"kp": 1.0, "kv": 1.0, "ki": 1.0} for s in SYSTEMS}
    scale.update(scale_overrides)
    return {"description": "t", "control_rate_hz": 250, "motor_time_constant_s": 0.02,
            "scale": scale}


# --------------------------------------------------------------------------------------------
# Flights
# --------------------------------------------------------------------------------------------


def _assert_tracks(r: FlightResult) -> None:
    """Issue 7 item 5: no crash, truth RMSE <= 2 cm per axis, rotors at a limit < 1 %."""
    assert r.crash_time is None and r.flip_time is None
    assert r.log["t"][-1] == pytest.approx(30.0 - 1.0 / RATE)
    for axis in "xyz":
        assert _rmse(r, axis) <= 0.02, axis
    assert r.saturated_fraction < 0.01


def test_gain_set_flies_the_paper_scenario_at_250_hz(gain_set_flight):
    r = gain_set_flight
    _assert_tracks(r)
    # The 4 N m disturbance really was in the commanded roll torque at 9 s.
    i = int(round(9.0 * RATE))
    assert r.log["dist_phi_cmd"][i] == pytest.approx(4.0, rel=1e-9)
    near = np.abs(r.log["t"] - 9.0) <= 3.0
    assert np.max(np.abs(r.log["y"] - r.log["y_ref"])[near]) < 0.05


def test_paper_gains_at_250_hz_are_far_worse(airframe, gain_set_flight):
    name, flown, notes = select_gain_set(airframe, RATE, LAG, PAPER)
    assert name == PAPER and flown is airframe
    assert any("unstable" in n and "yaw" in n for n in notes)
    r = fly(airframe, load_scenario(), _config())
    failed = r.crash_time is not None or r.flip_time is not None
    worst = max(_rmse(r, a) for a in "xyz")
    assert failed or (r.saturated_fraction > 0.3 and worst > 0.2)
    assert r.saturated_fraction > 30 * max(gain_set_flight.saturated_fraction, 0.01)


# --------------------------------------------------------------------------------------------
# Transport delay and gyro noise (docs/gain_sets.md, "Delay robustness"; tools/gain_margin.py
# prints the full table)
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def set_airframe(airframe: Airframe) -> Airframe:
    return select_gain_set(airframe, RATE, LAG, SET)[1]


@pytest.mark.parametrize("delay", [1, 2])
def test_extra_steps_of_delay_keep_the_figures(set_airframe, delay):
    """One and two extra 4 ms steps between the state and the rotors (a real-time stack or a
    real link). Before the structural fixes (integral term ki e, scheduler rate input against
    the setpoint's rate and low-passed), one step saturated the rotors ~60 % of the time."""
    r = fly(set_airframe, load_scenario(), _config(extra_delay_steps=delay))
    _assert_tracks(r)
    # The attitude schedulers stay near their Z level: no manoeuvre or ringing read as BP.
    kv_z = set_airframe.fuzzy.evaluate("roll", 0.0, 0.0)[1]
    assert np.max(r.log["kv_phi"]) < 1.5 * kv_z


@pytest.mark.parametrize("seed", [1, 2])
def test_two_steps_of_delay_with_gyro_noise(airframe, set_airframe, seed):
    """Two extra steps with white gyro noise at the plant's default density on p, q, r."""
    density = SensorConfig.from_airframe(airframe).gyro_noise_density
    r = fly(set_airframe, load_scenario(),
            _config(extra_delay_steps=2, gyro_noise_density=density, noise_seed=seed))
    _assert_tracks(r)


@pytest.mark.parametrize(("mass", "inertia"), [(1.0, 1.0), (1.1, 0.8), (0.9, 1.2)])
def test_the_tuned_250hz_set_flies_the_design_point_within_1_cm_at_the_spread(
        airframe, mass, inertia):
    """tuned_250hz (airframe/octo_mini.yaml, found by tools/tune_250hz.py from the paper's
    sets): 250 Hz, 20 ms lag, two extra 4 ms steps, at the nominal vehicle and two corners of
    the mass x inertia spread it was tuned over: every axis within 1 cm RMSE, under 1 %
    saturated, no rotor named (the healthy vehicle's transients are not read as a failure).
    It is never chosen automatically (auto: false)."""
    assert select_gain_set(airframe, RATE, LAG, None)[0] == SET
    name, flown, _ = select_gain_set(airframe, RATE, LAG, "tuned_250hz")
    plant = replace(flown, mass=flown.mass * mass, inertia=flown.inertia * inertia)
    r = fly(flown, load_scenario(), _config(extra_delay_steps=2), plant_airframe=plant)
    assert r.crash_time is None and r.flip_time is None
    for axis in ("x", "y", "z"):
        assert _rmse(r, axis) < 0.01, axis
    assert r.saturated_fraction < 0.01
    assert r.detections == ()


# --------------------------------------------------------------------------------------------
# Selection
# --------------------------------------------------------------------------------------------


def test_select_picks_the_set_at_250_hz_and_keeps_the_paper_at_10_khz(airframe):
    name, flown, notes = select_gain_set(airframe, 250.0, 0.02, None)
    assert name == SET and flown is not airframe
    assert all(m.stable for m in velocity_loop_margins(flown, 250.0, fuzzy=True))
    assert any("paper's gains are unstable" in n for n in notes)
    assert not any(n.startswith("warning") for n in notes)
    name, flown, notes = select_gain_set(airframe, 10_000.0, 0.0, None)
    assert name == PAPER and flown is airframe and notes == []
    # Faster than designed keeps the set (its margins only grow).
    assert select_gain_set(airframe, 1000.0, 0.02, None)[0] == SET


def test_a_set_with_auto_false_is_flown_by_name_only(airframe):
    """Two sets for the same rate and lag: the automatic choice takes the first (ties keep
    the file's order) unless that one says auto: false; by name it flies either way."""
    shipped = dict(airframe.document["gain_sets"])
    twin = {**shipped[SET], "description": "a tuned twin"}
    first = _with_sets(airframe, {"twin": twin, **shipped})
    assert select_gain_set(first, 250.0, 0.02, None)[0] == "twin"
    by_name = _with_sets(airframe, {"twin": {**twin, "auto": False}, **shipped})
    assert select_gain_set(by_name, 250.0, 0.02, None)[0] == SET
    name, flown, notes = select_gain_set(by_name, 250.0, 0.02, "twin")
    assert name == "twin" and "requested" in notes[0]
    assert not load_gain_sets(by_name)["twin"].auto and load_gain_sets(by_name)[SET].auto


def test_select_below_every_set_warns_with_the_axis_and_rate(airframe):
    name, flown, notes = select_gain_set(airframe, 100.0, 0.02, None)
    assert name == PAPER and flown is airframe
    text = " ".join(notes)
    assert text.startswith("warning") and "yaw kv T / J" in text and "8,544 Hz" in text


def test_select_requested(airframe):
    name, flown, notes = select_gain_set(airframe, 10_000.0, 0.0, SET)
    assert name == SET
    assert any("motor lag" in n for n in notes)  # designed for 20 ms, flown with ideal motors
    with pytest.raises(ConfigError, match=r"unknown gain set .nope. \(choices: paper, px4_250hz, "
                                          r"tuned_250hz, px4_attitude, paper10k_tuned\)"):
        select_gain_set(airframe, 250.0, 0.02, "nope")
    # A requested set flown below its stability limit is returned with a warning.
    name, _, notes = select_gain_set(airframe, 50.0, 0.02, SET)
    assert name == SET and any(n.startswith("warning") and "roll" in n for n in notes)


# --------------------------------------------------------------------------------------------
# apply_gain_set
# --------------------------------------------------------------------------------------------


def test_apply_scales_outputs_not_inputs(airframe):
    gs = load_gain_sets(airframe)[SET]
    flown = apply_gain_set(airframe, gs)
    f0, f1 = airframe.fuzzy, flown.fuzzy
    np.testing.assert_array_equal(f1.inputs, f0.inputs)
    np.testing.assert_array_equal(f1.input_max, f0.input_max)
    np.testing.assert_array_equal(f1.rules, f0.rules)
    np.testing.assert_allclose(f1.outputs, f0.outputs * gs.scale[:, :, None, None], rtol=1e-15)
    np.testing.assert_allclose(f1.output_max, f0.output_max * gs.scale, rtol=1e-15)
    np.testing.assert_allclose(flown.fixed_gains, airframe.fixed_gains * gs.scale, rtol=1e-15)
    assert flown.mass == airframe.mass and flown.tilt_max == airframe.tilt_max
    # The centroid scales with its universe: every scheduled gain scales by exactly the factor.
    for s, system in enumerate(SYSTEMS):
        for e, de in ((0.0, 0.0), (0.12, 0.1), (10.0, 10.0)):
            np.testing.assert_allclose(f1.evaluate(system, e, de),
                                       np.array(f0.evaluate(system, e, de)) * gs.scale[s],
                                       rtol=1e-12)
    # The airframe it came from is untouched.
    assert f0.outputs[3, 0, 2, 3] == 324.0


def test_apply_replaces_the_set_terms_before_the_scale(airframe):
    """A set's `terms` (octo-sitl tune writes them) replace those output terms of the
    airframe, then the scale applies; the other terms and the airframe are unchanged."""
    doc = {**_set_doc(x={"kp": 1.0, "kv": 2.0, "ki": 1.0}),
           "terms": {"x": {"kv": {"SP": [2.0, 4.0, 4.0, 6.0]}}}}
    gs = load_gain_sets(_with_sets(airframe, {"a": doc}))["a"]
    f0, f1 = airframe.fuzzy, apply_gain_set(airframe, gs).fuzzy
    x = SYSTEMS.index("x")
    np.testing.assert_allclose(f1.outputs[x, 1, 1], [4.0, 8.0, 8.0, 12.0])
    np.testing.assert_allclose(f1.outputs[x, 1, 0], f0.outputs[x, 1, 0] * 2.0)
    np.testing.assert_allclose(f1.outputs[x, 1, 2], f0.outputs[x, 1, 2] * 2.0)
    np.testing.assert_allclose(f1.outputs[x + 1], f0.outputs[x + 1])
    assert f1.output_max[x, 1] == pytest.approx(f0.outputs[x, 1].max() * 2.0)
    assert f0.outputs[x, 1, 1, 1] == 3.6  # the airframe's SP peak, untouched


def test_apply_uses_the_set_tilt_limit(airframe):
    gs = GainSet("t", "", 250.0, 0.02, np.ones((6, 3)), tilt_max=math.radians(30.0))
    assert apply_gain_set(airframe, gs).tilt_max == pytest.approx(math.radians(30.0))


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def test_shipped_set(airframe):
    sets = load_gain_sets(airframe)
    # issue 16's tuned sets (250 Hz, 10 kHz) are flown by name only (auto: false)
    assert list(sets) == [SET, "tuned_250hz", "px4_attitude", "paper10k_tuned"]
    assert [n for n, g in sets.items() if not g.auto] == ["tuned_250hz", "paper10k_tuned"]
    assert sets[SET].layer == "actuators" and sets["px4_attitude"].layer == "attitude"
    gs = sets[SET]
    assert gs.control_rate == 250.0 and gs.motor_time_constant == 0.02 and gs.description
    assert gs.scale.shape == (6, 3) and np.all(gs.scale > 0)
    assert load_gain_sets(replace(airframe, document={})) == {}


def test_the_scheduler_input_is_the_gain_sets(airframe):
    """The paper's tables read the paper's inputs (SPEC §5); px4_250hz and px4_attitude
    declare the filtered rate error against the setpoint's rate; a set without the key keeps
    the tables'."""
    sets = load_gain_sets(airframe)
    assert airframe.fuzzy.attitude_rate_input == "rate_error"
    for name in (SET, "px4_attitude"):
        assert sets[name].attitude_rate_input == "filtered_setpoint_rate"
        flown = select_gain_set(airframe, RATE, LAG, name)[1]
        assert flown.fuzzy.attitude_rate_input == "filtered_setpoint_rate"
    plain = load_gain_sets(_with_sets(airframe, {"a": _set_doc()}))["a"]
    assert plain.attitude_rate_input is None
    assert apply_gain_set(airframe, plain).fuzzy.attitude_rate_input == "rate_error"
    assert select_gain_set(airframe, 10_000.0, 0.0, None)[0] == PAPER


@pytest.mark.parametrize(
    ("sets", "key"),
    [
        ({"a": _set_doc(rol={"kp": 1.0, "kv": 1.0, "ki": 1.0})}, "gain_sets.a.scale: unknown "
                                                                 "system(s) rol"),
        ({"a": _set_doc(roll={"kp": 0.0, "kv": 1.0, "ki": 1.0})}, "gain_sets.a.scale.roll.kp "
                                                                  "must be > 0"),
        ({"a": _set_doc(yaw={"kp": 1.0, "kv": -2.0, "ki": 1.0})}, "gain_sets.a.scale.yaw.kv"),
        ({"a": _set_doc(z={"kp": 1.0, "kv": 1.0, "ki": math.nan})}, "gain_sets.a.scale.z.ki "
                                                                    "must be a finite number"),
        ({"a": _set_doc(x={"kp": math.inf, "kv": 1.0, "ki": 1.0})}, "gain_sets.a.scale.x.kp"),
        ({"a": _set_doc(x={"kp": "big", "kv": 1.0, "ki": 1.0})}, "gain_sets.a.scale.x.kp"),
        ({"a": _set_doc(x={"kp": 1.0, "kv": 1.0})}, "missing key gain_sets.a.scale.x.ki"),
        ({"a": _set_doc(x={"kp": 1.0, "kv": 1.0, "ki": 1.0, "kd": 1.0})},
         "gain_sets.a.scale.x: unknown output(s) kd"),
        ({"a": {**_set_doc(), "control_rate_hz": 0}}, "gain_sets.a.control_rate_hz must be > 0"),
        ({"a": {**_set_doc(), "motor_time_constant_s": -1}},
         "gain_sets.a.motor_time_constant_s must be >= 0"),
        ({"a": {**_set_doc(), "tilt_max_deg": 95}}, "gain_sets.a.tilt_max_deg must be < 90"),
        ({"a": {**_set_doc(), "gains": 1}}, "gain_sets.a: unknown key(s) gains"),
        ({"a": {**_set_doc(), "auto": "no"}}, "gain_sets.a.auto must be true or false"),
        ({"a": {**_set_doc(), "layer": "rotors"}},
         "gain_sets.a.layer must be one of actuators, attitude, got 'rotors'"),
        ({"a": {**_set_doc(), "attitude_rate_input": "gyro"}},
         "gain_sets.a.attitude_rate_input must be one of rate_error, filtered_setpoint_rate, "
         "got 'gyro'"),
        ({"a": {**_set_doc(), "attitude_rate_input": 1}}, "gain_sets.a.attitude_rate_input"),
        ({"a": {k: v for k, v in _set_doc().items() if k != "control_rate_hz"}},
         "missing key gain_sets.a.control_rate_hz"),
        ({"paper": _set_doc()}, "gain_sets.paper: the name is reserved"),
        ({"a": {**_set_doc(), "terms": {"x": {"kv": {"MP": [0, 1, 2, 3]}}}}},
         "gain_sets.a.terms.x.kv.MP: unknown term"),
        ({"a": {**_set_doc(), "terms": {"x": {"kv": {"SP": [3, 2, 2, 1]}}}}},
         "gain_sets.a.terms.x.kv.SP: points must be non-decreasing"),
        ({"a": {**_set_doc(), "terms": {"q": {"kv": {"SP": [1, 2, 2, 3]}}}}},
         "gain_sets.a.terms: unknown system 'q'"),
        ({"a": [1, 2]}, "gain_sets.a must be a mapping"),
        ([1, 2], "gain_sets must be a mapping"),
    ],
)
def test_validation_names_the_file_and_key(airframe, sets, key):
    bad = _with_sets(airframe, sets)
    with pytest.raises(ConfigError) as info:
        load_gain_sets(bad)
    msg = str(info.value)
    assert msg.startswith(f"{airframe.source}: ")
    assert key in msg


def test_missing_system_is_an_error(airframe):
    doc = _set_doc()
    del doc["scale"]["pitch"]
    with pytest.raises(ConfigError, match=r"missing key gain_sets\.a\.scale\.pitch"):
        load_gain_sets(_with_sets(airframe, {"a": doc}))
