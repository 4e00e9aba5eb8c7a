"""`octo-sitl stack --autopilot px4`: plant + real PX4 v1.15.4 (our airframe) + the companion
at the attitude level (SET_ATTITUDE_TARGET), at real time, one run folder (issue 7, item 3).

Needs the PX4 build (real_px4.py; mandatory in CI). One flight of the paper's scenario, about
45 s of wall time.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from real_px4 import px4_instance

from octo_sitl.log import FlightLog

CLI = [sys.executable, "-m", "octo_sitl.cli"]


def test_stack_with_real_px4_flies_lands_and_writes_the_run_folder(px4_build, tmp_path):
    out = tmp_path / "stack"
    with px4_instance() as n:
        res = subprocess.run([*CLI, "stack", "--autopilot", "px4", "--px4-build", str(px4_build),
                              "--instance", str(n), "--no-noise", "--no-figures", "--out",
                              str(out)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"instance {n}" in res.stdout and "companion output attitude" in res.stdout
    # the run folder of `stack`, with PX4's own flight log
    for rel in ("log.csv", "metrics.json", "plant/log.csv", "plant/events.log",
                "companion/log.csv", "px4/px4.log", "px4.ulg"):
        assert (out / rel).is_file(), rel
    assert (out / "px4.ulg").read_bytes()[:7] == b"ULog\x01\x12\x35"
    companion = (out / "companion.out").read_text()
    assert "OFFBOARD" in companion and "disarmed" in companion
    console = (out / "px4" / "px4.log").read_text()
    assert "Armed by external command" in console and "Disarmed" in console.replace(
        "disarmed", "Disarmed")
    assert "failsafe" not in console.lower(), console
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["state_source"].startswith("plant truth")
    truth = FlightLog.read_csv(out / "plant" / "log.csv")
    assert truth["armed"].max() == 1 and truth["armed"][-1] == 0
    assert -truth["z"].min() > 0.8  # it flew the scenario's 1 m climb
    assert "crash" not in (out / "plant" / "events.log").read_text()
    rmse = metrics["rmse_m"]
    assert all(np.isfinite(rmse[a]) for a in "xyz")
