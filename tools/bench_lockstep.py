"""Benchmark: lockstep steps per second of our plant with our autopilot and with the real PX4
v1.15.4 SITL, side by side (same plant, same machine, one after the other).

    .venv/bin/python tools/bench_lockstep.py [--seconds 8] [--px4-build DIR] [--no-px4]
        [--runs 1]

For each autopilot it starts the plant at --speed 0 (as fast as lockstep allows) with the
autopilot (ours: `octo-sitl plant` + `octo-sitl autopilot`; PX4: `octo-sitl px4`), listens on
the autopilot's API link (UDP, the same "onboard" streams for both), waits until it is ready
to arm, and measures sim time (ATTITUDE.time_boot_ms) against wall time over --seconds of
wall clock twice: disarmed on the ground, then armed and hovering after a NAV_TAKEOFF. One
lockstep step is 4 ms of sim time. The machine's load average is printed before and after.
The PX4 build: --px4-build, else the one the tests use (.px4/px4-sitl-*, unpacked from
../shared/px4 by mavlink_tests/real_px4.py).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "octo_sitl.cli"]
STEP_S = 0.004
READY_TIMEOUT = 180.0  # s wall


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def _group(argv: list[str], log: Path):
    """A child in its own process group; SIGINT, then SIGKILL to the group at the end."""
    f = open(log, "w")  # noqa: SIM115
    p = subprocess.Popen(argv, cwd=REPO, stdout=f, stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        yield p
    finally:
        for sig, wait in ((signal.SIGINT, 20.0), (signal.SIGKILL, 10.0)):
            if p.poll() is not None:
                break
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                break
            try:
                p.wait(wait)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        f.close()


class Probe:
    """A listener on an autopilot's API link: its sim clock and state."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                               source_component=191)
        self.sim_ms = 0
        self.alt = 0.0
        self.ready = False
        self.armed = False
        self.sysid = 0

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            kind = m.get_type()
            if kind == "ATTITUDE":
                self.sim_ms = max(self.sim_ms, m.time_boot_ms)
            elif kind == "SYS_STATUS":
                self.ready = bool(m.onboard_control_sensors_health & (1 << 28))
            elif kind == "HEARTBEAT" and m.autopilot == 12:
                self.sysid = m.get_srcSystem()
                self.armed = bool(m.base_mode & 128)
            elif kind == "GLOBAL_POSITION_INT":
                self.alt = m.relative_alt * 1e-3

    def wait(self, pred, what: str, timeout: float = READY_TIMEOUT) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.2)
            if pred():
                return
        raise SystemExit(f"bench_lockstep: timed out waiting for {what}")

    def rate(self, seconds: float) -> tuple[float, float]:
        """(lockstep steps per wall second, real-time factor) over `seconds` of wall time."""
        self.pump(0.5)
        s0, w0 = self.sim_ms, time.monotonic()
        self.pump(seconds)
        s1, w1 = self.sim_ms, time.monotonic()
        sim = (s1 - s0) * 1e-3
        return sim / STEP_S / (w1 - w0), sim / (w1 - w0)

    def command(self, cmd: int, *p: float) -> None:
        params = [float(v) for v in p] + [0.0] * (7 - len(p))
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *params)

    def close(self) -> None:
        self.conn.close()


def measure(probe: Probe, seconds: float) -> dict:
    probe.wait(lambda: probe.sysid and probe.ready and probe.sim_ms > 0, "ready to arm")
    ground = probe.rate(seconds)
    nan = math.nan
    for _ in range(20):
        if probe.armed and probe.alt > 1.5:
            break
        if not probe.armed:
            probe.command(400, 1)  # arm
        probe.command(22, nan, 0, 0, nan, nan, nan, nan)  # take off (MIS_TAKEOFF_ALT)
        probe.pump(2.0)
    probe.wait(lambda: probe.armed and probe.alt > 1.5, "take-off")
    probe.pump(2.0)
    hover = probe.rate(seconds)
    return {"ground": ground, "hover": hover}


def run_ours(seconds: float, tmp: Path) -> dict:
    plant_port, api_port = _free_port(socket.SOCK_STREAM), _free_port()
    plant = [*CLI, "plant", "--port", str(plant_port), "--speed", "0", "--once", "--quiet",
             "--log-dir", str(tmp / "plant")]  # log.csv as under `octo-sitl px4`
    ap = [*CLI, "autopilot", "--plant-port", str(plant_port), "--api-port", str(api_port),
          "--gcs-port", str(_free_port()), "--gcs-local-port", str(_free_port()),
          "--api-local-port", str(_free_port()), "--quiet", "--log-dir", str(tmp / "ap")]
    probe = Probe(api_port)
    try:
        with _group(plant, tmp / "plant.out"), _group(ap, tmp / "autopilot.out"):
            return measure(probe, seconds)
    finally:
        probe.close()


def run_px4(seconds: float, tmp: Path, build: Path) -> dict:
    sys.path.insert(0, str(REPO / "mavlink_tests"))
    from real_px4 import px4_instance

    with px4_instance() as n:
        argv = [*CLI, "px4", "--px4-build", str(build), "--instance", str(n), "--run-dir",
                str(tmp / "px4run"), "--speed", "0", "--quiet"]
        probe = Probe(14540 + n)
        try:
            with _group(argv, tmp / "px4.out"):
                return measure(probe, seconds)
        finally:
            probe.close()


def _find_px4(arg: str | None) -> Path | None:
    if arg:
        return Path(arg)
    sys.path.insert(0, str(REPO / "mavlink_tests"))
    from real_px4 import find_px4_build

    build, why = find_px4_build()
    if build is None:
        print(f"bench_lockstep: no PX4 build ({why})", file=sys.stderr)
    return build


def _fmt(name: str, r: dict) -> str:
    g, h = r["ground"], r["hover"]
    return (f"{name:>18}: ground {g[0]:7.0f} steps/s ({g[1]:5.1f}x real time), "
            f"hover {h[0]:7.0f} steps/s ({h[1]:5.1f}x real time)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds per window")
    ap.add_argument("--px4-build", metavar="DIR")
    ap.add_argument("--no-px4", action="store_true")
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args()
    build = None if args.no_px4 else _find_px4(args.px4_build)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} CPUs)", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as d:
        for k in range(args.runs):
            tmp = Path(d) / f"run{k}"
            tmp.mkdir()
            print(_fmt("plant + ours", run_ours(args.seconds, tmp)), flush=True)
            if build is not None:
                print(_fmt("plant + PX4 1.15.4", run_px4(args.seconds, tmp, build)),
                      flush=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
