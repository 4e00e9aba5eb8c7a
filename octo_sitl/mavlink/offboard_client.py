"""An offboard (companion-computer) MAVLink client of an autopilot: telemetry in, setpoints and
commands out. Works against PX4 (SITL or hardware) and octo-sitl's own autopilot.

Protocol only: it decodes telemetry into `VehicleSample`s and encodes setpoints; the flight
logic lives in `octo_sitl.sim.companion`.
"""

from __future__ import annotations

import errno
import math
import os
import select
import time
from collections import deque
from dataclasses import dataclass

# MAVLink 2 from the first packet (mavutil picks the dialect module when connecting)
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.errors import ConfigError  # noqa: E402
from octo_sitl.mavlink.simulator_link import FastDecoder, FastPacker  # noqa: E402

COMPANION_SYSTEM_ID = 245  # as MAVSDK's default for an onboard computer
COMPANION_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
PX4_CUSTOM_MODE_OFFBOARD = 6 << 16  # custom_mode = main << 16 | sub << 24 (SPEC §9)
PX4_CUSTOM_MODE_AUTO_LAND = (4 << 16) | (6 << 24)
MAV_LANDED_STATE_ON_GROUND = 1
ARM_FORCE_MAGIC = 21196

# SET_ATTITUDE_TARGET type_mask: ignore body roll/pitch/yaw rates.
ATT_IGNORE_RATES = 0b0000_0111
ATT_IGNORE_ATTITUDE = 0b1000_0000
# SET_POSITION_TARGET_LOCAL_NED type_mask: use position and yaw only.
POS_ONLY_MASK = 0b0000_1001_1111_1000


# The per-step messages go through simulator_link's fast codec (equal to pymavlink's, tested in
# mavlink_tests/test_fast_mavlink.py): the two telemetry messages in, the setpoints out.
_TELEMETRY = FastDecoder([mavlink.MAVLink_attitude_message,
                          mavlink.MAVLink_local_position_ned_message])
_ACTUATOR_TARGET = FastPacker(mavlink.MAVLink_set_actuator_control_target_message)
_ATTITUDE_TARGET = FastPacker(mavlink.MAVLink_set_attitude_target_message)
_UDP_MAX = 65535  # as mavutil's UDP_MAX_PACKET_LEN
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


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
        self._pos = None  # LOCAL_POSITION_NED waiting for its ATTITUDE (message or record)
        self._att = None
        self.last: dict[str, mavlink.MAVLink_message] = {}
        self.autopilot_heartbeat: mavlink.MAVLink_heartbeat_message | None = None
        self.heartbeats = 0  # autopilot HEARTBEATs received (to tell a fresh one from a stale)
        self.status_texts: list[str] = []  # STATUSTEXT of the autopilot, in order
        # UDP (the SITL links): datagrams are read here instead of by recv_match; other
        # transports (TCP, serial) keep mavutil's receive loop
        conn = self.conn
        self._queue: deque = deque()
        self._udp = isinstance(conn, mavutil.mavudp) and conn.WIRE_PROTOCOL_VERSION == "2.0"
        if self._udp:
            self._poll = select.poll()
            self._poll.register(conn.port.fileno(), select.POLLIN)

    def close(self) -> None:
        self.conn.close()

    # -- receiving -------------------------------------------------------------------------

    def _next_message(self, timeout: float):
        """The next message (BAD_DATA included) within `timeout` s: mavutil's
        recv_match(blocking=True), or on UDP the same messages read by `_read_datagram`, where
        fast-decoded telemetry comes as a `(msg_id, seq, sysid, compid, record)` tuple."""
        if not self._udp:
            return self.conn.recv_match(blocking=True, timeout=timeout)
        queue = self._queue
        deadline = time.monotonic() + timeout
        while not queue:
            left = deadline - time.monotonic()
            read = bool(self._poll.poll(max(0.0, left) * 1000.0)) and self._read_datagram()
            if not read and left <= 0:
                return None
        return queue.popleft()

    def _read_datagram(self) -> bool:
        """Read one pending datagram and queue its messages as mavudp.recv_msg does (the
        sender becomes a client, pymavlink parses, mavutil posts each message); False when
        none was pending. Its leading ATTITUDE / LOCAL_POSITION_NED frames go to the fast
        decoder instead (the same fields as pymavlink's; they skip mavutil's per-message
        bookkeeping) when pymavlink holds no partial frame and has no signing or callback
        set up."""
        conn = self.conn
        try:
            data, addr = conn.port.recvfrom(_UDP_MAX)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return False
            raise
        if conn.udp_server:
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif conn.broadcast:
            conn.last_address = addr
        if data and conn.first_byte:
            conn.auto_mavlink_version(data)
        mav = conn.mav
        queue = self._queue
        rest = data
        if (mav.buf_len() == 0 and mav.callback is None and mav.signing.secret_key is None
                and type(mav) is mavlink.MAVLink):
            n = len(queue)
            pos = _TELEMETRY.leading(data, queue)
            if pos:
                mav.total_bytes_received += pos
                mav.total_packets_received += len(queue) - n
                rest = data[pos:]
        if rest:
            m = mav.parse_char(rest)
            while m is not None:
                conn.post_message(m)
                queue.append(m)
                m = mav.parse_char(b"")
        return True

    def _accept(self, item):
        """A received item as the pymavlink message the callers see (None: ignored): from
        the target system (or a HEARTBEAT), not BAD_DATA; kept in `last` by type."""
        if type(item) is tuple:  # fast-decoded telemetry
            msg_id, seq, sysid, compid, record = item
            if sysid != self.target_system:
                return None
            msg = mavlink.mavlink_map[msg_id](*record)
            msg._header = mavlink.MAVLink_header(msg_id, 0, 0, 0, seq, sysid, compid)
        else:
            msg = item
            if msg.get_type() == "BAD_DATA":
                return None
            kind = msg.get_type()
            if msg.get_srcSystem() != self.target_system:
                return msg if kind == "HEARTBEAT" else None
            if kind == "HEARTBEAT" and msg.get_srcComponent() == self.target_component:
                self.autopilot_heartbeat = msg
                self.heartbeats += 1
            elif kind == "STATUSTEXT":
                self.status_texts.append(msg.text)
        self.last[msg.get_type()] = msg
        return msg

    # -- the autopilot's state (from its HEARTBEAT and EXTENDED_SYS_STATE) ------------------

    @property
    def armed(self) -> bool | None:
        """The armed bit of the autopilot's last HEARTBEAT (None before one arrived)."""
        hb = self.autopilot_heartbeat
        return None if hb is None else bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        """PX4 custom_mode of the autopilot's last HEARTBEAT (None before one arrived)."""
        hb = self.autopilot_heartbeat
        return None if hb is None else int(hb.custom_mode)

    @property
    def on_ground(self) -> bool:
        """EXTENDED_SYS_STATE landed_state is ON_GROUND (the autopilot's land detector)."""
        ext = self.last.get("EXTENDED_SYS_STATE")
        return ext is not None and ext.landed_state == MAV_LANDED_STATE_ON_GROUND

    def _recv(self, timeout: float) -> mavlink.MAVLink_message | None:
        item = self._next_message(timeout)
        return None if item is None else self._accept(item)

    def wait_heartbeat(self, timeout: float) -> mavlink.MAVLink_heartbeat_message:
        """The first autopilot HEARTBEAT (not a GCS or another companion's)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self._recv(min(0.5, max(0.0, deadline - time.monotonic())))
            if (msg is not None and msg.get_type() == "HEARTBEAT"
                    and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID):
                self.target_system = msg.get_srcSystem()
                self.target_component = msg.get_srcComponent()
                self.autopilot_heartbeat = msg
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
        """The next LOCAL_POSITION_NED + ATTITUDE pair with the same time_boot_ms. (Pairs
        decoded on the fast path are not copied into `last`.)"""
        deadline = time.monotonic() + timeout
        target = self.target_system
        while time.monotonic() < deadline:
            item = self._next_message(min(0.5, max(0.0, deadline - time.monotonic())))
            if item is None:
                continue
            if type(item) is tuple:  # fast-decoded telemetry: (id, seq, sysid, compid, fields)
                if item[2] != target:
                    continue
                kind, msg = item[0], item[4]
            else:
                msg = self._accept(item)
                if msg is None:
                    continue
                kind = msg.get_msgId()
            if kind == MSG_LOCAL_POSITION_NED:
                self._pos = msg
            elif kind == MSG_ATTITUDE:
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

    def set_global_origin(self, latitude_deg: float, longitude_deg: float,
                          altitude_m: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN (no acknowledgement): EKF2's origin where it has no GPS."""
        self.conn.mav.set_gps_global_origin_send(
            self.target_system, round(latitude_deg * 1e7), round(longitude_deg * 1e7),
            round(altitude_m * 1000.0), 0)

    def land(self) -> int:
        return self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan,
                            math.nan)

    # -- setpoints -------------------------------------------------------------------------

    def _send(self, packer: FastPacker, values: tuple) -> None:
        """As conn.mav.<message>_send(*values): pack with the fast codec (byte-identical to
        pymavlink, signed when signing is set up), write to the link, count."""
        mav = self.conn.mav
        if (type(mav) is not mavlink.MAVLink or mav.send_callback is not None
                or len(values) != packer.n_fields):
            mav.send(packer.cls(*values))
            return
        buf = packer.pack(mav, values)
        self.conn.write(buf)
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)

    def send_actuators(self, time_usec: int, motors: tuple[float, ...]) -> None:
        """SET_ACTUATOR_CONTROL_TARGET group 0: motors 1..8 in [0, 1]."""
        controls = list(motors[:8]) + [0.0] * (8 - len(motors[:8]))
        self._send(_ACTUATOR_TARGET, (time_usec, 0, self.target_system,
                                      self.target_component, controls))

    def send_attitude(self, time_usec: int, quaternion: tuple[float, float, float, float],
                      thrust: float) -> None:
        """SET_ATTITUDE_TARGET: attitude (w, x, y, z) + normalised thrust, rates ignored."""
        self._send(_ATTITUDE_TARGET, (int(time_usec // 1000) & 0xFFFFFFFF, self.target_system,
                                      self.target_component, ATT_IGNORE_RATES, list(quaternion),
                                      0.0, 0.0, 0.0, thrust))

    def send_position(self, time_usec: int, position: tuple[float, float, float],
                      yaw: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: position + yaw (the hold setpoint before OFFBOARD)."""
        self.conn.mav.set_position_target_local_ned_send(
            int(time_usec // 1000) & 0xFFFFFFFF, self.target_system, self.target_component,
            mavlink.MAV_FRAME_LOCAL_NED, POS_ONLY_MASK, *position, 0, 0, 0, 0, 0, 0, yaw, 0)
