"""Real PX4 v1.15.4 SITL on our plant with our generated airframe: it boots and is ready.

Needs the build of `../shared/px4` (see `real_px4.py`); skips without it unless
OCTO_SITL_REQUIRE_PX4=1 (CI), where a missing PX4 fails.
"""

from __future__ import annotations

import os
import struct
import time

from real_px4 import Px4Sitl, px4_instance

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
