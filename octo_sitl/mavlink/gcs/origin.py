"""The local frame's geodetic origin: SET_GPS_GLOBAL_ORIGIN (a motion-capture user gives the
estimator its origin where no GPS does) to the core's `set_global_origin(lat, lon, alt)`, and
GPS_GLOBAL_ORIGIN back (after each SET, and on REQUEST_MESSAGE) once an origin exists. PX4
v1.15: src/modules/mavlink/mavlink_receiver.cpp `handle_message_set_gps_global_origin` (degE7,
mm -> VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN, then the GPS_GLOBAL_ORIGIN message requested) and
src/modules/ekf2/EKF2.cpp (the command sets EKF2's origin). A message to another system, or
with an out-of-range latitude or longitude, is counted and dropped.
"""

from __future__ import annotations

from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.telemetry import Telemetry
from octo_sitl.mavlink.gcs.transport import Link
from octo_sitl.mavlink.simulator_link import clamp_int

GPS_GLOBAL_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN


class GlobalOrigin:
    """SET_GPS_GLOBAL_ORIGIN in, GPS_GLOBAL_ORIGIN out."""

    def __init__(self, ep: Dispatch, telemetry: Telemetry) -> None:
        self.ep = ep
        ep.on(mavlink.MAVLINK_MSG_ID_SET_GPS_GLOBAL_ORIGIN, self._on_set)
        telemetry.requestable[GPS_GLOBAL_ORIGIN] = self.emit

    def _on_set(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if m.target_system not in (0, self.ep.system_id):
            lk.stats.wrong_target += 1
            return
        lat, lon, alt = int(m.latitude) * 1e-7, int(m.longitude) * 1e-7, int(m.altitude) * 1e-3
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
            lk.stats.invalid += 1
            return
        f = getattr(self.ep.core, "set_global_origin", None)
        if f is None:
            lk.stats.unsupported += 1
            return
        f(lat, lon, alt)
        self.emit(lk)

    def emit(self, lk: Link) -> None:
        """GPS_GLOBAL_ORIGIN on `lk` (nothing before an origin exists, as PX4)."""
        home = self.ep.core.status().home
        if home is None:
            return
        lat, lon, alt = home
        lk.emit(mavlink.MAVLink_gps_global_origin_message(
            clamp_int(lat * 1e7, -900000000, 900000000),
            clamp_int(lon * 1e7, -1800000000, 1800000000),
            clamp_int(alt * 1000.0, -2**31, 2**31 - 1), max(0, self.ep.now)))
