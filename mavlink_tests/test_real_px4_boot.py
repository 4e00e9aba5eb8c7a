"""Real PX4 v1.15.4 SITL on our plant with our generated airframe: it boots and is ready.

Needs the build of `../shared/px4` (see `real_px4.py`); skips without it unless
OCTO_SITL_REQUIRE_PX4=1 (CI), where a missing PX4 fails.
"""

from __future__ import annotations

import contextlib
import os
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path

from real_px4 import Px4Sitl, px4_instance

from octo_sitl.sim.px4_launcher import instance_free

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def _param(conn, name: str, timeout: float = 20.0) -> float:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        conn.mav.param_request_read_send(conn.target_system, 1, name.encode(), -1)
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
        if msg is not None and msg.param_id == name:
            if msg.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32:  # PX4: bytewise
                return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
            return msg.param_value
    raise AssertionError(f"PX4 did not answer PARAM_REQUEST_READ {name}")


def test_px4_boots_our_airframe_and_is_ready(px4_build, tmp_path):
    """PX4 starts with PX4_SYS_AUTOSTART=22800 (our octorotor), accepts our sensor stream
    (EKF2 converges: "Ready for takeoff") and reports our vehicle over the API link."""
    with px4_instance() as n, Px4Sitl(px4_build, tmp_path / "run", n) as sitl:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}",
                                          source_system=245)
        try:
            hb = conn.wait_heartbeat(timeout=120)
            assert hb is not None, f"no heartbeat from PX4: {sitl.tail()}"
            assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
            assert hb.type == 14, "MAV_TYPE_OCTOROTOR from our airframe file"
            assert conn.target_system == n + 1  # MAV_SYS_ID of instance n
            sitl.wait_console("Ready for takeoff", timeout=120)
            assert _param(conn, "CA_ROTOR_COUNT") == 8
            assert abs(_param(conn, "CA_ROTOR0_PX") - 0.10625) < 1e-4
            assert abs(_param(conn, "CA_ROTOR0_PY") + 0.04401) < 1e-4
        finally:
            conn.close()
        assert sitl.stop() == 0, sitl.tail()
    assert (tmp_path / "run" / "log.csv").is_file()
    assert "Simulator connected" in (tmp_path / "run" / "px4.log").read_text()


def _px4_pids(run_dir) -> list[int]:
    """Pids of PX4 processes working in `run_dir` (from /proc)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmd = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if cmd and cmd[0].endswith(b"bin/px4") and str(run_dir).encode() in b" ".join(cmd):
                pids.append(int(proc.name))
    return pids


def _wait(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        threading.Event().wait(0.1)
    return cond()


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def test_px4_stops_on_sigint_even_when_started_as_a_background_job(px4_build, tmp_path):
    """A non-interactive shell's `octo-sitl px4 ... &` starts it with SIGINT ignored; SIGINT
    must still stop it and PX4 (it used to run on until killed, and PX4 outlived it)."""
    with px4_instance() as n:
        run_dir = tmp_path / "run"
        sitl = Px4Sitl(px4_build, run_dir, n)
        proc = subprocess.Popen(sitl.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=_ignore_sigint)
        try:
            assert _wait(lambda: bool(_px4_pids(run_dir)), 60), "PX4 did not start"
            sitl.proc = proc
            sitl.wait_console("Simulator connected", timeout=60)
            os.kill(proc.pid, signal.SIGINT)
            assert proc.wait(30) == 0
            assert _wait(lambda: not _px4_pids(run_dir), 10), "PX4 outlived octo-sitl px4"
            assert instance_free(n)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            for pid in _px4_pids(run_dir):
                os.kill(pid, signal.SIGKILL)


def test_px4_dies_with_a_killed_launcher(px4_build, tmp_path):
    """SIGKILL of `octo-sitl px4` (nothing of it can run), here as soon as PX4 has started:
    PX4, in its own process group, gets SIGKILL from Linux (PR_SET_PDEATHSIG) and frees its
    ports, instead of living on (with SIGTERM it lived on, waiting for its simulator)."""
    with px4_instance() as n:
        run_dir = tmp_path / "run"
        sitl = Px4Sitl(px4_build, run_dir, n)
        proc = subprocess.Popen(sitl.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            assert _wait(lambda: bool(_px4_pids(run_dir)), 60), "PX4 did not start"
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
            assert _wait(lambda: not _px4_pids(run_dir), 20), "PX4 outlived octo-sitl px4"
            assert _wait(lambda: instance_free(n), 10)
        finally:
            for pid in _px4_pids(run_dir):
                os.kill(pid, signal.SIGKILL)
