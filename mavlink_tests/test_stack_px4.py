"""The companion at the attitude level through real PX4 v1.15.4 and through our autopilot
(issue 7, items 1, 3 and 4), at real time, `--no-noise`.

- `octo-sitl stack --autopilot px4 --extra-latency 0.02`: plant + real PX4 (our generated
  airframe) + the companion (SET_ATTITUDE_TARGET, gain set px4_attitude) with 20 ms of extra
  latency on every setpoint, one run folder with PX4's .ulg; the paper's scenario (SPEC §6)
  is tracked within `RMSE_LIMIT` per axis (plant truth), lands, PX4 disarms, no failsafe, no
  sensor reported stale.
- `octo-sitl stack --realtime --output attitude`: the same through our autopilot, whose
  attitude level runs PX4's own attitude and rate control law with the airframe's MC_* values;
  its truth trajectory matches the real PX4 one within `SAME_LIMIT` RMS per axis.

Needs the PX4 build (real_px4.py; mandatory in CI). Two flights of about 45 s wall each.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from real_px4 import px4_instance

from octo_sitl.log import FlightLog

CLI = [sys.executable, "-m", "octo_sitl.cli"]
RMSE_LIMIT = 0.05  # m per axis, truth vs reference (issue 7 item 1, no noise)
SAME_LIMIT = 0.02  # m RMS per axis, our autopilot vs real PX4 (issue 7 item 4)
LATENCY = "0.02"  # s of extra setpoint latency the gain set must tolerate (issue 7 item 1)


def _stack(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "stack", "--no-noise", "--no-figures", "--out", str(out),
                           *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def px4_flight(px4_build, tmp_path_factory):
    out = tmp_path_factory.mktemp("px4") / "stack"
    with px4_instance() as n:
        res = _stack(out, "--autopilot", "px4", "--px4-build", str(px4_build), "--instance",
                     str(n), "--extra-latency", LATENCY)
    return n, out, res


@pytest.fixture(scope="module")
def our_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("ours") / "stack"
    return out, _stack(out, "--realtime", "--output", "attitude", "--extra-latency", LATENCY)


def test_stack_with_real_px4_flies_lands_and_writes_the_run_folder(px4_flight):
    n, out, res = px4_flight
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"instance {n}" in res.stdout and "companion output attitude" in res.stdout
    for rel in ("log.csv", "metrics.json", "plant/log.csv", "plant/events.log",
                "companion/log.csv", "px4/px4.log", "px4.ulg"):
        assert (out / rel).is_file(), rel
    assert (out / "px4.ulg").read_bytes()[:7] == b"ULog\x01\x12\x35"
    companion = (out / "companion.out").read_text()
    assert "OFFBOARD" in companion and "disarmed" in companion
    assert "gain set 'px4_attitude'" in companion
    console = (out / "px4" / "px4.log").read_text()
    assert "Armed by external command" in console
    assert "failsafe" not in console.lower(), console
    assert "STALE" not in console, "a clean sensor repeated a value (PX4's DataValidator)"
    truth = FlightLog.read_csv(out / "plant" / "log.csv")
    assert truth["armed"].max() == 1 and truth["armed"][-1] == 0
    assert -truth["z"].min() > 0.8  # it flew the scenario's 1 m climb
    assert "crash" not in (out / "plant" / "events.log").read_text()


def test_companion_through_real_px4_tracks_the_paper_scenario(px4_flight):
    _, out, res = px4_flight
    assert res.returncode == 0, res.stdout + res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["state_source"].startswith("plant truth")
    rmse = metrics["rmse_m"]
    print(f"companion through real PX4, truth RMSE (cm): "
          f"{ {a: round(100 * rmse[a], 2) for a in 'xyz'} }")
    assert max(rmse[a] for a in "xyz") <= RMSE_LIMIT, rmse


def test_our_autopilot_flies_the_companion_like_real_px4(px4_flight, our_flight):
    _, px4_out, px4_res = px4_flight
    our_out, our_res = our_flight
    assert px4_res.returncode == 0, px4_res.stdout + px4_res.stderr
    assert our_res.returncode == 0, our_res.stdout + our_res.stderr
    px4 = FlightLog.read_csv(px4_out / "log.csv")  # truth on the scenario clock
    ours = FlightLog.read_csv(our_out / "log.csv")
    t = np.arange(0.0, min(px4["t"][-1], ours["t"][-1]), 0.01)
    diff = {a: np.sqrt(np.mean((np.interp(t, px4["t"], px4[a])
                                - np.interp(t, ours["t"], ours[a])) ** 2)) for a in "xyz"}
    print(f"ours vs real PX4, truth RMS per axis (cm): "
          f"{ {a: round(100 * float(v), 2) for a, v in diff.items()} }")
    assert max(diff.values()) <= SAME_LIMIT, diff
