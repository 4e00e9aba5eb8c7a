"""MAVSDK's offboard_velocity_body setpoints at the example's own times in sim time, on our
autopilot in lockstep (no wall clock, so no load effect): a pymavlink companion streams the
example's SET_POSITION_TARGET_LOCAL_NED (BODY_NED velocity + yaw rate, 20 Hz) to
`octo-sitl`'s plant + autopilot on ephemeral ports; prints where each leg ends and the
farthest distance from the start and the top height (plant truth, m).

    python tools/velocity_body_lockstep.py
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "mavlink_tests"))

from px4_helpers import PlantThread  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from test_gcs_live import ACCEPTED, Live  # noqa: E402
from test_offboard_px4 import MASK_VELOCITY_BODY_YAWSPEED, _fly, _set_mode, _truth  # noqa: E402

from octo_sitl.autopilot.interface import FlightMode  # noqa: E402
from octo_sitl.sim.plant_runner import PlantConfig  # noqa: E402

# the example's legs: (forward, right, down m/s, yaw rate deg/s), seconds
LEGS = [((0.0, 0.0, -1.0, 60.0), 5.0), ((0.0, 0.0, 0.0, -60.0), 5.0), ((0.0, 0.0, 0.0, 0.0), 2.0),
        ((5.0, 0.0, 0.0, 30.0), 15.0), ((0.0, 0.0, 0.0, 0.0), 5.0),
        ((0.0, -5.0, 0.0, 30.0), 15.0), ((0.0, 0.0, 0.0, 0.0), 8.0)]


def _body(v: Live, fwd: float, right: float, down: float, rate_deg: float):
    def send() -> None:
        v.api.send(mavlink.MAVLink_set_position_target_local_ned_message(
            int(v.t * 1000) & 0xFFFFFFFF, 1, 1, mavlink.MAV_FRAME_BODY_NED,
            MASK_VELOCITY_BODY_YAWSPEED, 0.0, 0.0, 0.0, fwd, right, down, 0.0, 0.0, 0.0, 0.0,
            math.radians(rate_deg)))
    return send


def main() -> int:
    plant = PlantThread(PlantConfig(noise=True, write_log=False))
    track: list[tuple[int, float, float, float]] = []
    try:
        with Live(plant) as v:
            assert v.run(10.0, lambda: v.core.status().armable)
            assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
            still = _body(v, 0.0, 0.0, 0.0, 0.0)
            _fly(v, 0.3, still)
            _set_mode(v, 6)
            assert _fly(v, 2.0, still, lambda: v.core.status().mode == FlightMode.OFFBOARD)
            for i, (sp, seconds) in enumerate(LEGS):
                _fly(v, seconds, _body(v, *sp),
                     lambda i=i: track.append((i, *_truth(v)[0])))
    finally:
        plant.stop()
    for i in range(len(LEGS)):
        end = [p for p in track if p[0] == i][-1]
        print(f"leg {i}: ends at north {end[1]:.2f}, east {end[2]:.2f}, {-end[3]:.2f} m up")
    print(f"farthest {max(math.hypot(p[1], p[2]) for p in track):.2f} m out, "
          f"top {max(-p[3] for p in track):.2f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
