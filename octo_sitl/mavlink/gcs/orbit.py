"""MAV_CMD_DO_ORBIT (34) and ORBIT_EXECUTION_STATUS (360), as PX4 v1.15 answers them for a
multicopter: src/modules/commander/Commander.cpp switches to NAVIGATION_STATE_ORBIT and the
flight task (src/modules/flight_mode_manager/tasks/Orbit/FlightTaskOrbit.cpp) reads param1
radius m (sign: direction), param2 tangential speed m/s, param3 yaw behaviour, param5/6 centre
latitude/longitude (deg; degE7 in COMMAND_INT), param7 altitude AMSL m (NaN: keep each), in
COMMAND_INT too whatever its frame (mavlink_receiver.cpp handle_message_command_int passes z
on as param7 unconverted; MAVSDK's do_orbit sends frame GLOBAL_RELATIVE_ALT with an AMSL z,
which real PX4 flies at that AMSL altitude: measured, its example at 9.6 m above home); its
orbit_status is streamed as ORBIT_EXECUTION_STATUS (mavlink_main.cpp: 2 Hz on a normal link,
while orbiting). The protocol only: the vehicle core flies it (its `orbit`)."""

from __future__ import annotations

import math

from octo_sitl.autopilot.interface import CommandResult
from octo_sitl.mavlink.gcs.commands import Commands, Params
from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link

STATUS_PERIOD_US = 500_000  # 2 Hz (sim time)
MAV_CMD_DO_ORBIT = 34


class Orbit:
    """Registers MAV_CMD_DO_ORBIT and streams ORBIT_EXECUTION_STATUS while orbiting."""

    def __init__(self, ep: Dispatch, commands: Commands) -> None:
        self.ep = ep
        self.commands = commands
        self._due = 0
        commands.register(MAV_CMD_DO_ORBIT, self._orbit)

    def _orbit(self, lk: Link, p: Params, frame: int | None,
               follow: list) -> tuple[CommandResult, str]:
        orbit = getattr(self.ep.core, "orbit", None)
        if orbit is None:
            return CommandResult.UNSUPPORTED, ""
        radius, velocity, yaw, lat, lon, alt = p[0], p[1], p[2], p[4], p[5], p[6]
        if frame is not None:  # COMMAND_INT: degE7; INT32_MAX or 0, 0: not given
            if (p[4] == 0 and p[5] == 0) or (p[4] >= 2**31 - 1 and p[5] >= 2**31 - 1):
                lat = lon = math.nan
            else:
                lat, lon = lat * 1e-7, lon * 1e-7
        if any(math.isinf(v) for v in (radius, velocity, yaw, alt)):
            return CommandResult.DENIED, "orbit: infinite parameter"
        if math.isfinite(lat) != math.isfinite(lon):
            return CommandResult.DENIED, "orbit: latitude and longitude both or neither"
        if math.isfinite(lat) and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return CommandResult.DENIED, "orbit: coordinates out of range"
        rel = None if not math.isfinite(alt) else alt - self.commands.home_altitude()
        return orbit(radius, velocity, yaw, lat, lon, rel)

    def tick(self) -> None:
        """ORBIT_EXECUTION_STATUS at 2 Hz (sim time) while the vehicle orbits."""
        status = getattr(self.ep.core, "orbit_status", None)
        now = self.ep.now
        if status is None or now < self._due:
            if now + STATUS_PERIOD_US < self._due:  # the simulation restarted
                self._due = now
            return
        self._due = now + STATUS_PERIOD_US
        radius, lat, lon, alt, _yaw = status
        self.ep.emit_all(mavlink.MAVLink_orbit_execution_status_message(
            now, radius, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt))
