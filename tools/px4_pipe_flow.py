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

from real_px4 import Px4Sitl, px4_instance, require_px4_build  # noqa: E402
from room_vehicle import RoomVehicle, fly_pipe, pipe_figures  # noqa: E402
from test_real_px4_flight import read_log  # noqa: E402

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
            marks = fly_pipe(v, RUN_M)
        finally:
            v.close()
        code = sitl.stop()
    f = pipe_figures(read_log(run / "log.csv"), (run / "events.log").read_text(), marks, RUN_M)
    hits = f["hits"]
    print(f"PX4 in the pipe on flow + range ({args.speed:g}x real time): out in "
          f"{f['out_s']:.1f} s, back in {f['back_s']:.1f} s; truth lateral error RMS "
          f"{f['lateral_rms'] * 100:.1f} cm, max {f['lateral_max'] * 100:.1f} cm; height mean "
          f"{f['height_mean']:.3f} m (min {f['height_min']:.3f}, max {f['height_max']:.3f}); "
          f"north max {f['north_max']:.2f} m; contacts {len(hits)}; PX4 exit {code}; run "
          f"folder {run}")
    return 0 if code == 0 and not hits else 1


if __name__ == "__main__":
    sys.exit(main())
