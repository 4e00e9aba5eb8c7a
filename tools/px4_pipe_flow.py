"""Measure real PX4 v1.15.4 flying the pipe on optical flow + range (issue 14): no GPS, no
motion capture; `octo-sitl px4 --world pipe` (EKF2_OF_CTRL 1, EKF2_RNG_CTRL 1, EKF2_HGT_REF 0,
EKF2_GPS_CTRL 0; the plant sends HIL_OPTICAL_FLOW and DISTANCE_SENSOR, docs/positioning.md).

The flight: EKF origin (SET_GPS_GLOBAL_ORIGIN, altitude 0), MIS_TAKEOFF_ALT 0.5 m (the pipe's
axis), arm, take off, Hold, then MAV_CMD_DO_REPOSITION at 1 m/s to 20 m along the axis and
back to the start, then land. Prints the truth's lateral error (east, the plant's log) over
the two legs, its height, how far north it got, and any contact with the pipe. A benchmark
rather than a test: it costs about a minute of real time (PX4 runs at --speed 2).

    .venv/bin/python tools/px4_pipe_flow.py [--speed 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "mavlink_tests"))  # the real-PX4 helpers of the tests

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from real_px4 import Px4Sitl, px4_instance, require_px4_build  # noqa: E402
from room_vehicle import RoomVehicle  # noqa: E402
from test_real_px4_flight import read_log  # noqa: E402

ALT = 0.5  # m, the pipe's axis above its bed
RUN_M = 20.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    run = args.out or Path(tempfile.mkdtemp(prefix="px4-pipe-"))
    shutil.rmtree(run, ignore_errors=True)
    build = require_px4_build()
    with px4_instance() as n, Px4Sitl(build, run, n,
                                      args=["--speed", f"{args.speed:g}", "--world",
                                            "pipe"]) as sitl:
        v = RoomVehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=120) is not None, sitl.tail()
            sitl.wait_console("Ready for takeoff", timeout=180)
            v.conn.mav.param_set_send(v.conn.target_system, 1, b"MIS_TAKEOFF_ALT", ALT,
                                      mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            v.take_off_to_hold(ALT)
            v.wait(lambda: abs(v.altitude - ALT) < 0.1, "the take-off altitude")
            t0 = v.t
            v.wait(lambda: v.t > t0 + 2.0, "2 s of Hold")
            marks = v.legs_along_x((RUN_M, 0.0), ALT)
            v.command(mavutil.mavlink.MAV_CMD_NAV_LAND)
            v.wait(lambda: not v.armed, "PX4 to land and disarm", 200.0)
        finally:
            v.close()
        code = sitl.stop()
    log = read_log(run / "log.csv")
    t = log["time_usec"] * 1e-6
    w = (t >= marks["go 20"]) & (t <= marks["at 0"])
    y, z, x = log["y"][w], log["z"][w], log["x"][w]
    events = (run / "events.log").read_text()
    hits = [ln for ln in events.splitlines() if " contact: " in ln or " crash: " in ln]
    print(f"PX4 in the pipe on flow + range ({args.speed:g}x real time): out in "
          f"{marks['at 20'] - marks['go 20']:.1f} s, back in {marks['at 0'] - marks['go 0']:.1f}"
          f" s; truth lateral error RMS {np.sqrt(np.mean(y * y)) * 100:.1f} cm, max "
          f"{np.abs(y).max() * 100:.1f} cm; height mean {-z.mean():.3f} m (min "
          f"{-z.max():.3f}, max {-z.min():.3f}); north max {x.max():.2f} m; contacts "
          f"{len(hits)}; PX4 exit {code}; run folder {run}")
    return 0 if code == 0 and not hits else 1


if __name__ == "__main__":
    sys.exit(main())
