"""Heavy cargo, `--payload KG[@T][:drop]` (physics/payload.py): a point mass at the centre of
gravity (a solid sphere of 5 cm for its inertia) carried from the start, picked up or dropped
at sim time T, in the in-process loop (`fly`), the PX4-facing plant (`stack` with our
autopilot, lockstep) and campaign SPECs (`payload_kg`, `payload_t_s`, `payload_drop`).

What is asserted: the hover thrust carries the extra weight (thrust ratio = mass ratio within
2 %); a drop makes the vehicle climb just after T and the change is recorded at T
(metrics.json, events.log); the compiled physics switches mass and inertia at T and
`Plant.reset` restores them; bad values are one error line, exit 2.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from octo_sitl.cli import main
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.errors import ConfigError
from octo_sitl.log import FlightLog
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.payload import Payload, parse_payload, payload_inertia

M = load_airframe().mass  # 1.772 kg (Table 6)
G = load_airframe().gravity
HOVER = {"name": "hover", "duration_s": 6.0, "initial": {"x": 0.0, "y": 0.0, "z": 0.0,
                                                        "psi": 0.0},
         "profile": "smooth", "transition_s": 2.0, "changes": [{"t_s": 0.0, "z": -1.0}],
         "disturbance": {"amplitude_N_m": 0.0, "peak_time_s": 9.0, "width_s": 1.0,
                         "placement": "off"}}


def _fly(tmp_path, name: str, *args: str) -> tuple[FlightLog, dict, str]:
    out = tmp_path / name
    code = main(["fly", "--duration", "7", "--no-figures", "--out", str(out), *args])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    return FlightLog.read_csv(out / "log.csv"), metrics["run"], str(out)


def _mean(log: FlightLog, col: str, t0: float, t1: float) -> float:
    t = log["t"]
    return float(np.mean(log[col][(t >= t0) & (t < t1)]))


def test_fly_payload_raises_hover_thrust_by_the_mass_ratio(tmp_path):
    """0.9 kg carried from the start (+51 % mass): in the hover of the paper's scenario (4-6
    s, at 1 m) the collective thrust is (m + 0.9) g, the bare vehicle's m g."""
    bare, _, _ = _fly(tmp_path, "bare")
    heavy, run, _ = _fly(tmp_path, "heavy", "--payload", "0.9")
    ratio = _mean(heavy, "thrust", 4.0, 6.0) / _mean(bare, "thrust", 4.0, 6.0)
    assert ratio == pytest.approx((M + 0.9) / M, rel=0.02)
    assert _mean(heavy, "thrust", 4.0, 6.0) == pytest.approx((M + 0.9) * G, rel=0.02)
    assert run["payload"]["mass_kg"] == 0.9 and run["payload"]["applied_time_s"] is None


def test_fly_payload_drop_climbs_after_T_and_is_recorded(tmp_path, capsys):
    """0.5 kg carried, dropped at 4 s in the hover: still before T, climbing just after it
    (NED vz < 0), thrust back to the bare vehicle's weight; metrics.json and the summary line
    say when."""
    log, run, _ = _fly(tmp_path, "drop", "--payload", "0.5@4:drop")
    assert "payload: dropped 0.5 kg at t = 4.000 s" in capsys.readouterr().out
    assert run["payload"]["applied_time_s"] == pytest.approx(4.0, abs=1e-3)
    t, vz, z = log["t"], log["vz"], log["z"]
    before, after = (t > 3.5) & (t < 4.0), (t >= 4.0) & (t < 4.5)
    assert np.max(np.abs(vz[before])) < 0.01
    assert np.min(vz[after]) < -0.05  # climbing
    assert np.min(z[after]) < np.mean(z[before]) - 0.01  # higher than it hovered
    assert _mean(log, "thrust", 3.5, 4.0) == pytest.approx((M + 0.5) * G, rel=0.02)
    assert _mean(log, "thrust", 5.0, 7.0) == pytest.approx(M * G, rel=0.02)


def test_physics_switches_mass_and_inertia_at_T_and_reset_restores():
    """The compiled physics applies the pick-up at the first physics step at or after T; the
    inertia grows by (2/5) KG r^2 on the diagonal; Plant.reset puts the bare vehicle back."""
    from octo_sitl.physics.plant import PhysicsModel, Plant

    af = load_airframe()
    model = PhysicsModel.build(af, payload=Payload(0.6, 0.05))
    plant = Plant(af, model)
    j0 = model.inertia.copy()
    assert model.params[dyn.P_MASS] == M and np.array_equal(j0, af.inertia)
    for _ in range(12):  # to 0.048 s: still bare
        plant.step(np.full(8, af.rotor_speed_min), 0.004)
    assert model.params[dyn.P_MASS] == M
    for _ in range(3):
        plant.step(np.full(8, af.rotor_speed_min), 0.004)
    assert model.params[dyn.P_MASS] == pytest.approx(M + 0.6)
    assert 0.05 - 1e-9 <= model.params[dyn.P_PAYLOAD_APPLIED_T] <= 0.051 + 1e-9
    assert math.isinf(model.params[dyn.P_PAYLOAD_T])  # done
    np.testing.assert_allclose(model.inertia, j0 + payload_inertia(0.6) * np.eye(3))
    np.testing.assert_allclose(model.inertia @ model.inertia_inv, np.eye(3), atol=1e-12)
    plant.reset()
    assert model.params[dyn.P_MASS] == M and np.array_equal(model.inertia, j0)
    assert model.params[dyn.P_PAYLOAD_T] == 0.05  # pending again


def test_payload_text_round_trips_and_bad_text_is_refused():
    for text in ("0.9", "0.9@5", "0.5@12:drop", "0.123456789@1.5"):
        assert parse_payload(str(parse_payload(text))) == parse_payload(text)
    assert parse_payload("0.5@12:drop") == Payload(0.5, 12.0, True)
    for bad in ("-1", "nan", "inf", "x", "0.5@", "0.5@-1", "0.5@3:fall", "0.5:drop", "0.5@nan"):
        with pytest.raises(ConfigError, match="payload"):
            parse_payload(bad)


@pytest.mark.parametrize("args,message", [
    (["fly", "--payload", "-1"], "mass must be a number >= 0"),
    (["fly", "--payload", "nan"], "mass must be a number >= 0"),
    (["fly", "--payload", "0.5@3:fall"], "expected KG, KG@T or KG@T:drop"),
    (["fly", "--payload", "4"], "more than 2 x the vehicle's 1.772 kg"),
    (["fly", "--payload", "0.5@40:drop"], "after the flight's end (30 s)"),
    (["plant", "--payload", "4", "--port", "0"], "more than 2 x the vehicle's"),
    (["stack", "--payload", "0.5@12:drop", "--duration", "8"], "after the flight's end (8 s)"),
])
def test_bad_payload_is_one_line_exit_2(tmp_path, capsys, args, message):
    try:
        code = main([*args, *(["--out", str(tmp_path / "out")] if args[0] != "plant"
                              else ["--log-dir", str(tmp_path / "out")])])
    except SystemExit as e:  # argparse's own error line
        code = e.code
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"octo-sitl {args[0]}: error:"), lines
    assert message in lines[0]
    assert not (tmp_path / "out").exists()


def test_stack_plant_carries_and_drops_the_payload(tmp_path):
    """`stack` (our autopilot, deterministic lockstep) hands --payload to the plant process:
    the plant's truth log shows the hover thrust of the heavier vehicle until T, the bare one
    after, and events.log says when it was dropped."""
    scenario = tmp_path / "hover.yaml"
    scenario.write_text(yaml.safe_dump(HOVER))
    out = tmp_path / "stack"
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "stack", "--out", str(out),
                        "--no-figures", "--no-noise", "--scenario", str(scenario),
                        "--payload", "0.9@5:drop"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    events = (out / "plant" / "events.log").read_text()
    line = next(x for x in events.splitlines() if "payload:" in x)
    assert "dropped 0.9 kg" in line and f"now {M:g} kg" in line
    t_drop = float(line.split("sim=")[1].split("s ")[0])
    assert t_drop == pytest.approx(5.0, abs=0.005)
    log = FlightLog.read_csv(out / "plant" / "log.csv")
    carried = _mean(log, "thrust", 4.5, 5.0)
    bare = _mean(log, "thrust", 6.5, 7.5)
    assert carried / bare == pytest.approx((M + 0.9) / M, rel=0.02)
    assert bare == pytest.approx(M * G, rel=0.01)


def _spec(tmp_path, inputs: dict) -> str:
    p = tmp_path / "spec.yaml"
    p.write_text(yaml.safe_dump({"seed": 5, "duration_s": 7.0,
                                 "inputs": {"disturbance_placement": "off",
                                            **inputs}}))
    return str(p)


def test_campaign_spec_payload_inputs_and_columns(tmp_path):
    """SPEC inputs payload_kg / payload_t_s / payload_drop are sampled per flight, go into
    results.csv, and fly: the flights that pick up 0.9 kg at 3 s sag (larger z RMSE) where the
    others do not."""
    spec = _spec(tmp_path, {"payload_kg": {"choice": [0.0, 0.9]}, "payload_t_s": 3.0,
                            "payload_drop": False, "failure_rotor": 0})
    out = tmp_path / "out"
    assert main(["campaign", spec, "--flights", "4", "--workers", "2", "--out", str(out),
                 "--no-plots"]) == 0
    with open(out / "results.csv", newline="") as f:
        rows = sorted(csv.DictReader(f), key=lambda r: int(r["flight"]))
    kg = [float(r["payload_kg"]) for r in rows]
    assert sorted(set(kg)) == [0.0, 0.9], kg  # seed 5 draws both, twice
    assert all(r["payload_t_s"] == "3" and r["payload_drop"] == "false" for r in rows)
    heavy = min(float(r["rmse_z"]) for r, k in zip(rows, kg, strict=True) if k)
    light = max(float(r["rmse_z"]) for r, k in zip(rows, kg, strict=True) if not k)
    assert heavy > 1.5 * light


@pytest.mark.parametrize("inputs,message", [
    ({"payload_kg": 10.0}, "inputs.payload_kg: 10 kg is more than 2 x"),
    ({"payload_kg": -1.0}, "inputs.payload_kg: must be a number of kg >= 0"),
    ({"payload_kg": 0.5, "payload_t_s": 9.0, "payload_drop": True},
     "inputs.payload_t_s: 9 s is after the flight's end (7 s)"),
    ({"payload_kg": 0.5, "payload_drop": True}, "inputs.payload_t_s: a drop"),
    ({"payload_drop": "yes"}, "inputs.payload_drop: must be true or false"),
])
def test_campaign_bad_payload_input_is_one_line_exit_2(tmp_path, capsys, inputs, message):
    out = tmp_path / "out"
    assert main(["campaign", _spec(tmp_path, inputs), "--flights", "2",
                 "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert not out.exists()
