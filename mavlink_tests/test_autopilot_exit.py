"""`octo-sitl autopilot`'s exit code when the simulator link is lost: 0 while disarmed (the
simulator simply left), 3 with a one-line reason while armed (the vehicle is lost, a
supervisor must be able to tell). Real processes, real sockets, bounded waits."""

from __future__ import annotations

import signal
import subprocess
import time

from pymavlink import mavutil
from test_stack import free_port, processes

TIMEOUT = 120.0  # s wall


def _start(start, tmp_path, plant_port: int, gcs_port: int):
    plant = start("plant", "--port", str(plant_port), "--speed", "1", "--log-dir",
                  str(tmp_path / "plant"), "--no-log", "--quiet", "--once",
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ap = start("autopilot", "--plant-port", str(plant_port), "--gcs-port", str(gcs_port),
               "--api-port", str(free_port()), "--gcs-local-port", str(free_port()),
               "--api-local-port", str(free_port()), "--log-dir", str(tmp_path / "ap"),
               "--quiet", stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return plant, ap


def _wait(pred, what: str) -> None:
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        if pred():
            return
    raise AssertionError(f"timed out waiting for {what}")


def test_link_lost_while_armed_exits_3_with_a_reason(tmp_path):
    plant_port, gcs_port = free_port(), free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    try:
        with processes() as start:
            plant, ap = _start(start, tmp_path, plant_port, gcs_port)
            assert gcs.wait_heartbeat(timeout=TIMEOUT) is not None

            def armable() -> bool:
                m = gcs.recv_match(type="SYS_STATUS", blocking=True, timeout=1)
                return m is not None and bool(m.onboard_control_sensors_health & (1 << 28))
            _wait(armable, "pre-arm checks")
            gcs.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 0)  # NAV_TAKEOFF
            gcs.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm

            def armed() -> bool:
                m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
                return m is not None and m.get_srcSystem() == 1 and bool(m.base_mode & 128)
            _wait(armed, "armed")
            plant.send_signal(signal.SIGKILL)  # the simulator dies in flight
            _, err = ap.communicate(timeout=TIMEOUT)
    finally:
        gcs.close()
    assert ap.returncode == 3, err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and "simulator link lost while armed" in lines[0], err


def test_link_lost_while_disarmed_exits_0(tmp_path):
    plant_port, gcs_port = free_port(), free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    try:
        with processes() as start:
            plant, ap = _start(start, tmp_path, plant_port, gcs_port)
            assert gcs.wait_heartbeat(timeout=TIMEOUT) is not None
            plant.send_signal(signal.SIGKILL)
            _, err = ap.communicate(timeout=TIMEOUT)
    finally:
        gcs.close()
    assert ap.returncode == 0, err
