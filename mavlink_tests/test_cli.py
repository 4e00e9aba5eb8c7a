"""`octo-sitl fly` end to end in a subprocess: outputs, the flip case, and option errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from octo_sitl.log import LOG_COLUMNS, FlightLog


def run_cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "octo_sitl.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def strict_json(path):
    def reject(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(path.read_text(), parse_constant=reject)


def test_short_flight_writes_log_metrics_and_figures(tmp_path):
    out = tmp_path / "run"
    res = run_cli("fly", "--duration", "3", "--out", str(out))
    assert res.returncode == 0, res.stderr
    log = FlightLog.read_csv(out / "log.csv")
    assert log.columns[: len(LOG_COLUMNS)] == LOG_COLUMNS
    assert len(log) == 3000
    metrics = strict_json(out / "metrics.json")
    assert metrics["run"]["disturbance_placement"] == "command"
    assert metrics["run"]["control_rate_hz"] == 10_000
    assert metrics["outcome"]["crashed"] is False
    pngs = sorted(p.name for p in out.glob("fig*.png"))
    assert len(pngs) == 9 and "fig08_trajectory.png" in pngs
    assert "hover rotor speed" in res.stdout and "16,570" in res.stdout


def test_body_disturbance_flips_and_ends_cleanly(tmp_path):
    out = tmp_path / "flip"
    res = run_cli("fly", "--disturbance", "body", "--duration", "14", "--no-figures",
                  "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "FLIPPED at t =" in res.stdout and "CRASHED at t =" in res.stdout
    metrics = strict_json(out / "metrics.json")
    outcome = metrics["outcome"]
    assert outcome["flipped"] and outcome["crashed"]
    assert 7.0 < outcome["flip_time"] < 9.5
    assert outcome["flip_time"] < outcome["crash_time"] < 14.0
    assert metrics["run"]["disturbance_placement"] == "body"
    log = FlightLog.read_csv(out / "log.csv")
    assert log["t"][-1] == pytest.approx(outcome["crash_time"], abs=2e-3)
    # The body column holds D_phi(t) = a exp(-(t - b)^2 / (2 c^2)) (Sec. 5.3).
    expected = 4.0 * np.exp(-((log["t"] - 9.0) ** 2) / 2.0)
    np.testing.assert_allclose(log["dist_phi"], expected, rtol=1e-12)
    assert np.all(log["dist_phi_cmd"] == 0.0)
    assert not list(out.glob("*.png"))  # --no-figures (the short flight draws all nine)


@pytest.mark.parametrize("args, needle", [
    (["--control-rate", "abc"], "--control-rate"),
    (["--control-rate", "-5"], "--control-rate"),
    (["--duration", "nan"], "--duration"),
    (["--disturbance", "sideways"], "--disturbance"),
    (["--physics-rate", "15000"], "integer multiple"),
    (["--log-rate", "3000"], "integer multiple"),
    (["--tilt-limit", "95"], "tilt limit"),
    (["--airframe", "/nonexistent/octo.yaml"], "/nonexistent/octo.yaml"),
    (["--scenario", "/nonexistent/s.yaml"], "/nonexistent/s.yaml"),
    (["--bogus"], "unrecognized arguments"),
])
def test_bad_options_give_one_line_and_exit_2(tmp_path, args, needle):
    res = run_cli("fly", "--out", str(tmp_path / "x"), *args, timeout=120)
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert needle in lines[0] and "error" in lines[0]


def test_bad_scenario_file(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("name: x\nchanges:\n  - {t_s: 1, q: 2}\nduration_s: 5\n")
    res = run_cli("fly", "--scenario", str(bad), "--out", str(tmp_path / "x"), timeout=120)
    assert res.returncode == 2
    assert "changes[0].q: unknown axis" in res.stderr and str(bad) in res.stderr


def test_unwritable_run_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    res = run_cli("fly", "--out", str(blocker / "run"), timeout=120)
    assert res.returncode == 2 and "cannot create the run folder" in res.stderr


def test_250hz_with_motor_lag_selects_the_gain_set(tmp_path):
    out = tmp_path / "r250"
    res = run_cli("fly", "--control-rate", "250", "--motor-lag", "0.02", "--no-figures",
                  "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "px4_250hz" in res.stderr and "unstable at 250 Hz" in res.stderr
    metrics = strict_json(out / "metrics.json")
    assert metrics["run"]["gain_set"] == "px4_250hz"
    assert metrics["run"]["control_rate_hz"] == 250
    assert all(metrics["rmse_m"][a] <= 0.05 for a in "xyz")
    assert metrics["rotor_saturated_fraction"] < 0.01
    assert not metrics["outcome"]["crashed"]


def test_unknown_gain_set(tmp_path):
    res = run_cli("fly", "--gain-set", "nope", "--out", str(tmp_path / "x"), timeout=120)
    assert res.returncode == 2
    assert "unknown gain set 'nope'" in res.stderr and "px4_250hz" in res.stderr


def test_attitude_level_flies_the_px4_attitude_set():
    """The companion at the attitude level picks `px4_attitude` (designed over PX4's attitude
    loop, docs/gain_sets.md) by itself; the actuator level and `fly` at 250 Hz keep
    `px4_250hz`; --gain-set still wins."""
    import argparse

    from octo_sitl.cli.common import load_flight

    def args(**kw):
        base = dict(airframe=None, scenario=None, duration=None, steps=False,
                    disturbance=None, gain_set=None, fixed_gains=False)
        return argparse.Namespace(**{**base, **kw})

    assert load_flight(args(), level="attitude")[2] == "px4_attitude"
    assert load_flight(args(), level="actuators")[2] == "px4_250hz"
    assert load_flight(args(gain_set="px4_250hz"), level="attitude")[2] == "px4_250hz"


@pytest.mark.parametrize("where", ["fuzzy", "px4_250hz"])
def test_unknown_scheduler_input_is_one_line_exit_2(tmp_path, where):
    """An unknown `attitude_rate_input` (the fuzzy tables' or a gain set's): one error line
    naming the file and the key, exit 2, before anything flies."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "airframe" / "octo_mini.yaml").read_text()
    if where == "fuzzy":
        old, new = "attitude_rate_input: rate_error", "attitude_rate_input: gyro"
    else:
        old = "attitude_rate_input: filtered_setpoint_rate   #"
        new = "attitude_rate_input: gyro   #"
    assert text.count(old) == 1
    bad = tmp_path / "octo.yaml"
    bad.write_text(text.replace(old, new))
    res = run_cli("fly", "--airframe", str(bad), "--control-rate", "250", "--duration", "1",
                  "--out", str(tmp_path / "x"), timeout=120)
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    key = "fuzzy.attitude_rate_input" if where == "fuzzy" else \
        "gain_sets.px4_250hz.attitude_rate_input"
    assert str(bad) in lines[0] and f"{key} must be one of rate_error, " \
        f"filtered_setpoint_rate, got 'gyro'" in lines[0]
    assert not (tmp_path / "x").exists()
