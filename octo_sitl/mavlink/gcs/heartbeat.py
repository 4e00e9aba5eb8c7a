"""Heartbeat, flight modes and identity: HEARTBEAT (base_mode flags per mode as PX4 derives
them from vehicle_control_mode, PX4 custom_mode), SET_MODE and MAV_CMD_DO_SET_MODE,
AUTOPILOT_VERSION and PROTOCOL_VERSION. PX4: src/modules/mavlink/streams/HEARTBEAT.hpp,
AUTOPILOT_VERSION.hpp, PROTOCOL_VERSION.hpp; mode numbers SPEC §9.
"""

from __future__ import annotations

import struct

from octo_sitl.autopilot.interface import CommandResult, FlightMode, VehicleStatus
from octo_sitl.mavlink.gcs.commands import Commands
from octo_sitl.mavlink.gcs.core import Dispatch, finite
from octo_sitl.mavlink.gcs.ids import (
    AUTOPILOT_VERSION,
    CAPABILITIES,
    FLIGHT_SW_VERSION,
    HEARTBEAT,
    MAV_AUTOPILOT_PX4,
    MAV_TYPE_OCTOROTOR,
    PROTOCOL_VERSION,
    PROTOCOL_VERSION_CRC,
    mavlink,
)
from octo_sitl.mavlink.gcs.telemetry import Telemetry
from octo_sitl.mavlink.gcs.transport import Link

F_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
_F_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128
_F_MANUAL = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # 64
_F_STAB = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED  # 16
_F_AUTO = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
           | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
_MODE_FLAGS = {
    FlightMode.MANUAL: _F_MANUAL | _F_STAB, FlightMode.STABILIZED: _F_MANUAL | _F_STAB,
    FlightMode.ALTCTL: _F_MANUAL | _F_STAB, FlightMode.POSCTL: _F_MANUAL | _F_STAB,
    FlightMode.OFFBOARD: _F_STAB,
    # PX4 v1.15 commander px4_custom_mode.h get_px4_custom_mode: NAVIGATION_STATE_ORBIT
    FlightMode.ORBIT: _F_MANUAL | _F_STAB | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED,
}
_PROTOCOL_PAYLOAD = struct.pack("<HHH8s8s", 200, 100, 200, b"\0" * 8, b"\0" * 8)


class Heartbeat:
    """HEARTBEAT, modes and identity messages."""

    def __init__(self, ep: Dispatch, commands: Commands, telemetry: Telemetry) -> None:
        self.ep = ep
        self._m_proto = mavlink.MAVLink_message(PROTOCOL_VERSION, "PROTOCOL_VERSION")
        telemetry.builders[HEARTBEAT] = self.message
        telemetry.builders[AUTOPILOT_VERSION] = self.autopilot_version
        telemetry.requestable[PROTOCOL_VERSION] = self.emit_protocol_version
        ep.on(mavlink.MAVLINK_MSG_ID_SET_MODE, self._on_set_mode)
        reg = commands.register
        reg(mavlink.MAV_CMD_DO_SET_MODE,
            lambda lk, p, frame, follow: self.set_mode(p[0], p[1], p[2]))
        reg(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, self._cmd_capabilities)
        reg(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, self._cmd_protocol_version)

    def message(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        """The HEARTBEAT of status `s`."""
        mode = s.mode
        flags = F_CUSTOM | _MODE_FLAGS.get(mode, _F_AUTO)
        if s.armed:
            flags |= _F_ARMED
            state = mavlink.MAV_STATE_ACTIVE
        else:
            state = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            MAV_TYPE_OCTOROTOR, MAV_AUTOPILOT_PX4, flags, int(mode) & 0xFFFFFFFF, state, 3)

    def autopilot_version(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        uid = 0x4F43544F00000000 | self.ep.system_id  # "OCTO" + system id
        return mavlink.MAVLink_autopilot_version_message(
            self.capabilities(), FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0, [0] * 8, [0] * 8,
            [0] * 8, 0, 0, uid, [0] * 18)

    def capabilities(self) -> int:
        """MAV_PROTOCOL_CAPABILITY bits (ids.CAPABILITIES)."""
        return CAPABILITIES

    def emit_protocol_version(self, lk: Link) -> None:
        lk.emit_raw(self._m_proto, PROTOCOL_VERSION_CRC, _PROTOCOL_PAYLOAD)

    def _cmd_capabilities(self, lk: Link, p: tuple, frame: int | None,
                          follow: list) -> tuple[CommandResult, str]:
        follow.append(lambda: lk.emit(self.autopilot_version(self.ep.vehicle())))
        return CommandResult.ACCEPTED, ""

    def _cmd_protocol_version(self, lk: Link, p: tuple, frame: int | None,
                              follow: list) -> tuple[CommandResult, str]:
        follow.append(lambda: self.emit_protocol_version(lk))
        return CommandResult.ACCEPTED, ""

    def set_mode(self, base: float, main: float, sub: float) -> tuple[CommandResult, str]:
        """DO_SET_MODE's (base_mode, PX4 main mode, sub mode) to the core."""
        if not finite(base, main, sub) or not (0 <= main < 256 and 0 <= sub < 256):
            return CommandResult.DENIED, "set mode: bad mode numbers"
        if not int(base) & F_CUSTOM:
            return CommandResult.UNSUPPORTED, "set mode: only PX4 custom modes are supported"
        custom = (int(main) << 16) | (int(sub) << 24)
        try:
            mode = FlightMode(custom)
        except ValueError:
            return CommandResult.UNSUPPORTED, f"mode {int(main)}/{int(sub)} not supported"
        return self.ep.core.set_mode(int(mode))

    def _on_set_mode(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        """SET_MODE (QGC's way of changing modes): no ack, the heartbeat shows the result."""
        ep = self.ep
        if m.target_system not in (0, ep.system_id):
            lk.stats.wrong_target += 1
            return
        custom = int(m.custom_mode)
        res, reason = self.set_mode(float(m.base_mode), float((custom >> 16) & 0xFF),
                                    float((custom >> 24) & 0xFF))
        ep.changed()
        if res != CommandResult.ACCEPTED and reason:
            ep.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)
