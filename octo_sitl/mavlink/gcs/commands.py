"""The command protocol: COMMAND_LONG / COMMAND_INT -> one handler per MAV_CMD, COMMAND_ACK,
and the vehicle commands (arm/disarm, take-off, land, return, reposition). PX4:
src/modules/mavlink/mavlink_receiver.cpp `handle_message_command_*` and
src/modules/commander/Commander.cpp `handle_command`.

Every microservice adds its commands with `register(MAV_CMD, handler)`; a handler gets
(link, params p1..p7 (COMMAND_INT: x, y as float), frame (None for COMMAND_LONG), follow) and
returns (MAV_RESULT, reason). Messages that must go out after the COMMAND_ACK are appended to
`follow` as callables. A denial's reason goes out as STATUSTEXT.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from octo_sitl.autopilot.interface import CommandResult
from octo_sitl.mavlink.gcs.core import Dispatch, finite
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link

Params = tuple[float, float, float, float, float, float, float]
CommandHandler = Callable[[Link, Params, "int | None", list], tuple[CommandResult, str]]

FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2: bypass the checks (PX4)
_INT32_MAX = float(2**31 - 1)  # COMMAND_INT x, y: "not set"
_NAN_AS_INT = float(0x7FF80000)  # a float NaN's bits sent as int32 (PX4 denies it)
_RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


class Commands:
    """COMMAND_LONG / COMMAND_INT dispatch and the vehicle commands."""

    def __init__(self, ep: Dispatch) -> None:
        self.ep = ep
        self.handlers: dict[int, CommandHandler] = {}
        ep.on(mavlink.MAVLINK_MSG_ID_COMMAND_LONG, self._on_command_long)
        ep.on(mavlink.MAVLINK_MSG_ID_COMMAND_INT, self._on_command_int)
        reg = self.register
        reg(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, self._arm_disarm)
        reg(mavlink.MAV_CMD_NAV_TAKEOFF,
            lambda lk, p, frame, follow: ep.core.takeoff(self.takeoff_altitude(p[6], frame)))
        reg(mavlink.MAV_CMD_NAV_LAND, lambda lk, p, frame, follow: ep.core.land())
        reg(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            lambda lk, p, frame, follow: ep.core.return_to_launch())
        reg(mavlink.MAV_CMD_DO_REPOSITION, self._reposition)

    def register(self, command: int, handler: CommandHandler) -> None:
        """Handle MAV_CMD `command` with `handler` (one handler per command)."""
        if command in self.handlers:
            raise ValueError(f"command {command} has a handler already")
        self.handlers[command] = handler

    # -- the protocol

    def _on_command_long(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(lk, m, int(m.command), p, None)

    def _on_command_int(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(lk, m, int(m.command), p, int(m.frame))

    def _command(self, lk: Link, m: mavlink.MAVLink_message, cmd: int, p: Params,
                 frame: int | None) -> None:
        lk.stats.commands += 1
        follow: list[Callable[[], None]] = []
        handler = self.handlers.get(cmd)
        try:
            if handler is None:
                result, reason = CommandResult.UNSUPPORTED, ""
            else:
                result, reason = handler(lk, p, frame, follow)
        except (ValueError, TypeError, OverflowError):
            lk.stats.invalid += 1
            result, reason = CommandResult.DENIED, "invalid command parameters"
        self.ep.changed()
        lk.emit(mavlink.MAVLink_command_ack_message(
            cmd, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        for f in follow:
            f()
        if result != CommandResult.ACCEPTED and reason:
            critical = result in (CommandResult.DENIED, CommandResult.TEMPORARILY_REJECTED)
            self.ep.statustext(mavlink.MAV_SEVERITY_CRITICAL if critical
                               else mavlink.MAV_SEVERITY_WARNING, reason)

    # -- vehicle commands

    def _arm_disarm(self, lk: Link, p: Params, frame: int | None,
                    follow: list) -> tuple[CommandResult, str]:
        core = self.ep.core
        force = p[1] == FORCE_MAGIC
        if p[0] == 1.0:
            return core.arm(force)
        if p[0] == 0.0:
            return core.disarm(force)
        lk.stats.invalid += 1
        return CommandResult.DENIED, "arm/disarm: param1 must be 0 or 1"

    def home_altitude(self) -> float:
        """Home's altitude AMSL, m (the estimate's origin when home is not set)."""
        s = self.ep.vehicle()
        return s.home[2] if s.home is not None else s.altitude_amsl_m + s.position[2]

    def takeoff_altitude(self, z: float, frame: int | None) -> float | None:
        """NAV_TAKEOFF's altitude above home (param7 is AMSL, or relative for COMMAND_INT in a
        relative-altitude frame); None (MIS_TAKEOFF_ALT) when unset or not above home."""
        if not math.isfinite(z):
            return None
        rel = z if frame in _RELATIVE_FRAMES else z - self.home_altitude()
        return rel if rel > 0.0 else None

    def _reposition(self, lk: Link, p: Params, frame: int | None,
                    follow: list) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_REPOSITION (QGC's "go to location"): param1 ground speed (m/s; -1 or
        NaN: MPC_XY_CRUISE, navigator_main.cpp), param4 yaw (deg, NaN keep),
        param5/6 lat/lon (deg; degE7 in COMMAND_INT; NaN: here), param7 altitude (AMSL, or
        relative in a relative frame; NaN: keep). PX4 (Commander.cpp, navigator_main.cpp)
        switches to Hold at the new point (param2 bit MAV_DO_REPOSITION_FLAGS_CHANGE_MODE is
        how QGC asks for it; PX4 changes mode in any case when armed)."""
        reposition = getattr(self.ep.core, "reposition", None)
        if reposition is None:
            return CommandResult.UNSUPPORTED, ""
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:  # COMMAND_INT: x, y in degE7
            if p[4] == _NAN_AS_INT and p[5] == _NAN_AS_INT:
                # PX4 mavlink_receiver.cpp handle_message_command_int: "looks like NAN was by
                # accident sent as int": DENIED
                return CommandResult.DENIED, "reposition: x/y invalid (NaN sent as int)"
            lat, lon = lat * 1e-7, lon * 1e-7
            if (p[4] == 0 and p[5] == 0) or (p[4] == _INT32_MAX and p[5] == _INT32_MAX):
                # PX4: INT32_MAX for x and y means "ignore it" (NaN, mavlink_receiver.cpp);
                # 0, 0 "no position"
                lat = lon = math.nan
        if math.isfinite(lat) != math.isfinite(lon):
            return CommandResult.DENIED, "reposition: latitude and longitude both or neither"
        if math.isfinite(lat) and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return CommandResult.DENIED, "reposition: coordinates out of range"
        rel = None
        if math.isfinite(alt):
            rel = alt if frame in _RELATIVE_FRAMES else alt - self.home_altitude()
        yaw = math.radians(p[3]) if finite(p[3]) else None
        speed = p[0] if finite(p[0]) and p[0] > 0 else None
        return reposition(lat if math.isfinite(lat) else None,
                          lon if math.isfinite(lon) else None, rel, yaw, speed)
