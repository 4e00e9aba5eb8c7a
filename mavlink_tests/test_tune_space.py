"""`octo-sitl tune`'s physical search space (TUNE.yaml tune.physical, octo_sitl/tune/space.py)
and CMA-ES on it, on a small study: 250 Hz flights of a few seconds, px4_250hz base set.

What is asserted: a physical point flies exactly the Z-level gains it names (kp = w^2 / b,
kv = 2 zeta w / b, ki = w^2 w_i / b, read back from the airframe a trial's flight flies);
trial 0 of a physical study is the base set itself when its groups agree (its value equals
the base set's flown alone); a CMA-ES study on the space runs, its trials come from CMA-ES,
and the written set is the best trial's; crashed flights are graded by how long they flew;
bad tune.physical input is one error line, exit 2, nothing written.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from octo_sitl.cli import main

PHYSICAL = {"x+y": {"bandwidth": [2.0, 20.0], "damping": [0.05, 2.0], "integral": [1e-3, 1.0]},
            "z": {"bandwidth": [2.0, 20.0], "damping": [0.2, 2.0]}}
TUNE = {
    "study": "physical",
    "base_gain_set": "px4_250hz",
    "name": "tuned_physical",
    "control_rate_hz": 250,
    "motor_lag_s": 0.02,
    "extra_delay_steps": 2,
    "seed": 2,
    "tune": {"physical": PHYSICAL},
    "flights": {"spec": {"seed": 1, "duration_s": 4.0,
                         "inputs": {"mass_scale": {"uniform": [0.9, 1.1]},
                                    "disturbance_placement": "off"}},
                "per_trial": 2},
    "objective": {"metrics": ["rmse"], "aggregate": "worst", "sampler": "cmaes"},
}


def _cfg(doc: dict = TUNE):
    from octo_sitl.tune.config import parse_tune
    from octo_sitl.tune.study import resolve_base

    cfg = parse_tune(doc, "test", Path("."))
    return cfg, resolve_base(cfg)


def test_a_physical_point_flies_the_gains_it_names():
    """The airframe a trial's flight flies (campaign flight_setup) has, at the Z level, the
    gains of the point: x and y kp = w^2 / g, kv = 2 zeta w / g, ki = w^2 w_i / g; z
    kp = m w^2, kv = 2 m zeta w; z ki (no integral bounds) and the attitude stay the base
    set's."""
    from octo_sitl.campaign.runner import flight_setup
    from octo_sitl.control.fuzzy import SYSTEMS
    from octo_sitl.tune.study import multipliers, trial_spec

    cfg, base = _cfg()
    point = {"x+y.bandwidth": 5.0, "x+y.damping": 0.4, "x+y.integral": 0.1,
             "z.bandwidth": 6.0, "z.damping": 0.8}
    spec = trial_spec(cfg, base, multipliers(cfg, base, point))
    flown = flight_setup(spec, {**spec.sample(0), "_flight": 0})[0]
    base_af = flight_setup(trial_spec(cfg, base, {}), {**spec.sample(0), "_flight": 0})[0]
    g, m = flown.gravity, flown.mass
    z = {s: flown.fuzzy.evaluate(s, 0.0, 0.0) for s in SYSTEMS}
    z0 = {s: base_af.fuzzy.evaluate(s, 0.0, 0.0) for s in SYSTEMS}
    for s in ("x", "y"):
        assert z[s] == pytest.approx((25.0 / g, 2 * 0.4 * 5.0 / g, 25.0 * 0.1 / g), rel=1e-5)
    assert z["z"][:2] == pytest.approx((m * 36.0, m * 2 * 0.8 * 6.0), rel=1e-5)
    assert z["z"][2] == pytest.approx(z0["z"][2], rel=1e-9)
    for s in ("roll", "pitch", "yaw"):
        assert z[s] == pytest.approx(z0[s], rel=1e-9)
    assert not math.isclose(z["x"][0], z0["x"][0], rel_tol=1e-3)  # it did change


def test_physical_cmaes_study_starts_at_the_base_set_and_writes_the_best(tmp_path, capsys):
    import optuna

    from octo_sitl.campaign.pool import LocalPool
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.control.gain_sets import load_gain_sets
    from octo_sitl.tune.study import fly_trial, judge, trial_spec

    out = tmp_path / "out"
    tune = tmp_path / "tune.yaml"
    tune.write_text(yaml.safe_dump(TUNE))
    assert main(["tune", str(tune), "--trials", "4", "--workers", "2", "--out", str(out)]) == 0
    assert capsys.readouterr().err.count("tune: trial ") == 4
    best = json.loads((out / "best.json").read_text())
    assert set(best["params"]) == {"x+y.bandwidth", "x+y.damping", "x+y.integral",
                                   "z.bandwidth", "z.damping"}
    assert best["values"][0] <= best["base_values"][0]

    study = optuna.load_study(study_name="physical", storage=f"sqlite:///{out / 'study.db'}")
    assert [t.number for t in study.trials] == [0, 1, 2, 3]
    # Trials after the enqueued start come from CMA-ES (its generation attribute).
    assert all("cma:generation" in t.system_attrs for t in study.trials[2:])
    params = [t.params for t in study.trials]
    assert len({tuple(sorted(p.items())) for p in params}) == 4  # four distinct points

    # Trial 0 is px4_250hz itself: the same value as the base set flown alone.
    cfg, base = _cfg()
    pool = LocalPool(2)
    try:
        rows = fly_trial(pool, cfg, trial_spec(cfg, base, {}))
    finally:
        pool.close()
    assert judge(cfg, rows)[0] == pytest.approx(study.trials[0].value, rel=1e-9)

    # The written set is the best trial's gains.
    sets = load_gain_sets(load_airframe(out / "airframe.yaml"))
    af = load_airframe(out / "airframe.yaml")
    tuned = sets["tuned_physical"]
    from octo_sitl.tune.study import gain_set_doc, multipliers

    doc = gain_set_doc(base, multipliers(cfg, base, best["params"]), "d")
    assert tuned.scale[0][0] == pytest.approx(doc["scale"]["x"]["kp"], rel=1e-5)
    assert tuned.scale[2][1] == pytest.approx(doc["scale"]["z"]["kv"], rel=1e-5)
    assert af is not None


def test_crashes_are_graded_by_flight_time():
    """A crash or flip counts more than any flight that lands (PENALTY and up) and less the
    longer the vehicle flew: the sampler sees a slope across the crash cliff."""
    from octo_sitl.tune.study import PENALTY, flight_value

    ok = {"outcome": "degraded", "rmse_x": 50.0, "rmse_y": 0.0, "rmse_z": 0.0,
          "saturated_fraction": 0.9}
    early = {**ok, "outcome": "crash", "crash_time_s": 1.0, "sim_time_s": 1.0}
    late = {**ok, "outcome": "flip", "crash_time_s": math.nan, "flip_time_s": 20.0}
    values = [flight_value(r, "rmse") for r in (ok, late, early)]
    assert values[0] < PENALTY < values[1] < values[2] <= 2 * PENALTY
    assert flight_value({**ok, "outcome": "error"}, "rmse") == 2 * PENALTY


def test_a_rotor_named_that_did_not_fail_is_a_false_detection():
    """tune's false_detections metric: 1 for a rotor named on a flight where none failed,
    another rotor than the failed one, or the failed one before it failed; 0 for the right
    rotor after its failure or none named; a crashed flight counts 1 (like crashes)."""
    from octo_sitl.tune.config import METRICS
    from octo_sitl.tune.study import false_detection, flight_value

    assert "false_detections" in METRICS
    ok = {"outcome": "ok", "rmse_x": 0.005, "rmse_y": 0.004, "rmse_z": 0.002,
          "saturated_fraction": 0.0, "failure_rotor": 0, "detected_rotor": 0,
          "detection_latency_s": math.nan}
    cases = [({}, 0.0), ({"detected_rotor": 4}, 1.0),
             ({"failure_rotor": 3, "detected_rotor": 3, "detection_latency_s": 0.2}, 0.0),
             ({"failure_rotor": 3, "detected_rotor": 5, "detection_latency_s": 0.2}, 1.0),
             ({"failure_rotor": 3, "detected_rotor": 3, "detection_latency_s": -1.0}, 1.0),
             ({"failure_rotor": 3}, 0.0),
             ({"outcome": "crash", "crash_time_s": 3.0}, 1.0)]
    for change, want in cases:
        row = {**ok, **change}
        assert flight_value(row, "false_detections") == want, change
        assert false_detection(row) == (want == 1.0 and row["outcome"] == "ok"), change


BAD = {
    "unknown_system": ({"x+w": PHYSICAL["x+y"]}, "unknown system 'w'"),
    "system_twice": ({"x+y": PHYSICAL["x+y"], "x": PHYSICAL["z"]}, "in two groups"),
    "no_damping": ({"z": {"bandwidth": [1.0, 5.0]}}, "needs damping"),
    "unknown_quantity": ({"z": {**PHYSICAL["z"], "stiffness": [1.0, 2.0]}},
                         "tune.physical.z.stiffness"),
    "bad_bounds": ({"z": {"bandwidth": [5.0, 1.0], "damping": [0.2, 2.0]}}, "lo < hi"),
    # only an integral ratio may start at 0 (no integral); a bandwidth or a rate may not
    "zero_bandwidth": ({"z": {"bandwidth": [0.0, 5.0], "damping": [0.2, 2.0]}},
                       "bandwidth[0] must be a finite number > 0"),
    "zero_rate": ({"z": {**PHYSICAL["z"], "integral": [0.0, 1.0]}},
                  "integral[0] must be a finite number > 0"),
    "negative_ratio": ({"z": {**PHYSICAL["z"], "integral_ratio": [-0.1, 1.0]}},
                       "integral_ratio[0] must be a finite number >= 0"),
}


def test_an_integral_ratio_from_zero_is_sampled_uniformly_and_zero_flies_no_integral():
    """integral_ratio [0, 2]: Optuna samples it uniformly (the other quantities stay
    log-uniform); a ratio of 0 gives z a ki factor of RATIO_FLOOR x its bandwidth's, positive,
    and the trial's gain set loads (factors must be positive)."""
    import optuna

    from octo_sitl.campaign.runner import flight_setup
    from octo_sitl.tune.space import RATIO_FLOOR
    from octo_sitl.tune.study import multipliers, start_params, suggest, trial_spec

    doc = {**TUNE, "tune": {"physical": {
        "z": {"bandwidth": [2.0, 20.0], "damping": [0.2, 2.0], "integral_ratio": [0.0, 2.0]}}}}
    cfg, base = _cfg(doc)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    suggest(trial, cfg)
    dists = trial.distributions
    assert dists["z.integral_ratio"].log is False and dists["z.integral_ratio"].low == 0.0
    assert dists["z.bandwidth"].log is True and dists["z.damping"].log is True
    draws = [suggest(study.ask(), cfg)["z.integral_ratio"] for _ in range(400)]
    assert 0.0 <= min(draws) and max(draws) <= 2.0
    assert 0.4 < sum(d > 1.0 for d in draws) / len(draws) < 0.6  # uniform, not log
    assert 0.0 <= start_params(cfg, base)["z.integral_ratio"] < 0.01  # px4_250hz's tiny z ki
    mult = multipliers(cfg, base, {"z.bandwidth": 6.0, "z.damping": 0.8,
                                   "z.integral_ratio": 0.0})
    spec = trial_spec(cfg, base, mult)
    flown = flight_setup(spec, {**spec.sample(0), "_flight": 0})[0]
    kp, kv, ki = flown.fuzzy.evaluate("z", 0.0, 0.0)
    assert ki > 0.0 and ki == pytest.approx(kp * RATIO_FLOOR * 6.0, rel=1e-4)


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_physical_space_is_one_config_error(case):
    from octo_sitl.errors import ConfigError
    from octo_sitl.tune.config import parse_tune

    physical, message = BAD[case]
    with pytest.raises(ConfigError, match=None) as e:
        parse_tune({**TUNE, "tune": {"physical": physical}}, "t", Path("."))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_bad_physical_space_one_line_exit_2_nothing_written(tmp_path):
    tune = tmp_path / "tune.yaml"
    tune.write_text(yaml.safe_dump({**TUNE, "tune": {"physical": {"z": {"bandwidth": [1, 5]}}}}))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "tune", str(tune),
                           "--trials", "2", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("octo-sitl tune: error:"), proc.stderr
    assert "tune.physical.z needs damping" in lines[0]
    assert not out.exists()


def test_scales_and_physical_on_one_system_is_refused():
    from octo_sitl.errors import ConfigError
    from octo_sitl.tune.config import parse_tune

    doc = {**TUNE, "tune": {"physical": PHYSICAL, "scales": {"x": {"kp": [0.5, 2.0]}}}}
    with pytest.raises(ConfigError, match="both set x's factors"):
        parse_tune(doc, "t", Path("."))
