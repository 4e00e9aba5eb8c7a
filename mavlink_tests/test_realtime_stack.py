"""`octo-sitl stack --realtime` holds (issue 7, item 5): both output levels fly the paper's
scenario at wall-clock speed with a QGroundControl-like ground station attached (heartbeats
at 1 Hz wall, the full parameter list and the mission list requested, every message read):
rotors saturated < 1 % of the time, truth RMSE <= 2 cm per axis at the actuator level and
<= 5 cm at the attitude level, landed and disarmed, exit 0.

Real time means the companion's answers reach the autopilot a step or two late (a loaded
machine adds more): the gain sets are designed to tolerate two extra 4 ms steps
(docs/gain_sets.md). The same flight, repeated, is `tools/bench_realtime.py` (3 runs per case,
with and without the ground station), which reports the figures.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from bench_realtime import fly  # noqa: E402

LIMITS = {"actuators": 0.02, "attitude": 0.05}  # m truth RMSE per axis


@pytest.mark.parametrize("level", ["actuators", "attitude"])
def test_realtime_stack_with_a_ground_station(level, tmp_path):
    r = fly(level, "qgc", noise=False, px4_build=None, out=tmp_path / "stack")
    assert r["exit"] == 0, r
    assert r["gcs_params"] and r["gcs_params"] > 100, "the ground station got the parameters"
    assert r["saturated_pct"] < 1.0, r
    assert max(r["rmse_cm"]) <= 100 * LIMITS[level], r
    assert r["disarmed"], r
