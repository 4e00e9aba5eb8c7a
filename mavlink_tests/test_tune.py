"""`octo-sitl tune` (octo_sitl/tune/, docs/tuning.md) on small studies: 250 Hz flights of a
few seconds (px4_250hz base set), two flights per trial.

What is asserted: the best trial is no worse than the base set (trial 0) on the same flights,
and flying its set again gives the same objective; the written airframe copy loads, holds the
set with its provenance, leaves the input untouched, and `octo-sitl fly --gain-set` flies it;
a tuner killed (SIGKILL, SIGINT) and rerun continues the study's trial count; bad input is one
error line, exit 2, nothing written.
"""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from octo_sitl.cli import main
from octo_sitl.vehicle.airframe import DEFAULT_AIRFRAME

TUNE = {
    "study": "small",
    "base_gain_set": "px4_250hz",
    "name": "tuned_small",
    "control_rate_hz": 250,
    "motor_lag_s": 0.02,
    "extra_delay_steps": 2,
    "seed": 3,
    "tune": {"scales": {"x": {"kp": [0.5, 2.0], "kv": [0.5, 2.0]},
                        "z": {"kp": [0.5, 2.0], "kv": [0.5, 2.0]}},
             "terms": {"x": {"kv": {"SP": [0.7, 1.4], "BP": [0.8, 1.5]}}}},
    "flights": {"spec": {"seed": 1, "duration_s": 9.0,
                         "inputs": {"mass_scale": {"uniform": [0.9, 1.1]},
                                    "disturbance_placement": "off"}},
                "per_trial": 2},
    "objective": {"metrics": ["rmse"], "aggregate": "worst"},
}


def _write(tmp_path: Path, doc, name: str = "tune.yaml") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return p


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "octo_sitl.cli", "tune", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_tuned_set_no_worse_than_base_and_flies(tmp_path, capsys):
    before = hashlib.sha256(DEFAULT_AIRFRAME.read_bytes()).hexdigest()
    out = tmp_path / "out"
    code = main(["tune", str(_write(tmp_path, TUNE)), "--trials", "6", "--workers", "2",
                 "--out", str(out)])
    assert code == 0
    err = capsys.readouterr().err
    assert err.count("tune: trial ") == 6 and "ETA" in err
    best = json.loads((out / "best.json").read_text())
    assert best["values"][0] <= best["base_values"][0]
    assert best["base_values"][0] < 0.5  # the base set flies these flights

    # The copy loads, holds the set and its provenance; the input is untouched.
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.control.gain_sets import load_gain_sets

    assert hashlib.sha256(DEFAULT_AIRFRAME.read_bytes()).hexdigest() == before
    text = (out / "airframe.yaml").read_text()
    assert "study small" in text and f"trial {best['trial']}" in text
    sets = load_gain_sets(load_airframe(out / "airframe.yaml"))
    assert {"px4_250hz", "tuned_small"} <= set(sets)
    assert "Tuned by octo-sitl tune" in sets["tuned_small"].description
    # The tuned output terms are in the set, in the table's order (peak centres).
    terms = {t: p for s_, o, t, p in sets["tuned_small"].terms}
    assert set(terms) == {1, 2}  # SP, BP of x.kv
    centre = {t: (p[1] + p[2]) / 2 for t, p in terms.items()}
    assert 1.045 < centre[1] < centre[2]

    # Flying the tuned set again on the same flights gives the same objective.
    from octo_sitl.campaign.pool import LocalPool
    from octo_sitl.tune.config import load_tune
    from octo_sitl.tune.study import fly_trial, judge, resolve_base, trial_spec

    cfg = load_tune(tmp_path / "tune.yaml")
    pool = LocalPool(2)
    try:
        rows = fly_trial(pool, cfg, trial_spec(cfg, resolve_base(cfg), best["params"]))
    finally:
        pool.close()
    assert judge(cfg, rows)[0] == pytest.approx(best["values"][0], rel=1e-9)

    # `fly` flies it by name.
    run = tmp_path / "fly"
    code = main(["fly", "--airframe", str(out / "airframe.yaml"), "--gain-set", "tuned_small",
                 "--control-rate", "250", "--motor-lag", "0.02", "--duration", "4",
                 "--no-figures", "--out", str(run)])
    assert code == 0
    assert "tuned_small" in capsys.readouterr().out


def _trials(out: Path) -> int:
    import optuna

    study = optuna.load_study(study_name="small", storage=f"sqlite:///{out / 'study.db'}")
    return len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE])


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_tuner_resumes_the_study(tmp_path, sig):
    doc = {**TUNE, "flights": {**TUNE["flights"], "per_trial": 1}}
    tune = _write(tmp_path, doc)
    out = tmp_path / "out"
    proc = _cli(str(tune), "--trials", "40", "--workers", "1", "--out", str(out))
    seen, deadline = [], time.monotonic() + 240
    try:
        for line in proc.stderr:
            seen.append(line)
            if "done (2/40)" in line:
                break
            assert time.monotonic() < deadline, seen
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == (-9 if sig == signal.SIGKILL else 130)
    done = _trials(out)
    assert 2 <= done < 40
    assert not (out / "airframe.yaml").exists()

    again = _cli(str(tune), "--trials", str(done + 2), "--workers", "1", "--out", str(out))
    stdout, stderr = again.communicate(timeout=240)
    assert again.returncode == 0, stderr
    assert _trials(out) == done + 2
    assert "flew 2 trials" in stdout
    assert f"done ({done + 1}/{done + 2})" in stderr
    assert (out / "airframe.yaml").exists()


BAD = {
    "broken_yaml": ("study: [unclosed\n", "not valid YAML"),
    "unknown_key": ({**TUNE, "trials": 3}, "unknown key trials"),
    "unknown_system": ({**TUNE, "tune": {"scales": {"q": {"kp": [0.5, 2]}}}},
                       "tune.scales.q"),
    "bounds_out_of_order": ({**TUNE, "tune": {"scales": {"x": {"kp": [2.0, 0.5]}}}},
                            "lo < hi"),
    "terms_break_order": ({**TUNE, "tune": {"terms": {"x": {"kv": {"SP": [0.5, 2.5]}}}}},
                          "break the table's order Z < SP < BP"),
    "unknown_term": ({**TUNE, "tune": {"terms": {"x": {"kv": {"MP": [0.5, 2.5]}}}}},
                     "tune.terms.x.kv.MP"),
    "zero_bound": ({**TUNE, "tune": {"scales": {"x": {"kv": [0, 2]}}}}, "must be a finite"),
    "unknown_base_set": ({**TUNE, "base_gain_set": "nope"}, "unknown gain set"),
    "fixed_input": ({**TUNE, "flights": {"spec": {"inputs": {"gain_set": "paper"}}}},
                    "set by the tuner"),
    "unknown_rate_input": ({**TUNE, "attitude_rate_input": "omega"},
                           "attitude_rate_input must be one of"),
}


def test_a_crashed_flight_scores_the_penalty_not_its_short_log():
    """A crash or flip row's RMSE covers only the log before the crash (a trial that crashed
    both flights at landing scored 6.8 cm, better than every flight that landed): every
    metric but crashes counts at least PENALTY for it (graded by flight time,
    test_tune_space.py), an error row 2 PENALTY."""
    from octo_sitl.tune.study import PENALTY, flight_value

    row = {"outcome": "ok", "rmse_x": 0.01, "rmse_y": 0.02, "rmse_z": 0.005,
           "saturated_fraction": 0.0, "overshoot_pct": 2.0, "settling_time_s": 1.5}
    assert flight_value(row, "rmse") == 0.02 and flight_value(row, "crashes") == 0.0
    for outcome in ("crash", "flip", "error"):
        bad = {**row, "outcome": outcome}
        assert flight_value(bad, "crashes") == 1.0
        for m in ("rmse", "overshoot", "settling", "saturation"):
            assert PENALTY < flight_value(bad, m) <= 2 * PENALTY


def test_attitude_rate_input_is_what_the_trial_flights_fly():
    """TUNE.yaml `attitude_rate_input` replaces the base set's (the paper's `rate_error`) in
    the tuned set and in the airframe every trial's flight flies (campaign flight_setup)."""
    from octo_sitl.campaign.runner import flight_setup
    from octo_sitl.tune.config import parse_tune
    from octo_sitl.tune.study import gain_set_doc, resolve_base, trial_spec

    doc = {**TUNE, "base_gain_set": "paper", "tune": {"scales": {"x": {"kp": [0.5, 2.0]}}}}
    for given, flown in ((None, "rate_error"),
                         ("filtered_setpoint_rate", "filtered_setpoint_rate")):
        cfg = parse_tune({**doc, **({"attitude_rate_input": given} if given else {})}, "t",
                         Path("."))
        base = resolve_base(cfg)
        assert gain_set_doc(base, {"x.kp": 1.5}, "d")["attitude_rate_input"] == flown
        spec = trial_spec(cfg, base, {"x.kp": 1.5})
        airframe = flight_setup(spec, {**spec.sample(0), "_flight": 0})[0]
        assert airframe.fuzzy.attitude_rate_input == flown


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_tune_yaml_one_line_exit_2_nothing_written(tmp_path, case):
    doc, message = BAD[case]
    out = tmp_path / "out"
    proc = _cli(str(_write(tmp_path, doc)), "--trials", "2", "--out", str(out))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("octo-sitl tune: error:"), err
    assert message in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("url", ["sqlite:////nonexistent-dir/x/study.db",
                                 "postgresql://nobody@127.0.0.1:1/none", "nosuchdb://x"])
def test_unreachable_storage_one_line_exit_2_nothing_written(tmp_path, url):
    out = tmp_path / "out"
    proc = _cli(str(_write(tmp_path, TUNE)), "--trials", "2", "--storage", url,
                "--out", str(out))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "cannot open the study storage" in lines[0], err
    assert not out.exists()


def test_multi_objective_writes_a_pareto_front(tmp_path, capsys):
    """NSGA-II over overshoot and RMSE (CVaR 0.5): the set written is on the Pareto front (no
    trial dominates it) and DIR/pareto.png is drawn."""
    doc = {**TUNE, "study": "multi",
           "objective": {"metrics": ["overshoot", "rmse"], "aggregate": "cvar", "alpha": 0.5}}
    out = tmp_path / "out"
    assert main(["tune", str(_write(tmp_path, doc)), "--trials", "5", "--workers", "2",
                 "--out", str(out)]) == 0
    assert (out / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    best = json.loads((out / "best.json").read_text())
    import optuna

    study = optuna.load_study(study_name="multi", storage=f"sqlite:///{out / 'study.db'}")
    others = [t.values for t in study.trials if t.values is not None]
    assert len(others) == 5
    assert not any(all(o <= b for o, b in zip(v, best["values"], strict=True)) and
                   v != best["values"] for v in others)
    assert "Pareto front" in capsys.readouterr().err


def test_out_that_cannot_be_created_is_one_line_exit_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = _cli(str(_write(tmp_path, TUNE)), "--trials", "2", "--out", str(blocker / "out"))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "cannot create the folder" in lines[0], err


# -- Ray and Dask -------------------------------------------------------------------------------

SHORT = {**TUNE, "flights": {**TUNE["flights"],
                             "spec": {**TUNE["flights"]["spec"], "duration_s": 5.0}}}


def _best(out: Path) -> dict:
    return json.loads((out / "best.json").read_text())


def test_tune_on_ray_and_dask_gives_the_local_best(tmp_path):
    """A study of 2 trials x 2 flights on a local Ray cluster and on a local Dask cluster (each
    started and stopped by the tuner) has the same trials as on the local pool: trial 0 the
    base set, trial 1 TPE's seeded draw, the same values to the last bit (the flights are
    deterministic and every engine flies the same SPEC payload). Ray runs in its own process
    (started first, it boots while the others fly), Dask and the local pool in this one."""
    pytest.importorskip("ray")
    pytest.importorskip("distributed")
    tune = _write(tmp_path, SHORT)
    ray_out = tmp_path / "ray"
    ray = _cli(str(tune), "--trials", "2", "--workers", "2", "--engine", "ray",
               "--out", str(ray_out))
    try:
        for engine in ("local", "dask"):
            assert main(["tune", str(tune), "--trials", "2", "--workers", "2", "--engine",
                         engine, "--out", str(tmp_path / engine)]) == 0, engine
        stdout, stderr = ray.communicate(timeout=240)
    finally:
        if ray.poll() is None:
            ray.kill()
            ray.communicate()
    assert ray.returncode == 0, stderr
    assert "flew 2 trials" in stdout
    local = _best(tmp_path / "local")
    assert local["trial"] == 1 and local["values"][0] < local["base_values"][0]
    for out in (ray_out, tmp_path / "dask"):
        got = _best(out)
        assert (got["values"], got["params"], got["base_values"]) == \
            (local["values"], local["params"], local["base_values"]), out.name


@pytest.mark.parametrize("engine,address", [("ray", "127.0.0.1:{port}"),
                                            ("dask", "tcp://127.0.0.1:{port}")])
def test_tune_dead_address_is_one_line_exit_3_nothing_written(tmp_path, engine, address):
    """As `campaign` (campaign/engines.py, test_campaign_faults.py): a cluster that cannot be
    reached is one error line naming it, exit 3, before anything is written."""
    pytest.importorskip({"ray": "ray", "dask": "distributed"}[engine])
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "out"
    proc = _cli(str(_write(tmp_path, SHORT)), "--trials", "2", "--engine", engine,
                "--address", address.format(port=port), "--out", str(out))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, err
    lines = [ln for ln in err.strip().splitlines() if "error:" in ln]
    assert len(lines) == 1 and lines[0].startswith("octo-sitl tune: error:"), err
    assert f":{port}" in lines[0]
    assert not out.exists()
