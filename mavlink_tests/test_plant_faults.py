"""Rotor faults and Dryden gusts in the PX4-facing plant: `octo-sitl stack --rotor-failure
... --wind-model dryden` passes them to the plant process, whose truth log shows the rotor's
health and whose vehicle feels the gusts (real processes on 127.0.0.1, bounded timeouts)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from octo_sitl.log import FlightLog

CLI = [sys.executable, "-m", "octo_sitl.cli"]
WALL_LIMIT = 240.0  # s, one short stack run on a loaded 2-core machine


def _stack(out, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "stack", "--out", str(out), "--no-figures", "--no-noise",
                           "--duration", "10", *args],
                          capture_output=True, text=True, timeout=WALL_LIMIT)


def test_stack_plant_injects_the_rotor_fault_and_the_gusts(tmp_path):
    calm = _stack(tmp_path / "calm")
    assert calm.returncode == 0, calm.stderr
    r = _stack(tmp_path / "gusty", "--rotor-failure", "3@7:0.7", "--wind-model", "dryden",
               "--gust-intensity", "moderate", "--wind", "0", "3", "0", "--seed", "4")
    assert r.returncode == 0, r.stderr
    log = FlightLog.read_csv(tmp_path / "gusty" / "plant" / "log.csv")
    t, h3 = log["t"], log["health3"]
    assert np.all(h3[t < 6.99] == 1.0) and np.all(h3[t > 7.01] == 0.7)
    assert np.all(log["health1"] == 1.0)
    base = FlightLog.read_csv(tmp_path / "calm" / "plant" / "log.csv")
    n = min(len(base), len(log))
    # The mean wind from the west pushes the vehicle east; the gusts move it around.
    assert np.max(np.abs(log["y"][:n] - base["y"][:n])) > 0.02
    assert np.all(base["health3"] == 1.0)


def test_plant_bad_rotor_failure_is_one_line_exit_2():
    r = subprocess.run([*CLI, "plant", "--rotor-failure", "0@1"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "rotor" in r.stderr
