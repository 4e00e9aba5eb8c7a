"""`octo-sitl stack --vehicles 2 --autopilot px4`: two real PX4 v1.15.4 SITL instances with
our airframe on one swarm plant, the room on motion capture, the companions at the attitude
level (SET_ATTITUDE_TARGET), real time (issue 15; the 4-vehicle figure is measured in
tools/bench_swarm_stack.py, not here).

PX4 v1.15 ROMFS/px4fmu_common/init.d-posix/rcS: instance i has MAV_SYS_ID i+1 and the
simulator on TCP 4560+i; init.d-posix/px4-rc.mavlink: its offboard API link sends to UDP
14540+i from 14580+i, its GCS link to 14550 from 18570+i. The instances are locked
machine-wide (real_px4.px4_instance) so that concurrent tests do not collide.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys

from test_swarm_ground_stations import instances

CLI = [sys.executable, "-m", "octo_sitl.cli"]
WALL_LIMIT = 240.0  # s, the whole command (two PX4 boots, 12 s to the start, 6 s, landing)


def _instance_ports_free(i: int) -> bool:
    """Nothing holds PX4 instance i's ports (TCP 4560+i with SO_REUSEADDR: the closed
    connections' TIME_WAIT does not count; UDP 14540+i, 14580+i, 18570+i)."""
    for kind, port in ((socket.SOCK_STREAM, 4560 + i), (socket.SOCK_DGRAM, 14540 + i),
                       (socket.SOCK_DGRAM, 14580 + i), (socket.SOCK_DGRAM, 18570 + i)):
        with socket.socket(socket.AF_INET, kind) as s:
            if kind == socket.SOCK_STREAM:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def test_two_px4_instances_fly_their_slots_in_the_room(px4_build, tmp_path):
    """Two PX4 instances, the built-in circle (2 m apart), 6 s of the paper's path: each
    vehicle within 5 cm truth RMSE (3-D) of its slot, the minimum separation at or above the
    formation's limit, no contact or collision, both armed within 0.1 s of each other and
    landed and disarmed; afterwards no process and no port of either instance is left."""
    out = tmp_path / "run"
    with instances(2) as a:
        res = subprocess.run([*CLI, "stack", "--vehicles", "2", "--autopilot", "px4",
                              "--px4-build", str(px4_build), "--instance", str(a),
                              "--world", "room", "--seed", "2", "--duration", "6",
                              "--no-figures", "--out", str(out)],
                             capture_output=True, text=True, timeout=WALL_LIMIT)
        assert res.returncode == 0, res.stdout + res.stderr
        assert all(_instance_ports_free(a + i) for i in range(2)), "a port is still held"
    sw = json.loads((out / "swarm.json").read_text())
    for v in sw["per_vehicle"]:
        assert v["slot_rmse_m"]["3d"] <= 0.05, v
        assert not v["crashed"], v
    assert sw["min_separation"]["distance_m"] >= sw["min_separation_limit_m"], sw
    assert sw["below_limit"] is None and sw["collisions"] == [] and sw["contacts"] == 0
    t0s = sw["run"]["arming_times_s"]
    assert max(t0s) - min(t0s) <= 0.1, t0s
    for i in range(2):
        comp = json.loads((out / f"vehicle-{i}" / "companion" / "metrics.json")
                          .read_text())["run"]
        assert comp["landed"] and not comp["failure"], comp
        assert comp["output"] == "attitude"
    ps = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert ps.stdout.strip() == "", f"processes left: {ps.stdout}"
