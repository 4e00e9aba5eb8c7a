"""FOLLOW_TARGET (144), the follow-me target's fixes, as PX4 v1.15 takes them:
src/modules/mavlink/mavlink_receiver.cpp `handle_message_follow_target` publishes lat/lon
(degE7), alt (m AMSL) and vel (NED m/s) to uORB follow_target, whatever est_capabilities says;
the flight task's TargetEstimator (tasks/AutoFollowTarget/follow_target_estimator/
TargetEstimator.cpp) fuses only finite values. Here a fix with a non-finite or out-of-range
position is counted invalid and dropped whole; a non-finite velocity is dropped alone. The
protocol only: the vehicle core fuses and flies it (its `follow_target`)."""

from __future__ import annotations

import math

from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link

ALT_LIMIT = 1.0e5  # m AMSL, |alt| above which a fix is nonsense


class FollowTargetInput:
    """FOLLOW_TARGET to the core's `follow_target(lat, lon, alt, velocity)`."""

    def __init__(self, ep: Dispatch) -> None:
        self.ep = ep
        ep.on(mavlink.MAVLINK_MSG_ID_FOLLOW_TARGET, self._on_follow_target)

    def _on_follow_target(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, float(m.alt)
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0 and math.isfinite(alt)
                and abs(alt) <= ALT_LIMIT):
            lk.stats.invalid += 1
            return
        vel = tuple(float(v) for v in m.vel)
        velocity = vel if all(math.isfinite(v) and abs(v) < 1e3 for v in vel) else None
        f = getattr(self.ep.core, "follow_target", None)
        if f is None:
            lk.stats.unsupported += 1
            return
        f(lat, lon, alt, velocity)
