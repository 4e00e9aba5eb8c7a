"""MAVSDK-Python's published examples, run unchanged against a fresh vehicle, and what counts.

Shared by `tools/mavsdk_examples.py` (every applicable example, PX4 against ours, a table) and
`test_mavsdk_examples.py` (one example of each behaviour class, in the suite).

Each example gets one fresh vehicle on PX4 instance 0's ports (the examples connect to
`udpin://0.0.0.0:14540`, as a user runs them): `octo-sitl px4` (our plant + real PX4 v1.15.4)
or `octo-sitl plant` + `octo-sitl autopilot`, at real time (the examples sleep on the wall
clock). They are written for MAVSDK-Python's gRPC API (`mavsdk<4`, with its own
mavsdk_server), which the project's `mavsdk` 4.x native binding does not have, so they run in a
venv of their own (`~/.cache/octo-sitl/venv-mavsdk-grpc-*`, made on first use).

What counts, per run:
- the script: exit code (or "timeout": examples that loop for ever are bounded and judged on
  what they printed), what it printed (each line stamped with wall seconds), a traceback;
- the vehicle: from the plant's truth log, the highest altitude, the farthest horizontal
  distance from the start, the final position, the largest tilt, crashes (plant events);
- the start: as a user, once the vehicle says it is armable (SYS_STATUS pre-arm bit), so
  an example's arming is not denied by a vehicle that is still starting;
- the autopilot: the flight modes it reported (HEARTBEAT on the GCS link, UDP 14550, from
  instance 0's GCS port 18570), armed at the end, and its STATUSTEXT warnings. The vehicle is
  watched for up to AFTER_S after the script ends, until it disarms.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from real_px4 import LOCK_DIR, REPO, OurSitl, Px4Sitl

from octo_sitl._numba_cache import user_cache_dir
from octo_sitl.autopilot.interface import FlightMode

# MAVSDK-Python's examples folder: OCTO_SITL_MAVSDK_EXAMPLES, else ../shared beside the clone
EXAMPLES_ENV = "OCTO_SITL_MAVSDK_EXAMPLES"
# What the examples import: the gRPC API, anyio (upload_params, offboard_from_csv), tqdm.
GRPC_PACKAGES = ("mavsdk<4", "anyio", "tqdm")
GRPC_PACKAGES_LINE = " ".join(GRPC_PACKAGES) + "\n"
# A third-party tool's venv: in the user's cache (one per Python and package list), so that a
# second clone of the repository (CI) reuses it instead of installing it again.
GRPC_VENV = user_cache_dir() / (
    f"venv-mavsdk-grpc-py{sys.version_info[0]}{sys.version_info[1]}-"
    + hashlib.sha256(GRPC_PACKAGES_LINE.encode()).hexdigest()[:8])

# Examples that apply to this vehicle in SITL, with a wall-clock bound (s). Those that never
# end by themselves (telemetry streams, shells) are stopped at their bound and judged on their
# output. Not here: camera*, gimbal, gripper, winch, rtk*, transponder, px4_ev_automation*
# (hardware SITL lacks), mavlink_direct_* (newer mavsdk_server API).
APPLICABLE: dict[str, float] = {
    "firmware_version": 40, "all_params": 60, "upload_params": 60, "tune": 40,
    "send_status_message": 30, "telemetry": 25, "telemetry_flight_mode": 25,
    "telemetry_is_armed_is_in_air": 25, "telemetry_status_text": 25, "highres_imu": 30,
    "takeoff_and_land": 90, "telemetry_takeoff_and_land": 120, "goto": 120, "do_orbit": 150,
    "offboard_position_ned": 150, "offboard_velocity_ned": 150, "offboard_velocity_body": 150,
    "offboard_position_velocity_ned": 150, "offboard_attitude": 120,
    "offboard_from_csv/offboard_from_csv": 240, "manual_control": 150, "mission": 240,
    "mission_raw": 60, "mission_import": 60, "geofence": 60, "follow_me_example": 200,
    "failure_injection": 150, "calibration": 150, "ftp_list_dir": 40,
    "ftp_download_file": 40, "logfile_download": 240, "shell": 30,
}
# What a user types into the examples that read standard input (kept open until the bound).
STDIN = {"shell": "ver all\n"}
INSTANCE = 0  # the examples' connection string is PX4 instance 0's API link
GCS_PORT = 14550  # PX4 (and ours) send every instance's GCS link here
PREARM_BIT = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK
READY_S = 180.0  # wall s a fresh vehicle may take to become armable (a loaded machine)
AFTER_S = 30.0  # wall s the vehicle is watched after the script ends, while still armed


def grpc_python(given: str | None = None) -> Path:
    """A Python with MAVSDK-Python's gRPC API (`mavsdk<4`, and anyio, which some examples
    import): `given`, or GRPC_VENV in the user's cache, made on first use (under a lock:
    tests and the tool may race)."""
    if given:
        return Path(given)
    py = GRPC_VENV / "bin" / "python"
    ok = GRPC_VENV / ".installed"
    if not ok.is_file() or ok.read_text() != GRPC_PACKAGES_LINE:
        import fcntl

        GRPC_VENV.parent.mkdir(parents=True, exist_ok=True)
        with open(GRPC_VENV.with_name(GRPC_VENV.name + ".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not ok.is_file() or ok.read_text() != GRPC_PACKAGES_LINE:
                subprocess.run([sys.executable, "-m", "venv", "--clear", str(GRPC_VENV)],
                               check=True)
                subprocess.run([str(py), "-m", "pip", "install", "-q", *GRPC_PACKAGES],
                               check=True)
                ok.write_text(GRPC_PACKAGES_LINE)
    return py


@dataclass
class Watch:
    """What the autopilot said on the GCS link (sysid 1), collected by a thread."""

    modes: list[str] = field(default_factory=list)
    armed: bool = False
    ready: bool = False  # SYS_STATUS says armable (MAV_SYS_STATUS_PREARM_CHECK healthy)
    statustext: list[str] = field(default_factory=list)


def watch_gcs(stop: threading.Event, seen: Watch, instance: int) -> threading.Thread:
    """Listen on UDP 14550 for the HEARTBEAT and STATUSTEXT of `instance` (its GCS link sends
    from UDP 18570 + instance; other vehicles may send here too) until `stop`."""
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", GCS_PORT))
    sock.settimeout(0.5)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True

    def run() -> None:
        try:
            while not stop.is_set():
                try:
                    data, addr = sock.recvfrom(65535)
                except TimeoutError:
                    continue
                if addr[1] != 18570 + instance:
                    continue
                for m in parser.parse_buffer(data) or ():
                    if m.get_srcComponent() != 1:
                        continue
                    if m.get_type() == "HEARTBEAT":
                        name = _px4_mode(m.custom_mode)
                        if not seen.modes or seen.modes[-1] != name:
                            seen.modes.append(name)
                        seen.armed = bool(m.base_mode & 128)
                    elif m.get_type() == "SYS_STATUS":
                        seen.ready = bool(m.onboard_control_sensors_health & PREARM_BIT)
                    elif m.get_type() == "STATUSTEXT" and m.severity <= 4:  # WARNING or worse
                        seen.statustext.append(m.text)
        finally:
            sock.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _px4_mode(custom_mode: int) -> str:
    """PX4's name of a custom_mode (SPEC §9), or its number."""
    try:
        return FlightMode(custom_mode).name
    except ValueError:
        return str(custom_mode)


def truth_summary(log: Path, events: Path) -> dict[str, object]:
    """Where the vehicle went, from the plant's truth log.csv and events.log."""
    out: dict[str, object] = {}
    if log.is_file():
        with open(log) as f:
            cols = f.readline().strip().split(",")
        data = np.loadtxt(log, delimiter=",", skiprows=1, usecols=[cols.index(c) for c in
                          ("x", "y", "z", "phi", "theta")], ndmin=2)
        if len(data):
            x, y, z, phi, theta = data.T
            tilt = np.degrees(np.arccos(np.clip(np.cos(phi) * np.cos(theta), -1, 1)))
            out.update(max_alt_m=round(float(-z.min()), 2),
                       max_dist_m=round(float(np.hypot(x - x[0], y - y[0]).max()), 2),
                       final_ned_m=[round(float(v), 2) for v in (x[-1], y[-1], z[-1])],
                       max_tilt_deg=round(float(tilt.max()), 1))
    crashes = [ln.strip() for ln in events.read_text().splitlines() if " crash " in ln] \
        if events.is_file() else []
    out["crashes"] = len(crashes)
    return out


def find_examples() -> tuple[Path | None, str]:
    """(MAVSDK-Python's examples folder, '') or (None, why there is none)."""
    env = os.environ.get(EXAMPLES_ENV)
    folder = Path(env).expanduser() if env else REPO.parent / "shared" / "mavsdk-python-examples"
    if (folder / "takeoff_and_land.py").is_file():
        return folder, ""
    return None, (f"no MAVSDK-Python examples in {folder} (set {EXAMPLES_ENV} to the examples "
                  f"folder, or put it at ../shared/mavsdk-python-examples beside the clone)")


def example_copy(name: str, instance: int, out: Path) -> Path:
    """The example's folder copied into `out` (examples write files into their working folder,
    and shared/ may be read-only), its connection string moved to `instance`'s API port as the
    examples' README says (only that string changes); returns the script's path."""
    import shutil

    folder = out / "examples"
    if not folder.is_dir():
        examples, why = find_examples()
        if examples is None:
            raise FileNotFoundError(why)
        shutil.copytree(examples, folder)
    script = folder / f"{name}.py"
    if instance != 0:
        text = script.read_text()
        script.write_text(text.replace("udpin://0.0.0.0:14540",
                                       f"udpin://0.0.0.0:{14540 + instance}"))
    return script


def run_example(name: str, bound: float, py: Path, out: Path, instance: int = 0
                ) -> dict[str, object]:
    """Run one example (cwd: its own folder, copied), bounded by `bound` s of wall time; its
    output goes to OUT/example.out, each line stamped with the wall seconds since its start."""
    script = example_copy(name, instance, out)
    t0 = time.monotonic()
    typed = STDIN.get(name)
    proc = subprocess.Popen([str(py), "-u", str(script)], cwd=script.parent,
                            stdin=subprocess.PIPE if typed else subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    if typed:
        proc.stdin.write(typed.encode())
        proc.stdin.flush()
    lines: list[str] = []

    def pump() -> None:
        with open(out / "example.out", "w") as f:
            for raw in proc.stdout:
                line = raw.decode(errors="replace").rstrip()
                lines.append(line)
                f.write(f"{time.monotonic() - t0:7.1f} s | {line}\n")
                f.flush()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        code: int | str = proc.wait(bound)
    except subprocess.TimeoutExpired:
        code = "timeout"
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    reader.join(5)
    if proc.stdin is not None:
        proc.stdin.close()
    text = "\n".join(lines)
    said = [ln for ln in lines if ln.strip() and not ln.startswith(("INFO:", "WARNING:", "  "))]
    return {"exit": code, "wall_s": round(time.monotonic() - t0, 1),
            "last": said[-1][:100] if said else "",
            "error": "Traceback" in text.split("KeyboardInterrupt")[0] if code == "timeout"
            else "Traceback" in text or "Error" in text}


@contextlib.contextmanager
def grpc_port_lock(timeout: float = 900.0):
    """The examples' mavsdk_server always listens on TCP 50051 (System()'s default): one
    example at a time on this machine (the tool and the tests may run together)."""
    import fcntl

    with open(LOCK_DIR / "octo-sitl-mavsdk-server-50051.lock", "w") as f:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError("another MAVSDK example held TCP 50051 for "
                                       f"{timeout:.0f} s") from None
                threading.Event().wait(0.5)
        yield


def fly_one(name: str, against: str, px4_build: Path | None, py: Path, out: Path,
            bound: float | None = None, instance: int = INSTANCE, after: float = AFTER_S
            ) -> dict:
    """One fresh vehicle (real PX4 or ours, on `instance`'s ports), one example, what counts;
    the vehicle is watched for up to `after` s once the script ends, while it is armed."""
    with grpc_port_lock():
        return _fly_one(name, against, px4_build, py, out, bound, instance, after)


def _fly_one(name: str, against: str, px4_build: Path | None, py: Path, out: Path,
             bound: float | None, instance: int, after: float) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    seen, stop = Watch(), threading.Event()
    if against == "px4":
        vehicle = Px4Sitl(px4_build, out / "px4", instance)
        log, events = out / "px4" / "log.csv", out / "px4" / "events.log"
    else:
        vehicle = OurSitl(out / "ours", instance)
        log, events = out / "ours" / "plant" / "log.csv", out / "ours" / "plant" / "events.log"
    watcher = watch_gcs(stop, seen, instance)
    try:
        with vehicle:
            # as a user: start the script once the vehicle is ready (PX4 says so on its
            # console and in SYS_STATUS; a script started earlier has its arming denied)
            deadline = time.monotonic() + READY_S
            while not seen.ready and time.monotonic() < deadline:
                stop.wait(0.2)
            ready = seen.ready
            result = run_example(name, bound or APPLICABLE[name], py, out, instance)
            # what the vehicle does once the script is done also counts (lands? disarms?)
            deadline = time.monotonic() + after
            while seen.armed and time.monotonic() < deadline:
                stop.wait(0.2)
    finally:
        stop.set()
        watcher.join(2.0)
    result.update(truth_summary(log, events))
    result.update(ready_at_start=ready, modes=seen.modes, armed_at_end=seen.armed,
                  warnings=sorted(set(seen.statustext))[:6])
    return result
