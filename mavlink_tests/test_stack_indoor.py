"""`stack` with our autopilot in a world without GPS gives it the EKF2 settings PX4 gets there
(cli/stack.py `_write_indoor_params`, docs/positioning.md): motion capture in the room,
optical flow + range in the pipe (it used to send GPS fixes into the pipe, `--gps always`)."""

from __future__ import annotations

import json

from octo_sitl.cli.stack import _write_indoor_params
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.physics.world import load_world
from octo_sitl.px4.airframe_files import ekf2_flow_params, ekf2_mocap_params


def test_room_gets_the_mocap_settings_and_the_pipe_the_flow_settings(tmp_path):
    af = load_airframe()
    room, pipe = tmp_path / "room.json", tmp_path / "pipe.json"
    _write_indoor_params(room, af, load_world("room"), None)
    _write_indoor_params(pipe, af, load_world("pipe"), None)
    r, p = json.loads(room.read_text()), json.loads(pipe.read_text())
    assert r["EKF2_EV_CTRL"] == ekf2_mocap_params(af)["EKF2_EV_CTRL"] != 0
    assert r["EKF2_GPS_CTRL"] == 0 and r.get("EKF2_OF_CTRL", 0) == 0
    assert p == ekf2_flow_params(af)  # every one of PX4's flow settings, ours honours all
    assert p["EKF2_OF_CTRL"] == 1 and p["EKF2_RNG_CTRL"] == 1 and p["EKF2_GPS_CTRL"] == 0
    assert p["EKF2_EV_CTRL"] == 0 and p["SYS_HAS_GPS"] == 0
