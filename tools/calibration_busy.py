"""Measure how long the calibration worker stays busy after its "calibration done" line.

PX4 v1.15 (src/modules/commander/gyro_calibration.cpp, do_gyro_calibration): the worker thread
says "[cal] calibration done: gyro", then sleeps 600 ms ("give this message enough time to
propagate") before it returns; worker_thread.cpp marks the task Finished after that, and the
commander's loop (Commander.cpp, checkWorkerThread, every COMMANDER_MONITORING_INTERVAL) resets
it to idle. Until then PREFLIGHT_CALIBRATION is TEMPORARILY_REJECTED.

This tool asks for a gyro calibration, waits for its done line, then asks again at once and
keeps asking until one is ACCEPTED (which starts the next run); the busy window is the sim time
(ATTITUDE.time_boot_ms) from the done line to that ACCEPTED, and the wall time beside it.

    .venv/bin/python tools/calibration_busy.py --autopilot px4 [--runs 5]
    .venv/bin/python tools/calibration_busy.py --autopilot octo [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "mavlink_tests"))
from pymavlink import mavutil  # noqa: E402
from real_px4 import OurSitl, Px4Sitl, find_px4_build, px4_instance  # noqa: E402

GYRO = (1, 0, 0, 0, 0, 0, 0)
ACCEPTED = 0


def measure(port: int, runs: int) -> list[tuple[float, float, int]]:
    """[(sim s, wall s, rejections)] from each done line to the next ACCEPTED."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                      source_component=190)
    assert conn.wait_heartbeat(timeout=240) is not None
    stamp = [0.0]
    beat = [0.0]

    def pump(timeout: float = 0.05):
        if time.monotonic() - beat[0] > 1.0:
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            beat[0] = time.monotonic()
        m = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT", "ATTITUDE"], blocking=True,
                            timeout=timeout)
        if m is not None and m.get_type() == "ATTITUDE":
            stamp[0] = m.time_boot_ms * 1e-3
        return m

    def command() -> int:
        conn.mav.command_long_send(conn.target_system, 1, 241, 0, *GYRO)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            m = pump()
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == 241:
                return int(m.result)
        raise RuntimeError("no COMMAND_ACK")

    out = []
    try:
        while command() != ACCEPTED:
            pass
        for _ in range(runs):
            deadline = time.monotonic() + 60
            while True:
                m = pump()
                if m is not None and m.get_type() == "STATUSTEXT" and \
                        m.text.startswith("[cal] calibration done"):
                    break
                assert time.monotonic() < deadline, "no done line"
            done_sim, done_wall, rejected = stamp[0], time.monotonic(), 0
            while command() != ACCEPTED:
                rejected += 1
            out.append((stamp[0] - done_sim, time.monotonic() - done_wall, rejected))
            print(f"busy after done: {out[-1][0] * 1e3:.0f} ms sim, {out[-1][1] * 1e3:.0f} ms "
                  f"wall, {rejected} rejected; load {os.getloadavg()[0]:.2f}", flush=True)
    finally:
        conn.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--autopilot", choices=("px4", "octo"), default="px4")
    p.add_argument("--runs", type=int, default=5)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="calibration_busy-") as tmp, px4_instance() as n:
        if a.autopilot == "px4":
            build, why = find_px4_build()
            if build is None:
                print(why, file=sys.stderr)
                return 2
            with Px4Sitl(build, Path(tmp) / "px4", n) as sitl:
                sitl.wait_console("Ready for takeoff", timeout=180)
                res = measure(sitl.api_port, a.runs)
        else:
            with OurSitl(Path(tmp) / "ours", n) as sitl:
                res = measure(sitl.api_port, a.runs)
    sims = sorted(r[0] for r in res)
    print(f"{a.autopilot}: busy after the done line over {len(res)} runs: sim "
          f"{sims[0] * 1e3:.0f}..{sims[-1] * 1e3:.0f} ms (median {sims[len(sims) // 2] * 1e3:.0f})"
          f"; rejections {[r[2] for r in res]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
