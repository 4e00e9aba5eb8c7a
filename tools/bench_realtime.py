"""Real-time robustness of the stacks: `octo-sitl stack --realtime` run after run.

For each output level (actuators, attitude) and each ground-station case (none; a
QGroundControl-like client on the GCS port: HEARTBEAT at 1 Hz of wall time, the full
parameter list and the mission list requested, every message read), fly the paper's scenario
`--runs` times and print per run: exit code, rotors saturated (% of the time), truth RMSE per
axis (cm), whether it ended disarmed on the ground. `--autopilot px4 --px4-build DIR` adds
the same flights through real PX4 (attitude level).

    .venv/bin/python tools/bench_realtime.py [--runs 3] [--noise] [--levels actuators,attitude]
                                             [--gcs none,qgc] [--px4-build DIR]

Prints the machine load (the flights are real time: a loaded machine delays the companion's
answers, which is what this measures).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "octo_sitl.cli"]


class GroundStation(threading.Thread):
    """A QGC-like client on a UDP port: heartbeats at 1 Hz (wall), PARAM_REQUEST_LIST and
    MISSION_REQUEST_LIST once the autopilot is heard, reads everything until stopped."""

    def __init__(self) -> None:
        super().__init__(daemon=True, name="ground-station")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.stop = threading.Event()
        self.received = 0
        self.params = 0

    def run(self) -> None:
        peer = None
        next_hb = 0.0
        asked = False
        while not self.stop.is_set():
            now = time.monotonic()
            if peer is not None and now >= next_hb:
                self.sock.sendto(mavlink.MAVLink_heartbeat_message(
                    6, 8, 0, 0, 4, 3).pack(self.mav), peer)
                next_hb = now + 1.0
                if not asked:
                    asked = True
                    self.sock.sendto(mavlink.MAVLink_param_request_list_message(
                        1, 1).pack(self.mav), peer)
                    self.sock.sendto(mavlink.MAVLink_mission_request_list_message(
                        1, 1, 0).pack(self.mav), peer)
            try:
                data, addr = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            peer = addr
            for msg in self.mav.parse_buffer(data) or []:
                self.received += 1
                if msg.get_type() == "PARAM_VALUE":
                    self.params += 1
        self.sock.close()


def fly(level: str, gcs: str, noise: bool, px4_build: str | None,
        out: Path | None = None) -> dict:
    """One `stack --realtime` (or `--autopilot px4`) flight; its figures as a dict."""
    out = out or Path(tempfile.mkdtemp(prefix="bench-rt-")) / "stack"
    argv = [*CLI, "stack", "--no-figures", "--out", str(out), "--output", level]
    argv += [] if noise else ["--no-noise"]
    argv += ["--autopilot", "px4", "--px4-build", px4_build] if px4_build else ["--realtime"]
    station = None
    if gcs == "qgc" and not px4_build:
        station = GroundStation()
        station.start()
        argv += ["--gcs-port", str(station.port)]
    wall0 = time.perf_counter()
    res = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - wall0
    if station is not None:
        station.stop.set()
        station.join(5.0)
    row = {"level": level, "gcs": gcs, "autopilot": "px4" if px4_build else "octo",
           "exit": res.returncode, "wall_s": wall, "out": str(out)}
    try:
        m = json.loads((out / "metrics.json").read_text())
        row["saturated_pct"] = 100.0 * (m.get("rotor_saturated_fraction") or 0.0)
        row["rmse_cm"] = [100.0 * m["rmse_m"][a] for a in "xyz"]
    except (OSError, KeyError, ValueError, TypeError):
        row["saturated_pct"], row["rmse_cm"] = float("nan"), [float("nan")] * 3
    text = (out / "companion.out").read_text() if (out / "companion.out").exists() else ""
    row["disarmed"] = "companion: disarmed" in text
    row["gcs_params"] = station.params if station is not None else None
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--noise", action="store_true", help="default sensor noise (else none)")
    ap.add_argument("--levels", default="actuators,attitude")
    ap.add_argument("--gcs", default="none,qgc")
    ap.add_argument("--px4-build", help="also fly through real PX4 (attitude level)")
    args = ap.parse_args()
    cases = [("octo", level, gcs) for level in args.levels.split(",")
             for gcs in args.gcs.split(",")]
    if args.px4_build:
        cases.append(("px4", "attitude", "none"))
    print(f"load average at start: {os.getloadavg()[0]:.2f}; noise {'on' if args.noise else 'off'}")
    print(f"{'autopilot':9} {'level':9} {'gcs':4} {'run':3} {'exit':4} {'sat %':>6} "
          f"{'rmse x':>6} {'rmse y':>6} {'rmse z':>6} {'disarmed':8} {'wall s':>6} gcs params")
    passed = total = 0
    for autopilot, level, gcs in cases:
        for run in range(1, args.runs + 1):
            r = fly(level, gcs, args.noise, args.px4_build if autopilot == "px4" else None)
            x, y, z = r["rmse_cm"]
            limit = 2.0 if level == "actuators" else 5.0
            ok = (r["exit"] == 0 and r["saturated_pct"] < 1.0 and max(x, y, z) <= limit
                  and r["disarmed"])
            passed += ok
            total += 1
            print(f"{autopilot:9} {level:9} {gcs:4} {run:3} {r['exit']:4} "
                  f"{r['saturated_pct']:6.2f} {x:6.2f} {y:6.2f} {z:6.2f} "
                  f"{str(r['disarmed']):8} {r['wall_s']:6.1f} {r['gcs_params'] or '-':>10}"
                  f"{'' if ok else '  FAIL'}",
                  flush=True)
    print(f"{passed} of {total} runs within the figures (saturated < 1 %, RMSE <= 2 cm "
          f"actuators / 5 cm attitude, disarmed); load average at end: "
          f"{os.getloadavg()[0]:.2f}")
    return 0 if passed == total else 1


if __name__ == "__main__":
    sys.exit(main())
