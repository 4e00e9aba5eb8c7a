"""`octo-sitl autopilot --instance N` takes every port and the system id of PX4 SITL instance N,
so two of ours (or one beside PX4) run side by side.

PX4 v1.15.4 ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink: GCS link `-u 18570+N` (remote
14550, the default, for every instance), API link `-u 14580+N -o 14540+N` (14549 for N > 9);
rcS: `param set MAV_SYS_ID $((px4_instance+1))`; px4-rc.simulator: TCP 4560+N.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from real_px4 import REPO, px4_instance  # noqa: E402

from octo_sitl.cli.autopilot import instance_ports  # noqa: E402

EXE = str(Path(sys.executable).parent / "octo-sitl")
WALL = 90.0


@contextlib.contextmanager
def _ours(tmp_path: Path, n: int, *extra: str):
    """A plant on 4560+n and `octo-sitl autopilot --instance n` (no port options)."""
    out = open(tmp_path / f"ours{n}.txt", "wb")  # noqa: SIM115
    procs = [subprocess.Popen([EXE, "plant", "--port", str(4560 + n), "--once", "--quiet",
                               "--no-log"], cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                              start_new_session=True),
             subprocess.Popen([EXE, "autopilot", "--instance", str(n), "--quiet", *extra],
                              cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                              start_new_session=True)]
    try:
        yield procs
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGINT)
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(10)
        out.close()


def _heartbeat_from(sock: socket.socket, deadline: float) -> tuple[int, tuple[str, int]]:
    """(system id, source address) of the first HEARTBEAT arriving on `sock`."""
    mav = mavlink.MAVLink(None)
    while time.monotonic() < deadline:
        sock.settimeout(max(0.05, deadline - time.monotonic()))
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            break
        for m in mav.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT":
                return m.get_srcSystem(), addr
    raise AssertionError("no HEARTBEAT")


def _ask_version(local_port: int, sysid: int, deadline: float) -> int:
    """COMMAND_LONG REQUEST_MESSAGE(AUTOPILOT_VERSION) to sysid at 127.0.0.1:local_port from an
    ephemeral port; the COMMAND_ACK's source system (we are answered as a peer)."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.2)
        cmd = mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148,
                                      0, 0, 0, 0, 0, 0).pack(mav)
        while time.monotonic() < deadline:
            s.sendto(cmd, ("127.0.0.1", local_port))
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                try:
                    data, _ = s.recvfrom(65536)
                except TimeoutError:
                    continue
                for m in mav.parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_ACK" and m.command == 512:
                        assert m.result == mavlink.MAV_RESULT_ACCEPTED
                        return m.get_srcSystem()
    raise AssertionError(f"no COMMAND_ACK from 127.0.0.1:{local_port}")


def test_two_instances_side_by_side_each_with_its_own_ports_and_system_id(tmp_path):
    """Two `octo-sitl autopilot --instance N` at once: each binds 18570+N and 14580+N, sends
    its API link to 14540+N from 14580+N, and speaks as system N+1 (a command to N+1 on its
    GCS port is answered by N+1)."""
    with px4_instance(1, 9) as a, px4_instance(a + 1, 9) as b:
        apis = {}
        for n in (a, b):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 14540 + n))
            apis[n] = s
        try:
            with _ours(tmp_path, a) as pa, _ours(tmp_path, b) as pb:
                deadline = time.monotonic() + WALL
                for n in (a, b):
                    sysid, addr = _heartbeat_from(apis[n], deadline)
                    assert sysid == n + 1
                    assert addr == ("127.0.0.1", 14580 + n)
                    assert _ask_version(18570 + n, n + 1, deadline) == n + 1  # GCS link
                    assert _ask_version(14580 + n, n + 1, deadline) == n + 1  # API link
                assert all(p.poll() is None for p in pa + pb)
        finally:
            for s in apis.values():
                s.close()


def test_instance_out_of_range_and_explicit_ports_override(tmp_path):
    """--instance 255 would be system id 256: a one-line error, exit 2. An explicit
    --api-local-port overrides the instance's 14580+N."""
    res = subprocess.run([EXE, "autopilot", "--instance", "255"], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "--instance" in res.stderr
    # above 9 PX4 sends every API link to 14549 (px4-rc.mavlink: "avoid port overlaps")
    assert instance_ports(12) == {"plant_port": 4572, "gcs_port": 14550, "api_port": 14549,
                                  "gcs_local_port": 18582, "api_local_port": 14592}
    with px4_instance(1, 9) as n:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as api:
            api.bind(("127.0.0.1", 14540 + n))
            with _ours(tmp_path, n, "--api-local-port", str(port)):
                _, addr = _heartbeat_from(api, time.monotonic() + WALL)
                assert addr == ("127.0.0.1", port)
