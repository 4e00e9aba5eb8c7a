"""Lift-off timing after arming, the same script against real PX4 v1.15.4 and our autopilot.

    python tools/liftoff_timing.py [--against px4,ours] [--runs N]

Each run: a fresh vehicle (`octo-sitl px4`, or `octo-sitl plant` + `octo-sitl autopilot`) on a
free PX4 instance's ports, pymavlink on the API link; as MAVSDK's `takeoff_and_land` does it:
arm (MAV_CMD_COMPONENT_ARM_DISARM), then MAV_CMD_NAV_TAKEOFF at once. Times are sim time
(LOCAL_POSITION_NED time_boot_ms) from the arm's acceptance: lift-off (the estimate 0.1 m above
where it stood) and 1 m up. Prints one line per run.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "mavlink_tests"))
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from real_px4 import OurSitl, Px4Sitl, px4_instance, require_px4_build  # noqa: E402

ARM, TAKEOFF = 400, 22


def _ack(conn, sysid: int, command: int, timeout: float = 5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if m is not None and m.get_srcSystem() == sysid and m.command == command:
            return m
    return None


def measure(conn, sysid: int, timeout: float = 60.0) -> dict[str, float]:
    """Arm (retried until armable), take off; sim seconds from the arm to lift-off and 1 m."""
    z0 = t_arm = None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)
        if m is not None and m.get_srcSystem() == sysid:
            z0 = m.z
        conn.mav.command_long_send(sysid, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        a = _ack(conn, sysid, ARM)
        if a is not None and a.result == 0:
            conn.mav.command_long_send(sysid, 1, TAKEOFF, 0, 0, 0, 0, float("nan"),
                                       float("nan"), float("nan"), float("nan"))
            break
        time.sleep(1.0)
    else:
        raise RuntimeError("not armable")
    out: dict[str, float] = {}
    while time.monotonic() < deadline and "one_m_s" not in out:
        m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)
        if m is None or m.get_srcSystem() != sysid:
            continue
        t = m.time_boot_ms * 1e-3
        if t_arm is None:
            t_arm = t
            continue
        if "liftoff_s" not in out and m.z < z0 - 0.1:
            out["liftoff_s"] = t - t_arm
        if m.z < z0 - 1.0:
            out["one_m_s"] = t - t_arm
    return out


def run(against: str, build: Path | None, out: Path) -> dict[str, float]:
    with px4_instance() as n:
        sitl = Px4Sitl(build, out / "px4", n) if against == "px4" else OurSitl(out / "ours", n)
        with sitl:
            conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}",
                                              source_system=245, source_component=190)
            try:
                hb = conn.wait_heartbeat(timeout=180)
                if hb is None:
                    raise RuntimeError(f"no heartbeat: {sitl.tail()}")
                if against == "px4":
                    sitl.wait_console("Ready for takeoff", timeout=180)
                return measure(conn, conn.target_system)
            finally:
                conn.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", default="px4,ours")
    ap.add_argument("--runs", type=int, default=1)
    a = ap.parse_args()
    build = require_px4_build() if "px4" in a.against else None
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.runs):
            for against in a.against.split(","):
                out = Path(tmp) / f"{against}{k}"
                out.mkdir()
                r = run(against, build, out)
                print(f"{against}: lift-off {r.get('liftoff_s', float('nan')):.2f} s, 1 m "
                      f"{r.get('one_m_s', float('nan')):.2f} s after the arm", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
