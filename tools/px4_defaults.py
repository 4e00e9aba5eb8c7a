"""Compare the commander's parameter defaults (commander_params.TABLE) with what real PX4
v1.15.4 SITL runs with on the project's airframe.

    python tools/px4_defaults.py [--px4-build DIR]

Starts `octo-sitl px4` on a free PX4 instance (held machine-wide, as the tests hold theirs),
reads every TABLE name with PARAM_REQUEST_READ on the API link and prints ours, PX4's and
"differs" where they do; a name PX4 does not answer is ours only. Exit 1 when any differs.
test_commander_params.py holds the values this printed, with their PX4 sources.
"""

from __future__ import annotations

import argparse
import struct
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "mavlink_tests"))

from pymavlink import mavutil  # noqa: E402
from real_px4 import Px4Sitl, find_px4_build, px4_instance  # noqa: E402

from octo_sitl.autopilot.commander_params import TABLE  # noqa: E402

INT32 = 6  # MAV_PARAM_TYPE_INT32: PX4 sends the bytes of the int in the float


def read_param(conn, name: str, tries: int = 5) -> float | None:
    """PX4's value of `name`, or None when it does not answer (no such parameter)."""
    for _ in range(tries):
        conn.mav.param_request_read_send(conn.target_system, 1, name.encode(), -1)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None and m.param_id == name:
                if m.param_type == INT32:
                    return struct.unpack("<i", struct.pack("<f", m.param_value))[0]
                return round(m.param_value, 4)
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--px4-build", help="unpacked PX4 SITL build (default: the tests' .px4/)")
    a = ap.parse_args()
    build = Path(a.px4_build) if a.px4_build else find_px4_build()[0]
    if build is None:
        print("error: no PX4 build (--px4-build, or ../shared/px4)", file=sys.stderr)
        return 2
    differ = 0
    with tempfile.TemporaryDirectory(prefix="octo-sitl-px4-defaults-") as tmp, \
            px4_instance() as n, Px4Sitl(build, Path(tmp) / "run", n) as sitl:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}",
                                          source_system=245)
        try:
            conn.wait_heartbeat(timeout=60)
            for row in TABLE:
                name, ours = row[0], row[1]
                px4 = read_param(conn, name)
                bad = px4 is not None and abs(px4 - ours) > 1e-4 * max(1.0, abs(ours))
                differ += bad
                note = "ours only" if px4 is None else ("differs" if bad else "")
                print(f"{name:18s} ours {ours!r:10} PX4 {px4!r:10} {note}", flush=True)
        finally:
            conn.close()
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
