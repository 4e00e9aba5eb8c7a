"""Benchmark: lockstep steps per second of our plant with our autopilot and with the real PX4
v1.15.4 SITL, side by side (same plant, same machine, one after the other).

    .venv/bin/python tools/bench_lockstep.py [--seconds 8] [--px4-build DIR] [--no-px4]
        [--runs 3]

For each autopilot it starts the plant at --speed 0 (as fast as lockstep allows) with the
autopilot (ours: `octo-sitl plant` + `octo-sitl autopilot`; PX4: `octo-sitl px4`), listens on
the autopilot's API link (UDP, the same "onboard" streams for both), waits until it is ready
to arm, and measures sim time (ATTITUDE.time_boot_ms) against wall time over --seconds of
wall clock twice: disarmed on the ground, then armed and hovering after a NAV_TAKEOFF. One
lockstep step is 4 ms of sim time. Over the same windows it reads the CPU time (user + system,
/proc, Linux) the autopilot process used (ours: `octo-sitl autopilot`; PX4: `px4`), i.e. the
autopilot's own work per lockstep step, which the machine's load does not inflate as it
does the wall-clock rate. Runs alternate ours / PX4 (so both see the same load
drift); with several runs the medians are printed too. The machine's load average is printed
before and after.
The PX4 build: --px4-build, else the one the tests use (.px4/px4-sitl-*, unpacked from
../shared/px4 by mavlink_tests/real_px4.py).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import statistics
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


_TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int | None) -> float:
    """User + system CPU seconds of a process (NaN when unknown)."""
    if pid is None:
        return math.nan
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _TICK
    except (OSError, IndexError, ValueError):
        return math.nan


def process_named(ancestor: int, name: str) -> int | None:
    """The pid of a process called `name` among the descendants of `ancestor`."""
    parent: dict[int, int] = {}
    named: list[int] = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        pid = int(d.name)
        parent[pid] = int(stat.rsplit(")", 1)[1].split()[1])
        if stat[stat.index("(") + 1:stat.rindex(")")] == name:
            named.append(pid)
    for pid in named:
        p = pid
        while p > 1:
            p = parent.get(p, 0)
            if p == ancestor:
                return pid
    return None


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
        self.autopilot_pid: int | None = None  # whose CPU time counts as the autopilot's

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

    def rate(self, seconds: float) -> tuple[float, float, float]:
        """(lockstep steps per wall second, real-time factor, autopilot CPU us per step)
        over `seconds` of wall time."""
        self.pump(0.5)
        s0, w0, c0 = self.sim_ms, time.monotonic(), cpu_seconds(self.autopilot_pid)
        self.pump(seconds)
        s1, w1, c1 = self.sim_ms, time.monotonic(), cpu_seconds(self.autopilot_pid)
        sim = (s1 - s0) * 1e-3
        steps = sim / STEP_S
        return steps / (w1 - w0), sim / (w1 - w0), (c1 - c0) / max(steps, 1.0) * 1e6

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


@contextmanager
def _gcs_sink(port: int):
    """A socket on the ground-station port that nobody reads (as `octo-sitl stack` binds one):
    without it every GCS datagram comes back as ICMP port unreachable, an error that wakes
    the autopilot's socket. Busy (someone listens already): nothing to do."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        pass
    try:
        yield
    finally:
        s.close()


def run_ours(seconds: float, tmp: Path) -> dict:
    plant_port, api_port, gcs_port = _free_port(socket.SOCK_STREAM), _free_port(), _free_port()
    plant = [*CLI, "plant", "--port", str(plant_port), "--speed", "0", "--once", "--quiet",
             "--log-dir", str(tmp / "plant")]  # log.csv as under `octo-sitl px4`
    ap = [*CLI, "autopilot", "--plant-port", str(plant_port), "--api-port", str(api_port),
          "--gcs-port", str(gcs_port), "--gcs-local-port", str(_free_port()),
          "--api-local-port", str(_free_port()), "--quiet", "--log-dir", str(tmp / "ap")]
    probe = Probe(api_port)
    try:
        with _gcs_sink(gcs_port), _group(plant, tmp / "plant.out"), \
                _group(ap, tmp / "autopilot.out") as p:
            probe.autopilot_pid = p.pid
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
            with _gcs_sink(14550), _group(argv, tmp / "px4.out") as p:
                probe.wait(lambda: probe.sysid, "PX4's heartbeat")
                probe.autopilot_pid = process_named(p.pid, "px4")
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
    return (f"{name:>25}: ground {g[0]:5.0f} steps/s ({g[1]:4.1f}x real time, autopilot "
            f"{g[2]:4.0f} us CPU/step), hover {h[0]:5.0f} steps/s ({h[1]:4.1f}x, "
            f"{h[2]:4.0f} us CPU/step)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds per window")
    ap.add_argument("--px4-build", metavar="DIR")
    ap.add_argument("--no-px4", action="store_true")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    build = None if args.no_px4 else _find_px4(args.px4_build)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} CPUs)", flush=True)
    results: dict[str, list[dict]] = {"plant + ours": [], "plant + PX4 1.15.4": []}
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as d:
        for k in range(args.runs):
            tmp = Path(d) / f"run{k}"
            tmp.mkdir()
            r = run_ours(args.seconds, tmp)
            results["plant + ours"].append(r)
            print(_fmt("plant + ours", r), flush=True)
            if build is not None:
                r = run_px4(args.seconds, tmp, build)
                results["plant + PX4 1.15.4"].append(r)
                print(_fmt("plant + PX4 1.15.4", r), flush=True)
    if args.runs > 1:
        for name, rs in results.items():
            if rs:
                med = {ph: tuple(statistics.median(r[ph][i] for r in rs) for i in (0, 1, 2))
                       for ph in ("ground", "hover")}
                print(_fmt(f"median {name}", med))
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
