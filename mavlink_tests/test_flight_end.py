"""The end of a companion flight is safe (issue 7, item 6), on the loopback stack.

A scenario cut short leaves the vehicle in the air at 1 m. The companion then must not send
zero motors or zero thrust to the armed vehicle, nor force a disarm: it asks for AUTO.LAND,
keeps flying its controller while the autopilot is still in OFFBOARD, and disarms only after
the autopilot's land detector reports ON_GROUND (the autopilot usually disarms by itself
first, as PX4 does after COM_DISARM_LAND).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from octo_sitl.log import FlightLog

CLI = [sys.executable, "-m", "octo_sitl.cli"]
WALL_LIMIT = 240.0


def _stack(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "stack", "--out", str(out), "--no-figures", "--no-noise",
                           *args], capture_output=True, text=True, timeout=WALL_LIMIT)


@pytest.mark.parametrize("output", ["actuators", "attitude"])
def test_flight_ending_in_the_air_lands_and_disarms(tmp_path, output):
    res = _stack(tmp_path / "s", "--duration", "10", "--output", output)
    assert res.returncode == 0, res.stdout + res.stderr
    text = (tmp_path / "s" / "companion.out").read_text()
    assert "landing (AUTO.LAND)" in text and "disarmed" in text, text
    assert "force" not in text
    truth = FlightLog.read_csv(tmp_path / "s" / "plant" / "log.csv")
    armed = truth["armed"] > 0.5
    alt = -truth["z"]
    motors = np.column_stack([truth[f"c{k}"] for k in range(1, 9)])
    # in the air (above 5 cm) and armed, the rotors never all go to zero
    airborne = armed & (alt > 0.05)
    assert airborne.any()
    assert (motors[airborne].max(axis=1) > 0.05).all()
    # the vehicle came down gently and ended disarmed on the ground
    assert not armed[-1] and alt[-1] < 0.05
    first_ground = np.argmax((alt < 0.02) & (np.arange(len(alt)) > np.argmax(airborne)))
    assert abs(truth["vz"][max(0, first_ground - 5):first_ground + 1]).max() < 1.0
    events = (tmp_path / "s" / "plant" / "events.log").read_text()
    assert "crash" not in events
    # disarmed only once on the ground: the last armed row is on the ground
    last_armed = np.flatnonzero(armed)[-1]
    assert alt[last_armed] < 0.05


def test_body_disturbance_is_refused_and_the_attitude_level_says_it_drops_it(tmp_path):
    """The companion cannot put a torque into the plant's body: `--disturbance body` is a
    one-line error (exit 2) before anything flies, not a flight without disturbance; at the
    attitude level the command-placed disturbance cannot be applied (the autopilot computes
    the torques), which the companion says and metrics.json records."""
    res = _stack(tmp_path / "s", "--disturbance", "body", "--duration", "2")
    assert res.returncode != 0
    out = (tmp_path / "s" / "companion.out").read_text()
    assert "--disturbance body: the companion cannot" in out
    assert out.count("error") == 1 and "Traceback" not in out
    res = _stack(tmp_path / "a", "--output", "attitude", "--duration", "4")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "not applied in this flight" in (tmp_path / "a" / "companion.out").read_text()
    run = json.loads((tmp_path / "a" / "companion" / "metrics.json").read_text())["run"]
    assert run["disturbance_applied"] is False


def test_truth_log_starts_where_the_vehicle_stood_whatever_the_estimate_frame(tmp_path):
    """PX4's local frame can start a metre off (seen: z +1.16 m at arming): the stack's truth
    log is referred to the truth at arming, not to the autopilot's estimate of it. Re-merging
    a real run with its recorded estimate origin moved by 1 m changes nothing."""
    import argparse

    from octo_sitl.cli.common import load_flight
    from octo_sitl.cli.stack import _merge_truth

    out = tmp_path / "s"
    res = _stack(out, "--duration", "4")
    assert res.returncode == 0, res.stdout + res.stderr
    before = (out / "log.csv").read_bytes()
    meta_path = out / "companion" / "metrics.json"
    meta = json.loads(meta_path.read_text())
    meta["run"]["origin_m"][2] += 1.0
    meta_path.write_text(json.dumps(meta))
    args = argparse.Namespace(airframe=None, scenario=None, duration=4.0, steps=False,
                              disturbance=None, gain_set=None, fixed_gains=False,
                              no_figures=True)
    assert _merge_truth(out, args, load_flight(args)[:2]) == 0
    assert (out / "log.csv").read_bytes() == before
    truth = FlightLog.read_csv(out / "log.csv")
    assert abs(truth["z"][0]) < 0.01 and -truth["z"].min() > 0.8
