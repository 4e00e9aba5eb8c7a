"""Ground stations see N vehicles as with N PX4 instances (issue 15): `plant --vehicles 3
--instance a` and three `autopilot --instance a+i` (the processes `stack --vehicles 3` starts,
without the companions, which would hold the API ports), MAVProxy on the one GCS UDP port and
MAVSDK on each vehicle's API port 14540+a+i.

PX4 v1.15 ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink: instance i's GCS link sends to UDP
14550 (here a free port given with --gcs-port) from 18570+i, its API link to 14540+i from
14580+i, MAV_SYS_ID i+1 (init.d-posix/rcS). Instances are locked machine-wide
(real_px4.px4_instance) and kept <= 9, where PX4's API port is still 14540+i.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from real_px4 import REPO, px4_instance
from test_swarm_plant import MAVPROXY, mavproxy_sees_vehicles

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402

EXE = str(Path(sys.executable).parent / "octo-sitl")
N = 3
WALL = 120.0  # s, bound on every wait (real time; the autopilots may load their kernels)


@contextlib.contextmanager
def instances(n: int, last: int = 9):
    """n consecutive free PX4 instance numbers a..a+n-1 <= `last`, locked machine-wide."""
    first = 1
    while first + n - 1 <= last:
        stack = contextlib.ExitStack()
        try:
            a = stack.enter_context(px4_instance(first, last - n + 1))
            for k in range(1, n):
                stack.enter_context(px4_instance(a + k, a + k))
        except RuntimeError:
            stack.close()
            first += 1
            continue
        with stack:
            yield a
        return
    pytest.skip(f"no {n} consecutive free PX4 instances <= {last}")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=20)


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy (the test extra) is not installed")
def test_mavproxy_lists_three_vehicles_and_mavsdk_connects_to_each(tmp_path):
    """MAVProxy on the GCS port detects systems a+1, a+2, a+3 and `vehicle a+2` switches to
    the second; a MAVSDK ground station on each API port 14540+a+i finds exactly the
    autopilot of system id a+i+1 there."""
    gcs_port = _free_udp_port()
    out = open(tmp_path / "out.txt", "wb")  # noqa: SIM115
    procs: list[subprocess.Popen] = []
    lines: list[str] = []
    try:
        with instances(N) as a:
            procs.append(subprocess.Popen(
                [EXE, "plant", "--vehicles", str(N), "--instance", str(a), "--speed", "1",
                 "--no-log", "--quiet", "--log-dir", str(tmp_path / "run")],
                cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
            for i in range(N):
                procs.append(subprocess.Popen(
                    [EXE, "autopilot", "--instance", str(a + i), "--gcs-port", str(gcs_port),
                     "--params", str(tmp_path / f"params{i}.json"), "--log-dir",
                     str(tmp_path / f"ap{i}"), "--quiet"],
                    cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
            mavproxy_sees_vehicles(gcs_port, tmp_path, [a + 1 + i for i in range(N)], a + 2,
                                   procs, lines)

            for i in range(N):
                cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
                m = Mavsdk(cfg)
                try:
                    res = m.add_any_connection(f"udpin://127.0.0.1:{14540 + a + i}")
                    assert res.name == "SUCCESS", res
                    system = m.first_autopilot(WALL)
                    assert system is not None, f"MAVSDK found no autopilot on {14540 + a + i}"
                    assert system.get_system_id() == a + i + 1
                    assert [s.get_system_id() for s in m.get_systems()] == [a + i + 1]
                finally:
                    m.destroy()
                    cfg.destroy()
    finally:
        _stop(procs)
        out.close()
    assert all(p.poll() is not None for p in procs)
