"""Measure real PX4 v1.15.4 flying the pipe on optical flow + range (issue 14): no GPS, no
motion capture; `octo-sitl px4 --world pipe` (EKF2_OF_CTRL 1, EKF2_RNG_CTRL 1, EKF2_HGT_REF 0,
EKF2_GPS_CTRL 0; the plant sends HIL_OPTICAL_FLOW and DISTANCE_SENSOR, docs/positioning.md).

The flight: EKF origin (SET_GPS_GLOBAL_ORIGIN, altitude 0), MIS_TAKEOFF_ALT 0.5 m (the pipe's
axis), arm, take off, Hold, then MAV_CMD_DO_REPOSITION at 1 m/s to 20 m along the axis and
back to the start, then land. Prints the truth's lateral error (east, the plant's log) over
the two legs, its height, how far north it got, and any contact with the pipe. A benchmark
rather than a test: it costs about a minute of real time (PX4 runs at --speed 2).

`--autopilot ours` flies our autopilot (`octo-sitl plant` + `octo-sitl autopilot`, as
mavlink_tests/test_autopilot_flow.py does: PX4's flow settings, `ours_flow_params`, with
MPC_XY_VEL_MAX 1 m/s since ours does not honour DO_REPOSITION's ground speed) the same way;
`--speed 0` there is lockstep as fast as the machine goes. `--length` changes the run.

    .venv/bin/python tools/px4_pipe_flow.py [--autopilot px4|ours] [--speed 2] [--length 20]
        [--seed N] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "mavlink_tests"))  # the real-PX4 helpers of the tests

from real_px4 import OurSitl, Px4Sitl, px4_instance, require_px4_build  # noqa: E402
from room_vehicle import RoomVehicle, fly_pipe, pipe_figures  # noqa: E402
from test_real_px4_flight import read_log  # noqa: E402

from octo_sitl.control.airframe_tables import load_airframe  # noqa: E402
from octo_sitl.px4.airframe_files import ours_flow_params  # noqa: E402

RUN_M = 20.0


def fly_px4(run: Path, speed: float, run_m: float, seed: int | None) -> tuple[dict, int, Path]:
    """Real PX4 (`octo-sitl px4 --world pipe`): the legs' marks, PX4's exit code, the log dir."""
    build = require_px4_build()
    seeded = [] if seed is None else ["--seed", str(seed)]
    with px4_instance() as n, Px4Sitl(build, run, n,
                                      args=["--speed", f"{speed:g}", "--world", "pipe",
                                            *seeded]) as sitl:
        v = RoomVehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=120) is not None, sitl.tail()
            sitl.wait_console("Ready for takeoff", timeout=180)
            marks = fly_pipe(v, run_m)
        finally:
            v.close()
        code = sitl.stop()
    return marks, code, run


def fly_ours(run: Path, speed: float, run_m: float, seed: int | None
             ) -> tuple[dict, int, Path]:
    """Our autopilot on the plant (`octo-sitl plant --world pipe`): marks, exit code (0 when
    both processes exit 0), the plant's log dir."""
    run.mkdir(parents=True, exist_ok=True)
    params = {**ours_flow_params(load_airframe()), "MPC_XY_VEL_MAX": 1.0}
    (run / "params.json").write_text(json.dumps(params))
    seeded = [] if seed is None else ["--seed", str(seed)]
    with px4_instance() as n, OurSitl(run, n, plant_args=["--world", "pipe", "--speed",
                                                          f"{speed:g}", *seeded]) as sitl:
        v = RoomVehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=300) is not None, sitl.tail()
            v.wait(lambda: v.local_count > 10, "LOCAL_POSITION_NED")
            marks = fly_pipe(v, run_m)
        finally:
            v.close()
        codes = sitl.stop()
    return marks, 0 if codes == [0, 0] else 1, run / "plant"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--autopilot", choices=("px4", "ours"), default="px4")
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--length", type=float, default=RUN_M, help="m along the axis (20)")
    ap.add_argument("--seed", type=int, help="the plant's sensor noise seed (its default: 1)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    run = args.out or Path(tempfile.mkdtemp(prefix="px4-pipe-"))
    shutil.rmtree(run, ignore_errors=True)
    fly = fly_px4 if args.autopilot == "px4" else fly_ours
    marks, code, logs = fly(run, args.speed, args.length, args.seed)
    f = pipe_figures(read_log(logs / "log.csv"), (logs / "events.log").read_text(), marks,
                     args.length)
    hits = f["hits"]
    who = "PX4" if args.autopilot == "px4" else "ours"
    print(f"{who} in the pipe on flow + range, {args.length:g} m ({args.speed:g}x real time): "
          f"out in "
          f"{f['out_s']:.1f} s, back in {f['back_s']:.1f} s; truth lateral error RMS "
          f"{f['lateral_rms'] * 100:.1f} cm, max {f['lateral_max'] * 100:.1f} cm; height mean "
          f"{f['height_mean']:.3f} m (min {f['height_min']:.3f}, max {f['height_max']:.3f}); "
          f"north max {f['north_max']:.2f} m; contacts {len(hits)}; exit {code}; run "
          f"folder {run}")
    return 0 if code == 0 and not hits else 1


if __name__ == "__main__":
    sys.exit(main())
