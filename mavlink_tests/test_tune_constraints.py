"""`octo-sitl tune`'s integral as a part of the bandwidth (TUNE.yaml tune.physical
integral_ratio, octo_sitl/tune/space.py) and saturation as a constraint (objective.constraints,
Optuna's constrained TPE), on a small study: 250 Hz flights of 4 s, px4_250hz base set.

What is asserted: an integral_ratio point flies ki = w^2 (r w) / b and the base set read in
those terms comes back as itself; a constrained study stores, per trial, the constraint Optuna's
sampler reads (worst saturated fraction minus the limit) and writes the best feasible trial;
the written trial is a feasible one over any infeasible one with a lower value; bad
integral_ratio or constraints input is one error line, exit 2, nothing written.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from octo_sitl.cli import main

LIMIT = 0.005
TUNE = {
    "study": "constrained",
    "base_gain_set": "px4_250hz",
    "name": "tuned_constrained",
    "control_rate_hz": 250,
    "motor_lag_s": 0.02,
    "extra_delay_steps": 2,
    "seed": 3,
    "tune": {"physical": {
        "x+y": {"bandwidth": [2.0, 20.0], "damping": [0.05, 2.0],
                "integral_ratio": [1e-4, 0.5]},
        "z": {"bandwidth": [2.0, 20.0], "damping": [0.2, 2.0]}}},
    "flights": {"spec": {"seed": 1, "duration_s": 4.0,
                         "inputs": {"mass_scale": {"uniform": [0.9, 1.1]},
                                    "disturbance_placement": "off"}},
                "per_trial": 2},
    "objective": {"metrics": ["rmse"], "sampler": "tpe", "penalty": {"saturation": 0.1},
                  "constraints": {"saturation": LIMIT}},
}


def _cfg(doc: dict = TUNE):
    from octo_sitl.tune.config import parse_tune
    from octo_sitl.tune.study import resolve_base

    cfg = parse_tune(doc, "test", Path("."))
    return cfg, resolve_base(cfg)


def test_integral_ratio_point_flies_its_gains_and_the_base_set_reads_back():
    """x and y fly kp = w^2 / g, kv = 2 zeta w / g, ki = w^2 (r w) / g (the integral rate
    r w: s^3 + 2 zeta w s^2 + w^2 s + r w^3); trial 0's point, the base set in these terms,
    flies the base set's gains."""
    from octo_sitl.campaign.runner import flight_setup
    from octo_sitl.tune.study import multipliers, start_params, trial_spec

    cfg, base = _cfg()
    point = {"x+y.bandwidth": 5.0, "x+y.damping": 0.4, "x+y.integral_ratio": 0.2,
             "z.bandwidth": 6.0, "z.damping": 0.8}
    spec = trial_spec(cfg, base, multipliers(cfg, base, point))
    sample = {**spec.sample(0), "_flight": 0}
    flown = flight_setup(spec, sample)[0]
    g = flown.gravity
    assert flown.fuzzy.evaluate("x", 0.0, 0.0) == pytest.approx(
        (25.0 / g, 2 * 0.4 * 5.0 / g, 25.0 * 0.2 * 5.0 / g), rel=1e-5)

    start = start_params(cfg, base)
    assert 1e-4 < start["x+y.integral_ratio"] < 0.5  # px4_250hz's 0.0062: inside the bounds
    again = flight_setup(trial_spec(cfg, base, multipliers(cfg, base, start)), sample)[0]
    hand = flight_setup(trial_spec(cfg, base, {}), sample)[0]
    for s in ("x", "y", "z"):
        assert again.fuzzy.evaluate(s, 0.0, 0.0) == pytest.approx(
            hand.fuzzy.evaluate(s, 0.0, 0.0), rel=1e-6)


def test_constrained_study_stores_the_constraint_and_writes_a_feasible_best(tmp_path, capsys):
    import optuna

    from octo_sitl.tune.study import violation

    out = tmp_path / "out"
    tune = tmp_path / "tune.yaml"
    tune.write_text(yaml.safe_dump(TUNE))
    assert main(["tune", str(tune), "--trials", "3", "--workers", "2", "--out", str(out)]) == 0
    assert capsys.readouterr().err.count("tune: trial ") == 3
    study = optuna.load_study(study_name="constrained", storage=f"sqlite:///{out / 'study.db'}")
    trials = study.trials
    assert len(trials) == 3
    for t in trials:
        over = t.user_attrs["worst"]["saturation"] - LIMIT
        assert t.user_attrs["constraints"] == pytest.approx([over])
        assert t.constraints == {"saturation": pytest.approx(over)}  # what TPE reads
        assert "x+y.integral_ratio" in t.params
    best = json.loads((out / "best.json").read_text())
    feasible = [t for t in trials if violation(t) == 0.0]
    assert trials[0] in feasible  # px4_250hz, no disturbance: no rotor at a limit
    assert best["trial"] == min(feasible, key=lambda t: t.value).number


def test_a_feasible_trial_is_chosen_over_a_better_infeasible_one():
    """Optuna's rule for constrained studies (feasible first, the rest by total violation):
    chosen() writes the feasible trial with the lowest value, or with none feasible the
    least violation."""
    import optuna

    from octo_sitl.tune.study import best_text, chosen

    def trial(value: float, over: float):
        return optuna.trial.create_trial(value=value, user_attrs={"constraints": [over]},
                                         constraints={"saturation": over})

    study = optuna.create_study()
    for value, over in ((0.001, 0.2), (0.05, 0.0), (0.03, -0.004), (0.002, 0.01)):
        study.add_trial(trial(value, over))
    assert chosen(study).number == 2
    assert best_text(study) == "0.03 (trial 2)"
    none = optuna.create_study()
    for value, over in ((0.001, 0.2), (0.05, 0.01), (0.03, 0.3)):
        none.add_trial(trial(value, over))
    assert chosen(none).number == 1
    assert "over its constraints" in best_text(none)


BAD = {
    "both_integrals": ({"tune": {"physical": {"z": {
        "bandwidth": [1.0, 5.0], "damping": [0.2, 2.0], "integral": [0.01, 1.0],
        "integral_ratio": [0.01, 1.0]}}}}, "sets both integral and integral_ratio"),
    "bad_ratio": ({"tune": {"physical": {"z": {
        "bandwidth": [1.0, 5.0], "damping": [0.2, 2.0], "integral_ratio": [-0.5, 1.0]}}}},
        "tune.physical.z.integral_ratio[0]"),  # 0 is allowed (uniform from no integral)
    "unknown_constraint": ({"objective": {**TUNE["objective"],
                                          "constraints": {"wobble": 0.1}}},
                           "unknown objective.constraints metric 'wobble'"),
    "negative_limit": ({"objective": {**TUNE["objective"],
                                      "constraints": {"saturation": -0.1}}},
                       "objective.constraints.saturation must be"),
    "cmaes": ({"objective": {**TUNE["objective"], "sampler": "cmaes"}},
              "objective.constraints needs sampler tpe or nsga2"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_ratio_or_constraints_is_one_config_error(case):
    from octo_sitl.errors import ConfigError
    from octo_sitl.tune.config import parse_tune

    change, message = BAD[case]
    with pytest.raises(ConfigError) as e:
        parse_tune({**TUNE, **change}, "t", Path("."))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_bad_constraints_one_line_exit_2_nothing_written(tmp_path):
    tune = tmp_path / "tune.yaml"
    tune.write_text(yaml.safe_dump({**TUNE, **BAD["unknown_constraint"][0]}))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "tune", str(tune),
                           "--trials", "2", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("octo-sitl tune: error:"), proc.stderr
    assert "objective.constraints" in lines[0]
    assert not out.exists()
