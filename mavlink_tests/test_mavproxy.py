"""MAVProxy (the ground station, as a user starts it) against `octo-sitl plant` +
`octo-sitl autopilot` as real processes: it connects, its FTP requests on connect are answered
(as PX4's src/modules/mavlink/mavlink_ftp.cpp answers a path that does not exist: NAK
FileNotFound) so it falls back to the parameter protocol at once, and it gets every parameter.
Before the FTP microservice MAVProxy waited 11-15 s for FTP replies that never came.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from test_stack import free_port, processes

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
TIMEOUT = 120.0  # s wall, generous for a loaded machine


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy (the test extra) is not installed")
def test_mavproxy_gets_every_parameter_without_ftp_stall(tmp_path):
    plant_port, gcs_port = free_port(), free_port()
    with processes() as start:
        start("plant", "--port", str(plant_port), "--speed", "1", "--log-dir",
              str(tmp_path / "plant"), "--no-log", "--quiet", stdout=subprocess.DEVNULL,
              stderr=subprocess.DEVNULL)
        start("autopilot", "--plant-port", str(plant_port), "--gcs-port", str(gcs_port),
              "--api-port", str(free_port()), "--gcs-local-port", str(free_port()),
              "--api-local-port", str(free_port()), "--log-dir", str(tmp_path / "ap"),
              "--params", str(tmp_path / "params.json"), "--quiet",
              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        mp = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{gcs_port}",
                               "--non-interactive", f"--state-basedir={tmp_path}"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL, text=True, cwd=tmp_path,
                              start_new_session=True)
        lines: list[str] = []
        try:
            deadline = time.monotonic() + TIMEOUT
            assert mp.stdout is not None
            while time.monotonic() < deadline:
                line = mp.stdout.readline()
                if not line:
                    break
                lines.append(line.rstrip())
                if line.startswith("Received ") and "parameters" in line:
                    break
        finally:
            mp.terminate()  # MAVProxy flushes its telemetry log on SIGTERM
            try:
                mp.wait(timeout=30)
            except subprocess.TimeoutExpired:
                mp.kill()
                mp.wait(timeout=30)
    received = [ln for ln in lines if ln.startswith("Received ") and "parameters" in ln]
    assert received, "\n".join(lines)
    # the telemetry log: FTP requests and replies, heartbeats and parameters, time-stamped
    log = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"))
    requests: set[tuple[int, int]] = set()  # (seq, opcode); a copy sent before MAVProxy
    replies: dict[tuple[int, int], bytes] = {}  # knew our address never left: one key
    params, first_hb = set(), None
    while (m := log.recv_match()) is not None:
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcSystem() == 1 and first_hb is None:
            first_hb = m._timestamp
        elif kind == "FILE_TRANSFER_PROTOCOL":
            p = bytes(m.payload)
            if m.get_srcSystem() == 1:
                replies[(p[0] | p[1] << 8) - 1, p[5]] = p  # answers seq + 1, req_opcode
            else:
                requests.add((p[0] | p[1] << 8, p[3]))
        elif kind == "PARAM_VALUE":
            params.add(m.param_id)
            last_param = m._timestamp
    # MAVProxy prints "Received N parameters" once it holds all param_count of them: that is
    # the proof. Its telemetry log is flushed on SIGTERM and may lose its tail (seen: 55 of
    # 126 PARAM_VALUE logged), so the log only bounds it; the FTP exchange comes first.
    n = int(received[0].split()[1])
    assert n >= 100 and len(params) <= n
    assert requests and requests == set(replies)  # every request answered
    for (_, opcode), r in replies.items():  # as PX4: no such file; no session to terminate
        assert r[3] == 129 and r[12] == {4: 10, 1: 4}[opcode], r[:16]
    if len(params) == n:
        print(f"all {n} parameters {last_param - first_hb:.2f} s after the first heartbeat")
