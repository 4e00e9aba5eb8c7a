"""MAVSDK-Python's published examples, unchanged, fly real PX4 v1.15.4 and our autopilot alike.

One example of each behaviour class (the full table: `python tools/mavsdk_examples.py`):
- information: `firmware_version` (AUTOPILOT_VERSION on request);
- action: `takeoff_and_land` (arm, MAV_CMD_NAV_TAKEOFF to MIS_TAKEOFF_ALT, land, auto-disarm);
- offboard: `offboard_position_ned` (position setpoints, a turn to yaw 180 deg and a descent to
  the ground at that heading: the case where our attitude estimate once diverged and the
  vehicle tipped over).
Each runs as the examples' README says a user runs them: the gRPC MAVSDK-Python (`mavsdk<4`,
in its own venv, mavlink_tests/mavsdk_examples.py), a fresh vehicle each, at real time (the
examples sleep on the wall clock), on a free PX4 instance (only the connection string moves to
14540+N). What counts is compared between PX4 and ours: what the script was answered and
where the vehicle went.
"""

from __future__ import annotations

import numpy as np
import pytest
from mavsdk_examples import find_examples, fly_one, grpc_python
from real_px4 import px4_instance, require

AGAINST = ("px4", "ours")


@pytest.fixture(scope="module")
def grpc() -> object:
    require(*find_examples())  # a clone away from ../shared: skip (CI: fail) with the reason
    try:
        return grpc_python()
    except Exception as e:  # noqa: BLE001 - pip could not install mavsdk<4 here
        pytest.fail(f"could not make the gRPC MAVSDK-Python venv: {e}", pytrace=False)


def _fly(name: str, against: str, request, grpc, tmp_path, bound: float,
         after: float = 30.0) -> dict:
    build = request.getfixturevalue("px4_build") if against == "px4" else None
    with px4_instance() as n:
        r = fly_one(name, against, build, grpc, tmp_path / against, bound=bound, instance=n,
                    after=after)
    print(f"{name} on {against}: {r}")
    return r


@pytest.mark.parametrize("against", AGAINST)
def test_firmware_version_example(against, request, grpc, tmp_path):
    """Both answer AUTOPILOT_VERSION as PX4 v1.15 (flight_sw 1.15.x)."""
    r = _fly("firmware_version", against, request, grpc, tmp_path, 60)
    assert r["exit"] == 0, r
    assert "flight_sw_major: 1, flight_sw_minor: 15" in r["last"], r


@pytest.mark.parametrize("against", AGAINST)
def test_takeoff_and_land_example(against, request, grpc, tmp_path):
    """Takes off to MIS_TAKEOFF_ALT (2.5 m), lands where it took off, disarms by itself."""
    r = _fly("takeoff_and_land", against, request, grpc, tmp_path, 120)
    assert r["exit"] == 0, r
    assert 2.0 < r["max_alt_m"] < 3.5, r
    assert r["max_dist_m"] < 0.5 and r["crashes"] == 0, r
    assert r["armed_at_end"] is False and "AUTO_LAND" in r["modes"], r


@pytest.mark.parametrize("against", AGAINST)
def test_offboard_position_ned_example(against, request, grpc, tmp_path):
    """Flies the four legs ((0,0,-5), (5,0,-5) yaw 90, (5,10,-5), (0,10,0) yaw 180): passes
    each target, descends toward (0, 10) at yaw 180 and ends in Hold, upright, no crash: no
    skid, no tip-over after the turn to 180 deg (ours once rolled its estimate to -98 deg on
    the ground there). The legs are wall-clock sleeps, so how far the last descent got when
    the script stops depends on the machine's load: judged on the path, not the end point."""
    r = _fly("offboard_position_ned", against, request, grpc, tmp_path, 150, after=3.0)
    assert r["exit"] == 0, r
    assert "OFFBOARD" in r["modes"] and r["modes"][-1] == "AUTO_LOITER", r
    assert 4.5 < r["max_alt_m"] < 7.0, r
    log = (tmp_path / against / "px4" / "log.csv" if against == "px4"
           else tmp_path / against / "ours" / "plant" / "log.csv")
    with open(log) as f:
        cols = f.readline().strip().split(",")
    xyz = np.loadtxt(log, delimiter=",", skiprows=1,
                     usecols=[cols.index(c) for c in ("x", "y", "z")], ndmin=2)
    # within 1.5 m of each target: the next target comes after a wall-clock sleep too, and
    # real PX4 on the fresh-clone suite passed (5, 0, -5) at 1.11 m once (48.6 deg tilt)
    for target in ((0.0, 0.0, -5.0), (5.0, 0.0, -5.0), (5.0, 10.0, -5.0)):
        assert np.linalg.norm(xyz - target, axis=1).min() < 1.5, (target, r)
    north, east, down = r["final_ned_m"]
    assert abs(north) < 1.5 and abs(east - 10.0) < 1.5 and down > -3.0, r
    assert r["max_tilt_deg"] < 60.0 and r["crashes"] == 0, r  # PX4 pitches ~49 deg on leg 3
