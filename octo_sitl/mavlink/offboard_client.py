"""An offboard (companion-computer) MAVLink client of an autopilot: telemetry in, setpoints and
commands out. Works against PX4 (SITL or hardware) and octo-sitl's own autopilot.

Protocol only: it decodes telemetry into `VehicleSample`s and encodes setpoints; the flight
logic lives in `octo_sitl.sim.companion`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from octo_sitl.errors import ConfigError

COMPANION_SYSTEM_ID = 245  # as MAVSDK's default for an onboard computer
COMPANION_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
ARM_FORCE_MAGIC = 21196

# SET_ATTITUDE_TARGET type_mask: ignore body roll/pitch/yaw rates.
ATT_IGNORE_RATES = 0b0000_0111
ATT_IGNORE_ATTITUDE = 0b1000_0000
# SET_POSITION_TARGET_LOCAL_NED type_mask: use position and yaw only.
POS_ONLY_MASK = 0b0000_1001_1111_1000


class AutopilotTimeout(RuntimeError):
    """The autopilot did not answer in time; the message says what was awaited."""


@dataclass(frozen=True)
class VehicleSample:
    """The autopilot's estimate at `time_usec` (its boot clock = sim time in SITL)."""

    time_usec: int
    position: tuple[float, float, float]  # m, NED (LOCAL_POSITION_NED)
    velocity: tuple[float, float, float]  # m/s, NED
    attitude: tuple[float, float, float]  # phi, theta, psi, rad (ATTITUDE)
    body_rates: tuple[float, float, float]  # rad/s, FRD


def mavutil_url(connect: str) -> str:
    """Accept both mavutil (`udpin:0.0.0.0:14540`) and MAVSDK (`udpin://0.0.0.0:14540`)
    connection strings; return the mavutil form."""
    url = connect.strip()
    for scheme in ("udpin", "udpout", "udp", "tcpin", "tcp", "serial"):
        if url.startswith(f"{scheme}://"):
            url = f"{scheme}:{url[len(scheme) + 3:]}"
            break
    if not url or ":" not in url:
        raise ConfigError(f"--connect {connect!r}: expected e.g. udpin:0.0.0.0:14540")
    return url


class OffboardClient:
    """A pymavlink connection to one autopilot (target sysid/compid from its heartbeat)."""

    def __init__(self, connect: str, *, signing_key: bytes | None = None,
                 source_system: int = COMPANION_SYSTEM_ID,
                 source_component: int = COMPANION_COMPONENT_ID) -> None:
        url = mavutil_url(connect)
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                                   source_component=source_component,
                                                   dialect="common", autoreconnect=True)
        except OSError as e:
            raise ConfigError(f"--connect {connect!r}: {e.strerror or e}") from None
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.target_system = 1
        self.target_component = 1
        self._pos: mavlink.MAVLink_local_position_ned_message | None = None
        self._att: mavlink.MAVLink_attitude_message | None = None
        self.last: dict[str, mavlink.MAVLink_message] = {}

    def close(self) -> None:
        self.conn.close()

    # -- receiving -------------------------------------------------------------------------

    def _recv(self, timeout: float) -> mavlink.MAVLink_message | None:
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        if msg is None or msg.get_type() == "BAD_DATA":
            return None
        if msg.get_srcSystem() != self.target_system and msg.get_type() != "HEARTBEAT":
            return None
        self.last[msg.get_type()] = msg
        return msg

    def wait_heartbeat(self, timeout: float) -> mavlink.MAVLink_heartbeat_message:
        """The first autopilot HEARTBEAT (not a GCS or another companion's)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self._recv(min(0.5, max(0.0, deadline - time.monotonic())))
            if (msg is not None and msg.get_type() == "HEARTBEAT"
                    and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID):
                self.target_system = msg.get_srcSystem()
                self.target_component = msg.get_srcComponent()
                return msg
        raise AutopilotTimeout(f"no autopilot HEARTBEAT within {timeout:g} s")

    def wait_for(self, predicate, timeout: float, what: str):
        """Receive until `predicate(msg)` is true; returns that message."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self._recv(min(0.5, max(0.0, deadline - time.monotonic())))
            if msg is not None and predicate(msg):
                return msg
        raise AutopilotTimeout(f"timed out after {timeout:g} s waiting for {what}")

    def next_sample(self, timeout: float) -> VehicleSample:
        """The next LOCAL_POSITION_NED + ATTITUDE pair with the same time_boot_ms."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self._recv(min(0.5, max(0.0, deadline - time.monotonic())))
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self._pos = msg
            elif kind == "ATTITUDE":
                self._att = msg
            else:
                continue
            p, a = self._pos, self._att
            if p is not None and a is not None and p.time_boot_ms == a.time_boot_ms:
                self._pos = self._att = None
                values = (p.x, p.y, p.z, p.vx, p.vy, p.vz, a.roll, a.pitch, a.yaw,
                          a.rollspeed, a.pitchspeed, a.yawspeed)
                if not all(map(math.isfinite, values)):
                    continue
                return VehicleSample(p.time_boot_ms * 1000, (p.x, p.y, p.z), (p.vx, p.vy, p.vz),
                                     (a.roll, a.pitch, a.yaw),
                                     (a.rollspeed, a.pitchspeed, a.yawspeed))
        raise AutopilotTimeout(f"no LOCAL_POSITION_NED + ATTITUDE within {timeout:g} s")

    # -- commands --------------------------------------------------------------------------

    def command(self, command: int, *params: float, timeout: float = 0.5,
                retries: int = 6) -> int:
        """COMMAND_LONG with retries until its COMMAND_ACK; returns MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self.conn.mav.command_long_send(self.target_system, self.target_component, command,
                                            attempt, *p)
            try:
                ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK"
                                    and m.command == command, timeout, f"ACK of {command}")
            except AutopilotTimeout:
                continue
            return int(ack.result)
        raise AutopilotTimeout(f"command {command} not acknowledged after {retries} tries")

    def set_message_interval(self, message_id: int, interval_us: int) -> int:
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_us)

    def set_offboard_mode(self) -> int:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0)

    def arm(self, arm: bool = True, force: bool = False) -> int:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                            ARM_FORCE_MAGIC if force else 0.0)

    def land(self) -> int:
        return self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan,
                            math.nan)

    # -- setpoints -------------------------------------------------------------------------

    def send_actuators(self, time_usec: int, motors: tuple[float, ...]) -> None:
        """SET_ACTUATOR_CONTROL_TARGET group 0: motors 1..8 in [0, 1]."""
        controls = list(motors[:8]) + [0.0] * (8 - len(motors[:8]))
        self.conn.mav.set_actuator_control_target_send(time_usec, 0, self.target_system,
                                                       self.target_component, controls)

    def send_attitude(self, time_usec: int, quaternion: tuple[float, float, float, float],
                      thrust: float) -> None:
        """SET_ATTITUDE_TARGET: attitude (w, x, y, z) + normalised thrust, rates ignored."""
        self.conn.mav.set_attitude_target_send(
            int(time_usec // 1000) & 0xFFFFFFFF, self.target_system, self.target_component,
            ATT_IGNORE_RATES, list(quaternion), 0.0, 0.0, 0.0, thrust)

    def send_position(self, time_usec: int, position: tuple[float, float, float],
                      yaw: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: position + yaw (the hold setpoint before OFFBOARD)."""
        self.conn.mav.set_position_target_local_ned_send(
            int(time_usec // 1000) & 0xFFFFFFFF, self.target_system, self.target_component,
            mavlink.MAV_FRAME_LOCAL_NED, POS_ONLY_MASK, *position, 0, 0, 0, 0, 0, 0, yaw, 0)
