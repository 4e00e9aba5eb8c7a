"""Tests of the flight report (octo_sitl.report): metrics, figures and the paper table.

All logs here are synthetic, built column by column with known answers; expected values are
computed independently (closed forms, or brute force on a grid 100 times finer than the log).
"""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml

from octo_sitl.log import EXTRA_COLUMNS, LOG_COLUMNS, FlightLog
from octo_sitl.report.metrics import (
    FlightOutcome,
    compute_metrics,
    json_safe,
    scenario_reference,
    write_metrics,
)
from octo_sitl.report.table import format_comparison, paper_comparison
from octo_sitl.scenario import Disturbance, ReferenceChange, Scenario, load_scenario

COLUMNS = LOG_COLUMNS + EXTRA_COLUMNS
DT = 1e-3  # log period, s
MASS, G, CT = 1.772, 9.81, 4.8853e-7
RPM = 2.0 * math.pi / 60.0  # rad/s per RPM
W_MIN, W_MAX = 1000 * RPM, 34500 * RPM
W_HOVER = math.sqrt(MASS * G / (8 * CT))  # rad/s
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def make_log(t: np.ndarray, columns: tuple[str, ...] = COLUMNS, **values) -> FlightLog:
    """A log with every column zero except t, level hover rotor speeds and `values`."""
    log = FlightLog(columns, np.zeros((t.size, len(columns))))
    log["t"][:] = t
    for k in range(1, 9):
        log[f"w{k}"][:] = W_HOVER
    for name, v in values.items():
        log[name][:] = v
    return log


def metrics_of(log: FlightLog, scenario: Scenario, outcome: FlightOutcome | None = None) -> dict:
    return compute_metrics(
        log, scenario, rotor_speed_min=W_MIN, rotor_speed_max=W_MAX, mass=MASS, gravity=G,
        thrust_coefficient=CT, outcome=outcome or FlightOutcome(),
    )


def step_scenario(changes: list[ReferenceChange], duration: float) -> Scenario:
    return Scenario(
        name="test", duration=duration, initial={"x": 0.0, "y": 0.0, "z": 0.0, "psi": 0.0},
        changes=tuple(changes), profile="step", disturbance=Disturbance(placement="off"),
    )


def second_order(tau: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), 0 for tau < 0."""
    if zeta < 1.0:
        wd = wn * math.sqrt(1.0 - zeta**2)
        y = 1.0 - np.exp(-zeta * wn * tau) * (
            np.cos(wd * tau) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * tau)
        )
    else:
        raise ValueError("underdamped only")
    return np.where(tau >= 0.0, y, 0.0)


def brute_force_step(t0: float, t1: float, v_from: float, v_to: float, response) -> tuple:
    """(overshoot %, settling time s) on a grid 100x finer than the log, over [t0, t1)."""
    tf = np.arange(t0, t1, DT / 100.0)
    s = v_from + (v_to - v_from) * response(tf - t0)
    size = abs(v_to - v_from)
    over = max(0.0, float(np.max(np.sign(v_to - v_from) * (s - v_to)))) / size * 100.0
    outside = np.flatnonzero(np.abs(s - v_to) > 0.02 * size)
    settle = (tf[outside[-1]] - t0) if outside.size else 0.0
    return over, settle


def strict_loads(text: str):
    def refuse(name: str):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


# ---------------------------------------------------------------------------------------
# Step responses
# ---------------------------------------------------------------------------------------


def test_underdamped_steps_overshoot_and_settling():
    scen = step_scenario([ReferenceChange(1.0, "x", 2.0), ReferenceChange(6.0, "y", -1.5)], 12.0)
    t = np.arange(0.0, 12.0, DT)
    zx, wx, zy, wy = 0.3, 4.0, 0.5, 3.0
    x = 2.0 * second_order(t - 1.0, zx, wx)
    y = -1.5 * second_order(t - 6.0, zy, wy)
    log = make_log(t, x=x, y=y, x_ref=np.where(t >= 1.0, 2.0, 0.0),
                   y_ref=np.where(t >= 6.0, -1.5, 0.0))
    m = metrics_of(log, scen)
    sx, sy = m["steps"]
    assert (sx["axis"], sx["from"], sx["to"], sx["t"]) == ("x", 0.0, 2.0, 1.0)
    assert (sy["axis"], sy["from"], sy["to"]) == ("y", 0.0, -1.5)

    for step, zeta, wn, t1 in ((sx, zx, wx, 6.0), (sy, zy, wy, 12.0)):
        analytic = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta**2))
        over, settle = brute_force_step(step["t"], t1, step["from"], step["to"],
                                        lambda tau, z=zeta, w=wn: second_order(tau, z, w))
        assert step["overshoot_pct"] == pytest.approx(analytic, abs=0.5)
        assert step["overshoot_pct"] == pytest.approx(over, abs=0.5)
        assert step["settling_time_s"] is not None
        assert abs(step["settling_time_s"] - settle) <= 2 * DT
        assert step["window_truncated"] is False
    # The x window ends at the y change (6 s): x has settled long before.
    assert sx["settling_time_s"] < 5.0


def test_overdamped_step_has_no_overshoot_and_first_order_settling():
    scen = step_scenario([ReferenceChange(2.0, "z", -1.0)], 6.0)
    t = np.arange(0.0, 6.0, DT)
    tc = 0.2  # s
    z = np.where(t >= 2.0, -(1.0 - np.exp(-(t - 2.0) / tc)), 0.0)
    m = metrics_of(make_log(t, z=z), scen)
    (step,) = m["steps"]
    assert step["overshoot_pct"] == 0.0
    assert abs(step["settling_time_s"] - tc * math.log(50.0)) <= 2 * DT


def test_step_that_never_settles_is_null():
    scen = step_scenario([ReferenceChange(1.0, "x", 1.0)], 10.0)
    t = np.arange(0.0, 10.0, DT)
    x = np.where(t >= 1.0, 1.0 - np.cos(3.0 * (t - 1.0)), 0.0)  # undamped: zeta = 0
    (step,) = metrics_of(make_log(t, x=x, x_ref=np.where(t >= 1, 1.0, 0.0)), scen)["steps"]
    assert step["settling_time_s"] is None
    assert step["overshoot_pct"] == pytest.approx(100.0, abs=0.5)


# ---------------------------------------------------------------------------------------
# Saturation, flip, tilt, yaw, RMSE
# ---------------------------------------------------------------------------------------


def test_saturation_fraction_from_rotor_speeds_and_from_column():
    scen = step_scenario([], 1.0)
    t = np.arange(0.0, 1.0, DT)  # 1000 rows
    w3 = np.full(t.size, W_HOVER)
    w3[100:350] = W_MAX  # 250 rows at the upper limit
    w7 = np.full(t.size, W_HOVER)
    w7[300:400] = W_MIN * (1.0 + 1e-9)  # 100 rows at the lower limit, 50 overlapping w3's
    no_column = make_log(t, LOG_COLUMNS, w3=w3, w7=w7)
    m = metrics_of(no_column, scen)
    assert m["rotor_saturated_fraction"] == pytest.approx(300 / 1000)
    assert m["rotor_saturated_source"] == "rotor speeds"

    sat = np.zeros(t.size)
    sat[:100] = 2  # the simulator's count wins over the speeds
    m = metrics_of(make_log(t, w3=w3, w7=w7, saturated=sat), scen)
    assert m["rotor_saturated_fraction"] == pytest.approx(0.1)
    assert m["rotor_saturated_source"] == "saturated column"


def test_flip_detected_from_log_when_the_simulator_missed_it():
    scen = step_scenario([], 5.0)
    t = np.arange(0.0, 5.0, DT)
    phi = np.angle(np.exp(1j * 0.5 * t))  # 0.5 rad/s roll, wrapped to (-pi, pi]
    m = metrics_of(make_log(t, phi=phi), scen)
    expected_flip = t[np.flatnonzero(0.5 * t > math.pi / 2)[0]]
    assert m["outcome"]["flipped"] is True
    assert m["outcome"]["flip_source"] == "log"
    assert m["outcome"]["flip_time"] == pytest.approx(expected_flip, abs=1e-9)
    assert m["max_tilt_deg"] == pytest.approx(math.degrees(0.5 * t[-1]), abs=1e-6)

    reported = FlightOutcome(crashed=True, crash_time=4.0, crash_reason="tumbled",
                             flipped=True, flip_time=3.0)
    m = metrics_of(make_log(t, phi=phi), scen, reported)
    assert m["outcome"]["flip_time"] == 3.0 and m["outcome"]["flip_source"] == "simulator"
    assert m["outcome"]["flip_time_log"] == pytest.approx(expected_flip, abs=1e-9)
    assert m["outcome"]["crash_reason"] == "tumbled" and m["outcome"]["crash_time"] == 4.0

    level = metrics_of(make_log(t, phi=0.3 * np.sin(t)), scen)
    assert level["outcome"]["flipped"] is False and level["outcome"]["flip_time"] is None


def test_tilt_yaw_and_wrapped_psi_rmse():
    scen = step_scenario([], 2.0)
    t = np.arange(0.0, 2.0, DT)
    phi, theta = 0.2 * np.sin(t), 0.1 * np.ones(t.size)
    psi = np.full(t.size, math.pi - 0.01)
    log = make_log(t, phi=phi, theta=theta, psi=psi, psi_ref=-math.pi + 0.01)
    m = metrics_of(log, scen)
    tilt = np.degrees(np.arccos(np.cos(phi) * np.cos(theta)))
    assert m["max_tilt_deg"] == pytest.approx(tilt.max(), rel=1e-9)
    assert m["rmse_rad"]["psi"] == pytest.approx(0.02, abs=1e-9)  # the short way round
    assert m["yaw_deg"]["max"] == pytest.approx(math.degrees(math.pi - 0.01))


def test_position_rmse():
    scen = step_scenario([], 4.0)
    t = np.arange(0.0, 4.0, DT)
    log = make_log(t, x=0.3 * np.sin(2 * math.pi * t), y=0.1, z=-1.0, z_ref=-1.0)
    m = metrics_of(log, scen)
    assert m["rmse_m"]["x"] == pytest.approx(0.3 / math.sqrt(2), rel=1e-3)
    assert m["rmse_m"]["y"] == pytest.approx(0.1)
    assert m["rmse_m"]["z"] == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------------------------------
# Thrust, hover, disturbance
# ---------------------------------------------------------------------------------------


def test_hover_thrust_and_rotor_speed_in_window_before_second_change():
    scen = load_scenario()  # changes at 0 (z) and 6 s (x): hover window [5, 6)
    t = np.arange(0.0, 8.0, DT)
    thrust = np.where((t >= 5.0) & (t < 6.0), MASS * G + 0.1 * np.sin(40 * math.pi * t), 30.0)
    a, b = 2000.0, 2200.0  # rad/s, alternating rows
    w = np.where(np.arange(t.size) % 2 == 0, a, b)
    values = {f"w{k}": w for k in range(1, 9)}
    log = make_log(t, thrust=thrust, z=-1.0, **values)
    m = metrics_of(log, scen)
    assert m["thrust_N"]["hover_window_s"] == [5.0, 6.0]
    assert m["thrust_N"]["hover"] == pytest.approx(MASS * G, abs=1e-3)
    assert m["thrust_N"]["hover_expected"] == pytest.approx(MASS * G)
    assert m["hover_rotor_speed_rpm"] == pytest.approx(
        math.sqrt((a * a + b * b) / 2) / RPM, rel=1e-6)
    # SPEC §6: Table 6's mass hovers at 20,139 RPM.
    assert m["hover_rotor_speed_expected_rpm"] == pytest.approx(20139, abs=1)


def test_thrust_extremes_over_airborne_part_only():
    scen = step_scenario([ReferenceChange(0.0, "z", -1.0), ReferenceChange(24.0, "z", 0.0)], 30.0)
    t = np.arange(0.0, 30.0, DT)
    alt = np.clip(np.minimum(t - 0.5, 26.0 - t), 0.0, 1.0)  # lifts off at 0.5 s, lands at 26 s
    thrust = np.where(alt > 0.0, 12.0 + 6.0 * np.sin(t), 1.0)  # 1 N on the ground after landing
    thrust[t < 0.05] = 0.0  # motors not yet spun up
    thrust[(t >= 0.05) & (alt <= 0.0)] = 8.0  # spinning up on the ground before lift-off
    thrust[(t >= 0.1) & (t < 0.2)] = 30.0  # take-off push while still on the ground
    m = metrics_of(make_log(t, z=-alt, thrust=thrust), scen)
    landed = t[np.flatnonzero(alt > 0.05)[-1]]
    air = (t >= 0.05) & (t <= landed)
    assert m["thrust_N"]["max"] == 30.0  # counted although the vehicle was still on the ground
    assert m["thrust_N"]["min"] == pytest.approx(thrust[air].min())
    assert m["thrust_N"]["min"] == pytest.approx(6.0, abs=1e-6)  # not the 1 N after landing
    assert m["thrust_N"]["airborne_s"] == pytest.approx([0.05, landed], abs=DT / 2)


def test_disturbance_y_deviation_near_the_peak_only():
    scen = load_scenario()
    t = np.arange(0.0, 30.0, DT)
    ref = scenario_reference(scen, t)
    dev = 0.1 * np.exp(-((t - 9.3) ** 2) / 0.5) + 0.5 * np.exp(-((t - 20.0) ** 2) / 0.1)
    dist = np.array([scen.disturbance.torque(x) for x in t])
    log = make_log(t, y=ref[:, 1] + dev, y_ref=ref[:, 1], dist_phi_cmd=dist)
    d = metrics_of(log, scen)["disturbance"]
    assert d["placement"] == "command" and d["amplitude_N_m"] == 4.0
    assert d["peak_time_s"] == 9.0 and d["window_s"] == [6.0, 12.0]
    assert d["y_deviation_m"] == pytest.approx(0.1, abs=1e-6)
    assert d["y_deviation_time_s"] == pytest.approx(9.3, abs=DT)
    assert d["logged_peak_N_m"] == pytest.approx(4.0, abs=1e-6)


# ---------------------------------------------------------------------------------------
# Robustness: truncated logs, NaN cells, strict JSON
# ---------------------------------------------------------------------------------------


def test_truncated_log_gives_null_entries_after_the_crash(tmp_path: Path):
    scen = load_scenario()
    t = np.arange(0.0, 10.0, DT)
    ref = scenario_reference(scen, t)
    log = make_log(t, x=ref[:, 0], y=ref[:, 1], z=ref[:, 2], thrust=MASS * G)
    m = metrics_of(log, scen, FlightOutcome(crashed=True, crash_time=10.0,
                                            crash_reason="ground impact"))
    in_log = [s["in_log"] for s in m["steps"]]
    assert in_log == [True, True, False, False, False]
    for s in m["steps"][2:]:
        assert s["overshoot_pct"] is None and s["settling_time_s"] is None
    assert m["steps"][1]["window_truncated"] is True  # x's window [6, 12) ends at 10 s
    assert m["outcome"]["truncated"] is True and m["outcome"]["crashed"] is True
    assert m["thrust_N"]["hover"] == pytest.approx(MASS * G)
    path = tmp_path / "metrics.json"
    write_metrics(m, path)
    assert strict_loads(path.read_text())["outcome"]["crash_reason"] == "ground impact"

    short = metrics_of(make_log(np.arange(0.0, 0.5, DT)), scen)
    assert short["thrust_N"]["hover"] is None and short["hover_rotor_speed_rpm"] is None
    empty = metrics_of(make_log(np.arange(0.0)), scen)
    assert empty["rows"] == 0 and empty["max_tilt_deg"] is None
    assert all(not s["in_log"] for s in empty["steps"])
    strict_loads(json.dumps(empty, allow_nan=False))


def test_nan_columns_become_null_and_json_is_strict(tmp_path: Path):
    scen = load_scenario()
    t = np.arange(0.0, 12.0, DT)
    ref = scenario_reference(scen, t)
    nan = np.full(t.size, np.nan)
    values = {c: nan for c in COLUMNS if c.startswith(("kp_", "kv_", "ki_"))}
    values.update({c: nan for c in ("x_ref", "y_ref", "z_ref", "psi_ref", "phi_ref",
                                    "theta_ref", "thrust", "saturated", "psi")})
    log = make_log(t, x=ref[:, 0], y=ref[:, 1], z=ref[:, 2], **values)
    m = metrics_of(log, scen)
    # NaN references are filled from the scenario: the positions track it exactly.
    assert m["rmse_m"]["x"] == pytest.approx(0.0, abs=1e-12)
    assert m["rmse_rad"]["psi"] is None
    assert m["yaw_deg"] == {"min": None, "max": None}
    assert m["thrust_N"]["min"] is None and m["thrust_N"]["hover"] is None
    assert m["rotor_saturated_source"] == "rotor speeds"  # the NaN column is ignored
    path = tmp_path / "m.json"
    write_metrics(m, path)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert strict_loads(text)["rmse_rad"]["psi"] is None


def test_json_safe_converts_numpy_and_non_finite():
    out = json_safe({"a": np.float64("nan"), "b": [np.inf, np.int64(3)], 1: (np.bool_(True),),
                     "c": np.array([1.0, np.nan])})
    assert out == {"a": None, "b": [None, 3], "1": [True], "c": [1.0, None]}
    with pytest.raises(ValueError):
        strict_loads('{"a": NaN}')


# ---------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


EXPECTED_FIGURES = [
    "fig07_disturbance.png", "fig08_trajectory.png", "fig09_euler.png", "fig10_position.png",
    "fig11_rotor_speeds.png", "fig12_attitude_gains.png", "fig13_translation_gains.png",
    "fig14_thrust.png", "fig15_moments.png",
]


def paper_like_log(duration: float = 30.0) -> FlightLog:
    scen = load_scenario()
    t = np.arange(0.0, duration, DT)
    ref = scenario_reference(scen, t)
    nan = np.full(t.size, np.nan)
    gains = {c: nan for c in COLUMNS if c.startswith(("kp_", "kv_", "ki_"))}
    gains["kp_phi"] = 162.0 + 20.0 * np.sin(t)
    gains["ki_phi"] = 1.62 + 0.1 * np.sin(t)
    return make_log(
        t, x=ref[:, 0] + 0.01 * np.sin(3 * t), y=ref[:, 1], z=ref[:, 2], x_ref=ref[:, 0],
        y_ref=ref[:, 1], z_ref=ref[:, 2], thrust=MASS * G + np.sin(t),
        phi=0.05 * np.exp(-((t - 9.0) ** 2) / 2), psi=1e-4 * np.sin(t),
        dist_phi_cmd=np.array([scen.disturbance.torque(x) for x in t]),
        w1=W_HOVER + 3000 * np.sin(t), **gains,
    )


def test_figures_full_log_written(tmp_path: Path):
    from octo_sitl.report.figures import write_figures

    log = paper_like_log()
    paths = write_figures(log, load_scenario(), tmp_path / "figs", rotor_speed_min=W_MIN,
                          rotor_speed_max=W_MAX,
                          outcome=FlightOutcome(crashed=True, crash_time=25.0,
                                                crash_reason="ground impact"))
    assert [p.name for p in paths] == EXPECTED_FIGURES
    for p in paths:
        assert p.parent == tmp_path / "figs" and p.stat().st_size > 10_000
        w, h = png_size(p)
        assert 500 <= w <= 2500 and 300 <= h <= 2500


@pytest.mark.parametrize("rows", [0, 1, 1500])
def test_figures_truncated_and_nan_logs(tmp_path: Path, rows: int):
    from octo_sitl.report.figures import write_figures

    log = paper_like_log(2.0)
    log = FlightLog(log.columns, log.data[:rows].copy())
    if rows:
        log["phi"][rows // 2 :] = 2.0  # flipped half way
        log["thrust"][:] = np.nan
    paths = write_figures(log, load_scenario(), tmp_path, rotor_speed_min=W_MIN,
                          rotor_speed_max=W_MAX)
    assert [p.name for p in paths] == EXPECTED_FIGURES
    assert all(png_size(p)[0] > 300 for p in paths)


def test_envelope_keeps_single_sample_peaks():
    from octo_sitl.report.figures import MAX_PLOT_POINTS, envelope

    t = np.arange(30_000) * DT
    y = np.zeros(t.size)
    y[12_345], y[20_001], y[7] = 5.0, -3.0, np.nan
    tt, yy = envelope(t, y)
    assert tt.size <= MAX_PLOT_POINTS + 20
    assert np.nanmax(yy) == 5.0 and np.nanmin(yy) == -3.0
    assert tt[np.nanargmax(yy)] == t[12_345]
    assert np.all(np.diff(tt) >= 0)


def test_figures_do_not_load_pyplot(tmp_path: Path):
    code = (
        "import sys, numpy as np\n"
        "from pathlib import Path\n"
        "from octo_sitl.log import FlightLog, LOG_COLUMNS, EXTRA_COLUMNS\n"
        "from octo_sitl.scenario import load_scenario\n"
        "from octo_sitl.report.figures import write_figures\n"
        "c = LOG_COLUMNS + EXTRA_COLUMNS\n"
        "d = np.zeros((50, len(c))); d[:, 0] = np.arange(50) * 1e-3\n"
        f"write_figures(FlightLog(c, d), load_scenario(), Path({str(tmp_path)!r}),\n"
        "              rotor_speed_min=100.0, rotor_speed_max=3000.0)\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")])
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(list(tmp_path.glob("*.png"))) == 9


# ---------------------------------------------------------------------------------------
# The measured-vs-paper table
# ---------------------------------------------------------------------------------------


def paper_yaml() -> dict:
    return yaml.safe_load(
        resources.files("octo_sitl.data").joinpath("paper_results.yaml").read_text())


def test_paper_values_come_from_yaml_not_python():
    doc = paper_yaml()
    by_key = {e["key"]: e["paper"] for e in doc["quantities"]}
    assert by_key == {"hover_rotor_speed": 16570, "hover_thrust": 11.77, "max_thrust": 22.55,
                      "min_thrust": 5.45, "yaw_min": -0.02, "yaw_max": 0.03}
    assert all(e["note"].strip() for e in doc["quantities"])
    import octo_sitl.report.table as table

    source = Path(table.__file__).read_text()
    for number in ("16570", "16,570", "11.77", "22.55", "5.45", "0.02", "0.03"):
        assert number not in source


def test_comparison_rows_and_text_table():
    scen = load_scenario()
    t = np.arange(0.0, 30.0, DT)
    thrust = np.where((t >= 5) & (t < 6), MASS * G, 10.0 + 5.0 * np.sin(t))
    psi = np.radians(0.01) * np.sin(t)
    m = metrics_of(make_log(t, z=-1.0, thrust=thrust, psi=psi), scen)
    rows = paper_comparison(m)
    by_key = {r["key"]: r for r in rows}
    yaml_values = {e["key"]: float(e["paper"]) for e in paper_yaml()["quantities"]}
    assert {k: r["paper"] for k, r in by_key.items()} == yaml_values
    for r in rows:
        assert set(r) >= {"quantity", "paper", "measured", "unit", "note"}
    assert by_key["hover_thrust"]["measured"] == pytest.approx(MASS * G)
    assert by_key["hover_thrust"]["expected"] == pytest.approx(MASS * G)
    assert by_key["hover_rotor_speed"]["measured"] == pytest.approx(W_HOVER / RPM)
    assert by_key["max_thrust"]["measured"] == pytest.approx(m["thrust_N"]["max"])
    assert by_key["yaw_max"]["measured"] == pytest.approx(0.01, rel=1e-3)
    assert "erratum" in by_key["hover_thrust"]["note"]

    text = format_comparison(rows)
    assert "16,570" in text and "11.77" in text and "22.55" in text and "5.45" in text
    assert f"{m['thrust_N']['max']:,.2f}" in text
    assert "20,139" in text  # Table 6's hover speed is reported beside the paper's
    assert all(len(line) <= 100 for line in text.splitlines())
    assert text.splitlines()[0].split()[:3] == ["quantity", "paper", "measured"]

    crashed = paper_comparison(metrics_of(make_log(np.arange(0.0, 0.5, DT)), scen))
    crashed_text = format_comparison(crashed)
    assert {r["key"]: r["measured"] for r in crashed}["hover_thrust"] is None
    assert "n/a" in crashed_text


@pytest.mark.parametrize("profile", ["smooth", "step"])
def test_vectorised_scenario_reference_matches_scenario(profile: str):
    scen = load_scenario().with_options(profile=profile)
    t = np.linspace(-0.5, 31.0, 317)
    fast = scenario_reference(scen, t)
    slow = np.array([scen.reference(float(x))[0] for x in t])
    np.testing.assert_allclose(fast, slow, atol=1e-12)
    assert np.ptp(fast[:, 0]) == pytest.approx(1.0)  # x does move


def test_saturation_counts_the_airborne_part_only(paper_flight):
    """Rotors at their minimum while sitting on the ground (idle after touchdown) are not
    saturation: appending 2 s on the ground with every rotor at its minimum leaves the
    fraction unchanged; the same rows in the air count."""
    from octo_sitl.scenario import load_scenario

    log = paper_flight.log
    sc = load_scenario()
    base = metrics_of(log, sc)["rotor_saturated_fraction"]
    cols = list(log.columns)
    last = log.data[-1].copy()
    tail = np.repeat(last[None, :], 500, axis=0)
    tail[:, cols.index("t")] = last[cols.index("t")] + 0.004 * np.arange(1, 501)
    for k in range(1, 9):
        tail[:, cols.index(f"w{k}")] = W_MIN
    tail[:, cols.index("saturated")] = 1.0
    tail[:, cols.index("z")] = 0.0
    grounded = FlightLog(log.columns, np.vstack([log.data, tail]))
    assert metrics_of(grounded, sc)["rotor_saturated_fraction"] == pytest.approx(base, abs=1e-9)
    tail[:, cols.index("z")] = -1.0  # the same rows 1 m up: saturated
    flying = FlightLog(log.columns, np.vstack([log.data, tail]))
    assert metrics_of(flying, sc)["rotor_saturated_fraction"] > base + 0.01
