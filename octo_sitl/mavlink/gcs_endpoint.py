"""The fake autopilot's ground-station and API endpoints: MAVLink only, no physics, no control.

Two UDP links, as PX4 SITL has them (`px4-rc.mavlink`):

- GCS link ("normal" stream profile): binds 127.0.0.1:18570, sends to 127.0.0.1:14550
  (QGroundControl, MAVProxy).
- API link ("onboard" profile): binds 127.0.0.1:14580, sends to 127.0.0.1:14540 (MAVSDK,
  MAVROS, the companion).

Each link also sends to every address a valid packet came from (a few peers at most; silent
peers expire). We are system 1, component 1, autopilot MAV_AUTOPILOT_PX4, type octorotor.

Everything is driven by `service(time_usec)`, which the runner calls once per lockstep step:
it reads and handles the pending datagrams of both links (bounded per call), forwards the
core's events (STATUSTEXT, MISSION_ITEM_REACHED), advances the parameter and mission
transfers and sends every stream due at sim time `time_usec`. Streams are paced in sim time
(PX4's clocks are sim time in SITL, SPEC §7); the mission protocol's retry and timeout need
both sim and wall time to elapse, so neither a fast nor a slow simulation breaks a transfer.
All messages of one call go out in one datagram per peer (MAVLink allows several messages per
UDP datagram; PX4, MAVSDK, QGC and pymavlink parse them).

Parameters (PARAM_*) are PX4's: REAL32 as float, INT32 bytewise in the float field
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which MAVSDK and QGC assume for PX4).
Missions: mission type 0 only (fence/rally downloads are empty, uploads UNSUPPORTED).

Robustness: every datagram is parsed on its own (a torn or forged frame cannot swallow the
next datagram); bad CRCs, garbage, unknown ids, wrong targets and non-finite setpoints are
counted and dropped. At most `max_datagrams` datagrams and `max_messages` messages per link
are handled per call; the rest of an oversized datagram is dropped (counted) and the kernel's
own drops on a full socket buffer are read through SO_MEMINFO (`kernel_drops`, Linux).

Signing (`signing_key`, 32 bytes): MAVLink 2 signing on both links. Outgoing messages are
signed (link id 0 GCS, 1 API; timestamps from the wall clock, 10 us since 2015-01-01);
incoming messages must carry a valid signature with a timestamp newer than the last one of
their (link id, system, component) stream (a new stream may be at most 60 s behind our clock).
Nothing unsigned is accepted except RADIO_STATUS (the signing spec's allowance for a local
radio; we do not act on it). Rejected messages are counted and never answered, and their
sender is not added as a peer. `signing_key_from_text` turns a 64-digit hex string or a
passphrase (SHA-256 of its UTF-8 bytes, as MAVProxy's `signing setup` and QGC derive it) into
a key.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import operator
import os
import select
import socket
import struct
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.autopilot.interface import (  # noqa: E402
    PARAM_INT32,
    PARAM_REAL32,
    ActuatorSetpoint,
    AttitudeSetpoint,
    CommandResult,
    FlightMode,
    MissionItem,
    MissionReached,
    Param,
    PositionSetpoint,
    StatusText,
    VehicleCore,
    VehicleKinematics,
    VehicleStatus,
)
from octo_sitl.mavlink.simulator_link import (  # noqa: E402
    FastPacker,
    FastUnpacker,
    clamp_int,
)

try:  # pymavlink's own CRC uses fastcrc when installed; call it directly (no object per CRC)
    from fastcrc import crc16 as _fastcrc16

    def _crc(buf: bytes, extra: bytes) -> int:
        return _fastcrc16.mcrf4xx(extra, _fastcrc16.mcrf4xx(buf, 0xFFFF))
except ImportError:  # pragma: no cover - fastcrc ships with the project's pymavlink
    def _crc(buf: bytes, extra: bytes) -> int:
        c = mavlink.x25crc(buf)
        c.accumulate(extra)
        return c.crc

# -- identity and ports (PX4 SITL defaults) ------------------------------------------------

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
GCS_PORT = 14550
API_PORT = 14540
GCS_LOCAL_PORT = 18570
API_LOCAL_PORT = 14580
MAV_TYPE_OCTOROTOR = mavlink.MAV_TYPE_OCTOROTOR  # 14
MAV_AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4  # 12
PX4_VERSION = (1, 15, 4)
FLIGHT_SW_VERSION = (PX4_VERSION[0] << 24) | (PX4_VERSION[1] << 16) | (PX4_VERSION[2] << 8) | 255
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)  # as PX4 minus FTP, flight termination, fence and rally, which we do not implement
MISSION_PLANNER_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190, accepted as mission target

# -- message ids ---------------------------------------------------------------------------

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
VFR_HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
PROTOCOL_VERSION = 300  # not in pymavlink's common.py; packed by hand (CRC extra 217)
_PROTOCOL_VERSION_CRC = 217
_PARAM_VALUE_CRC = mavlink.MAVLink_param_value_message.crc_extra  # 220

# Default stream rates (Hz) as PX4 v1.15 `configure_streams_to_default` sets them for the
# "normal" (GCS) and "onboard" (API) modes; HEARTBEAT 1 Hz on both. PX4 streams GPS_RAW_INT
# "unlimited" (each GPS update, 5-10 Hz) on onboard links: 10 Hz here. MISSION_CURRENT: 1 Hz
# and on every change, MISSION_ITEM_REACHED and STATUSTEXT as they happen.
NORMAL_RATES: dict[int, float] = {
    HEARTBEAT: 1.0, SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, ATTITUDE: 15.0,
    ATTITUDE_QUATERNION: 10.0, LOCAL_POSITION_NED: 1.0, GLOBAL_POSITION_INT: 5.0,
    GPS_RAW_INT: 5.0, HOME_POSITION: 0.5, BATTERY_STATUS: 0.5, VFR_HUD: 4.0,
    MISSION_CURRENT: 1.0,
}
ONBOARD_RATES: dict[int, float] = {
    HEARTBEAT: 1.0, SYS_STATUS: 5.0, EXTENDED_SYS_STATE: 5.0, ATTITUDE: 100.0,
    ATTITUDE_QUATERNION: 100.0, LOCAL_POSITION_NED: 100.0, GLOBAL_POSITION_INT: 50.0,
    GPS_RAW_INT: 10.0, HOME_POSITION: 0.5, BATTERY_STATUS: 0.5, VFR_HUD: 10.0,
    MISSION_CURRENT: 1.0,
}
STREAMABLE = frozenset(NORMAL_RATES)
_KINEMATIC_STREAMS = frozenset({ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED})
REQUESTABLE = STREAMABLE | {AUTOPILOT_VERSION, PROTOCOL_VERSION}
ALLOWED_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

# SYS_STATUS bits (MAV_SYS_STATUS_SENSOR)
_SENSOR_BITS = {
    "gyro": mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO,  # 1
    "accel": mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,  # 2
    "mag": mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,  # 4
    "baro": mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,  # 8
    "gps": mavlink.MAV_SYS_STATUS_SENSOR_GPS,  # 32
}
_CONTROL_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
)
_BATTERY_BIT = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
_PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK  # 1 << 28
_PRESENT = sum(_SENSOR_BITS.values()) | _CONTROL_BITS | _BATTERY_BIT | _PREARM_BIT

# HEARTBEAT base_mode (MAV_MODE_FLAG) per mode, as PX4 derives it from vehicle_control_mode
_F_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
_F_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128
_F_MANUAL = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # 64
_F_STAB = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED  # 16
_F_AUTO = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
           | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
_MODE_FLAGS = {
    FlightMode.MANUAL: _F_MANUAL | _F_STAB, FlightMode.STABILIZED: _F_MANUAL | _F_STAB,
    FlightMode.ALTCTL: _F_MANUAL | _F_STAB, FlightMode.POSCTL: _F_MANUAL | _F_STAB,
    FlightMode.OFFBOARD: _F_STAB,
}

# SET_POSITION_TARGET / SET_ATTITUDE_TARGET type_mask bits
_PT_POS = 0x7
_PT_VEL = 0x38
_PT_YAW = 1024
_AT_RATES = 0x7
_AT_THROTTLE = 64
_AT_ATTITUDE = 128

# mission protocol
MISSION_MAX_ITEMS = 1000
MISSION_RETRY_US = 250_000  # PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
MISSION_TIMEOUT_US = 5_000_000  # PX4 MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
MISSION_RETRIES = 5
_GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})  # MAV_FRAME_GLOBAL* (x, y in degE7)

# transport
PARAMS_PER_SERVICE = 20  # PARAM_VALUE per link per service() during a list download
MAX_PEERS = 4
PEER_TIMEOUT_S = 30.0
FLUSH_AT = 1400  # bytes: send the batch before it grows past one Ethernet frame
_SO_MEMINFO = getattr(socket, "SO_MEMINFO", 55)
_SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z
_STALE_STREAM = 6_000_000  # 60 s in 10 us units
_MAX_SIGNING_STREAMS = 64
_STATUSTEXT_MAX = 200
_STATUSTEXT_QUEUE = 256
_PARAM_VALUE = struct.Struct("<4sHH16sB")
_INT32 = struct.Struct("<i")
_FLOAT = struct.Struct("<f")
_PARAM_RAW = {  # MAV_PARAM_TYPE -> struct decoding the PARAM_SET value bytes (bytewise)
    1: struct.Struct("<B"), 2: struct.Struct("<b"), 3: struct.Struct("<H"),
    4: struct.Struct("<h"), 5: struct.Struct("<I"), 6: _INT32, 9: _FLOAT,
}
_CRC_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in mavlink.mavlink_map.items()}
# simulator_link's fast codec (byte-identical to pymavlink's pack and equal to its decode;
# mavlink_tests/test_fast_mavlink.py) for the messages of every step: the streams (classes
# without array fields, so that every error is pymavlink's) and the offboard setpoints.
_FAST_PACK = {cls: (FastPacker(cls), operator.attrgetter(*cls.fieldnames)) for cls in (
    mavlink.MAVLink_attitude_message, mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_global_position_int_message, mavlink.MAVLink_sys_status_message,
    mavlink.MAVLink_extended_sys_state_message, mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_vfr_hud_message, mavlink.MAVLink_gps_raw_int_message,
    mavlink.MAVLink_mission_current_message, mavlink.MAVLink_command_ack_message)
    if not any(cls.array_lengths)}
_FAST_DECODE = {cls.id: FastUnpacker(cls) for cls in (
    mavlink.MAVLink_set_actuator_control_target_message,
    mavlink.MAVLink_set_attitude_target_message,
    mavlink.MAVLink_set_position_target_local_ned_message)}


def signing_key_from_text(text: str) -> bytes:
    """A 32-byte signing key from 64 hex digits, else SHA-256 of the passphrase's UTF-8."""
    t = text.strip()
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    if not t:
        raise ValueError("signing passphrase must not be empty")
    return hashlib.sha256(t.encode("utf-8")).digest()


def _signing_now() -> int:
    """The MAVLink signing clock: 10 us units since 2015-01-01 (wall clock)."""
    return int((time.time() - _SIGNING_EPOCH) * 100_000)


def _f32(v: float) -> float:
    """v as something struct's 'f' packs: finite values beyond float32 become +-inf."""
    if v != v or -3.4e38 < v < 3.4e38:
        return v
    return math.copysign(math.inf, v)


def _finite(*vals: float) -> bool:
    for v in vals:
        if not math.isfinite(v):
            return False
    return True


def _text(v: object) -> str:
    if isinstance(v, bytes | bytearray):
        return bytes(v).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(v).split("\0", 1)[0]


# -- counters --------------------------------------------------------------------------------


@dataclass
class EndpointStats:
    """Counters of one link (or, summed, of both)."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0  # accepted (valid, signed when required) messages
    tx_messages: int = 0
    tx_datagrams: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0  # socket errors and messages that could not be encoded
    bad_crc: int = 0
    bad_frames: int = 0  # garbage bytes, torn frames, bad flags, undecodable payloads
    unknown: int = 0  # frames of message ids not in the common dialect
    unsigned_rejected: int = 0  # unsigned (or MAVLink 1) messages while signing is on
    bad_signature: int = 0  # wrong signature, or a replayed / stale signing timestamp
    wrong_target: int = 0  # addressed to another system or component
    invalid: int = 0  # NaN/inf or out-of-range setpoints and commands (ignored)
    unsupported: int = 0  # valid requests we cannot serve (frames, groups, type masks)
    ignored: int = 0  # valid messages that need no action (heartbeats, radio status, ...)
    dropped: int = 0  # messages dropped by the per-service bound
    kernel_drops: int = 0  # datagrams the kernel dropped on a full receive buffer
    commands: int = 0  # COMMAND_LONG / COMMAND_INT answered

    def add(self, other: EndpointStats) -> EndpointStats:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
        return self


# -- one UDP link ----------------------------------------------------------------------------


class _Link:
    """A UDP socket, its peers, encoder, stream schedule and counters."""

    def __init__(self, name: str, link_id: int, bind: tuple[str, int],
                 remote: tuple[str, int], rates: dict[int, float], sysid: int, compid: int,
                 key: bytes | None) -> None:
        self.name = name
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(bind)
        except OSError as e:
            sock.close()
            raise OSError(e.errno, f"{name} link: cannot bind UDP {bind[0]}:{bind[1]}: "
                                   f"{e.strerror}") from None
        sock.setblocking(False)
        self.sock = sock
        self.fd = sock.fileno()
        self.meminfo = sys.platform.startswith("linux")
        try:  # numeric once: sendto would resolve a name on every datagram
            remote = (socket.gethostbyname(remote[0]), remote[1])
        except OSError as e:
            sock.close()
            raise OSError(e.errno, f"{name} link: cannot resolve {remote[0]}: {e}") from None
        self.remote = remote
        self.peers: dict[tuple[str, int], float] = {}  # address -> wall time last heard
        self.targets: list[tuple[str, int]] = [remote]
        self.stats = EndpointStats()
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.decoder = mavlink.MAVLink(None)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = _signing_now()
        self.sign_streams: dict[tuple[int, int, int], int] = {}
        self.sign_clock = self.mav.signing.timestamp
        self.out = bytearray()
        self.default_rates = rates
        self.interval: dict[int, int] = {}
        self.due: dict[int, int] = {}
        for mid, hz in rates.items():
            self.interval[mid] = int(round(1e6 / hz)) if hz > 0 else -1
            self.due[mid] = 0
        self.next_due = 0
        self.param_next = 0  # list download cursor, [param_next, param_end)
        self.param_end = 0
        self.reached_resends = 0

    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def read_drops(self) -> None:
        """The kernel's count of datagrams dropped on this socket's full receive buffer
        (Linux SO_MEMINFO, SK_MEMINFO_DROPS)."""
        if not self.meminfo:
            return
        try:
            info = self.sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 36)
            self.stats.kernel_drops = struct.unpack_from("<9I", info)[8]
        except (OSError, struct.error):
            self.meminfo = False

    def heard(self, addr: tuple[str, int], wall: float) -> None:
        """A valid packet came from `addr`: answer it from now on."""
        peers = self.peers
        if addr == self.remote:
            return
        if addr not in peers:
            if len(peers) >= MAX_PEERS:
                del peers[min(peers, key=peers.__getitem__)]
            peers[addr] = wall
            self.targets = [self.remote, *peers]
        else:
            peers[addr] = wall

    def expire_peers(self, wall: float) -> None:
        old = [a for a, t in self.peers.items() if wall - t > PEER_TIMEOUT_S]
        if old:
            for a in old:
                del self.peers[a]
            self.targets = [self.remote, *self.peers]

    def reschedule(self, now: int) -> None:
        for mid in self.due:
            self.due[mid] = now
        self.next_due = now

    def close(self) -> None:
        self.sock.close()


@dataclass
class _Upload:
    """A mission upload in progress (we request items from the partner)."""

    link: _Link
    sysid: int
    compid: int
    count: int
    items: list[MissionItem]
    last_rx: tuple[int, float]  # (sim us, wall s) of the last item / count
    last_req: tuple[int, float]
    retries: int = 0


@dataclass
class _Download:
    """A mission download in progress (the partner requests items from us)."""

    link: _Link
    sysid: int
    compid: int
    items: list[MissionItem]
    last_rx: tuple[int, float]


# -- the endpoints ---------------------------------------------------------------------------


class GcsEndpoints:
    """The GCS (QGC/MAVProxy) and API (MAVSDK/companion) MAVLink links of the fake autopilot.

    `service(time_usec)` once per sim step; `sockets()` for the runner's select; `close()`.
    `stats` sums both links' counters, `link_stats[name]` holds each link's ("gcs", "api").
    """

    def __init__(self, core: VehicleCore, *, host: str = "127.0.0.1", gcs_port: int = GCS_PORT,
                 api_port: int = API_PORT, gcs_local_port: int = GCS_LOCAL_PORT,
                 api_local_port: int = API_LOCAL_PORT, signing_key: bytes | None = None,
                 bind_host: str = "127.0.0.1", system_id: int = SYSTEM_ID,
                 component_id: int = COMPONENT_ID, max_datagrams: int = 64,
                 max_messages: int = 256) -> None:
        if signing_key is not None:
            signing_key = bytes(signing_key)
            if len(signing_key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
        if not (1 <= system_id <= 255 and 1 <= component_id <= 255):
            raise ValueError("system and component ids must be in 1..255")
        self.core = core
        self.system_id = system_id
        self.component_id = component_id
        self.max_datagrams = max(1, int(max_datagrams))
        self.max_messages = max(1, int(max_messages))
        self._key = signing_key
        self.links: dict[str, _Link] = {}
        try:
            self.links["gcs"] = _Link("gcs", 0, (bind_host, gcs_local_port), (host, gcs_port),
                                      NORMAL_RATES, system_id, component_id, signing_key)
            self.links["api"] = _Link("api", 1, (bind_host, api_local_port), (host, api_port),
                                      ONBOARD_RATES, system_id, component_id, signing_key)
        except OSError:
            self.close()
            raise
        self._links = tuple(self.links.values())
        self._by_fd = {lk.sock.fileno(): lk for lk in self._links}
        self._poll = select.poll()
        for fd in self._by_fd:
            self._poll.register(fd, select.POLLIN)
        self._rxbuf = bytearray(65536)
        self._rxview = memoryview(self._rxbuf)
        self._now = 0
        self._wall = time.monotonic()
        self._status: VehicleStatus | None = None
        self._kin: VehicleKinematics | VehicleStatus | None = None
        self._core_kinematics = getattr(core, "kinematics", None)  # optional, cheaper
        self._last_peer_check = self._wall
        self._upload: _Upload | None = None
        self._download: _Download | None = None
        self._texts: deque[tuple[int, str]] = deque()
        self._text_id = 0
        self._last_reached = -1
        self._reached_at = 0
        self._mission_started = False
        self._last_current = -2
        self._param_names: list[str] = []
        self._budget = 0
        self.closed = False
        self._handlers: dict[int, Callable] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_ignored,
            mavlink.MAVLINK_MSG_ID_RADIO_STATUS: self._on_ignored,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: self._on_ignored,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            mavlink.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_mission_request,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_mission_request,
            mavlink.MAVLINK_MSG_ID_MISSION_ACK: self._on_mission_ack,
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._on_mission_set_current,
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_position_target,
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._on_attitude_target,
            mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: self._on_actuator_target,
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
        }
        self._builders: dict[int, Callable[[VehicleStatus], mavlink.MAVLink_message | None]] = {
            HEARTBEAT: self._heartbeat, SYS_STATUS: self._sys_status,
            ATTITUDE: self._attitude, ATTITUDE_QUATERNION: self._attitude_quaternion,
            LOCAL_POSITION_NED: self._local_position, GLOBAL_POSITION_INT: self._global_position,
            HOME_POSITION: self._home_position, GPS_RAW_INT: self._gps_raw,
            EXTENDED_SYS_STATE: self._extended_sys_state, BATTERY_STATUS: self._battery,
            VFR_HUD: self._vfr_hud, MISSION_CURRENT: self._mission_current,
            AUTOPILOT_VERSION: self._autopilot_version,
        }
        # pre-built messages of the high-rate streams, refilled in place
        self._m_att = mavlink.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0)
        self._m_attq = mavlink.MAVLink_attitude_quaternion_message(
            0, 1, 0, 0, 0, 0, 0, 0, [0.0, 0.0, 0.0, 0.0])
        self._m_lpos = mavlink.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, 0, 0)
        self._m_gpos = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0)
        self._m_param = mavlink.MAVLink_message(mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
                                                "PARAM_VALUE")
        self._m_proto = mavlink.MAVLink_message(PROTOCOL_VERSION, "PROTOCOL_VERSION")

    # -- public API

    def sockets(self) -> list[socket.socket]:
        """The links' non-blocking UDP sockets (readable when a datagram is pending)."""
        return [lk.sock for lk in self._links]

    def local_address(self, link: str) -> tuple[str, int]:
        """The (host, port) a link is bound to ("gcs" or "api")."""
        return self.links[link].address()

    @property
    def stats(self) -> EndpointStats:
        """Both links' counters summed."""
        total = EndpointStats()
        for lk in self._links:
            total.add(lk.stats)
        return total

    @property
    def link_stats(self) -> dict[str, EndpointStats]:
        return {name: lk.stats for name, lk in self.links.items()}

    def set_message_interval(self, link: str, msg_id: int, interval_us: int) -> bool:
        """As SET_MESSAGE_INTERVAL: > 0 interval, 0 the link's default, -1 off."""
        lk = self.links[link]
        if msg_id not in STREAMABLE or interval_us < -1:
            return False
        if interval_us == 0:
            hz = lk.default_rates.get(msg_id, 0.0)
            interval_us = int(round(1e6 / hz)) if hz > 0 else -1
        lk.interval[msg_id] = int(interval_us)
        lk.due[msg_id] = self._now
        lk.next_due = min(lk.next_due, self._now)
        return True

    def message_interval(self, link: str, msg_id: int) -> int:
        """The current interval of a stream in us (-1 off, 0 not a stream we have)."""
        return self.links[link].interval.get(msg_id, 0)

    def service(self, time_usec: int) -> None:
        """Handle every pending datagram (bounded), forward the core's events, advance the
        parameter and mission transfers and send the streams due at sim time `time_usec`."""
        if self.closed:
            return
        now = int(time_usec)
        if now < self._now:  # the simulation restarted: restart the schedules
            for lk in self._links:
                lk.reschedule(now)
        self._now = now
        self._wall = wall = time.monotonic()
        self._status = self._kin = None
        if self._key is not None:
            clock = _signing_now()
            for lk in self._links:
                if lk.mav.signing.timestamp < clock:
                    lk.mav.signing.timestamp = clock
                lk.sign_clock = max(clock, lk.mav.signing.timestamp)
        ready = self._poll.poll(0)
        if ready:
            fds = [fd for fd, _ in ready]
            for lk in self._links:
                if lk.fd in fds:  # (a link without input would only see EAGAIN)
                    self._receive(lk)
        events = self.core.drain_events()
        if events:
            self._handle_events(events)
        if self._texts:
            self._send_texts()
        if self._upload is not None or self._download is not None:
            self._mission_timeouts()
        links = self._links
        if now >= links[0].next_due or now >= links[1].next_due:
            cur = self._kinematic().mission_current
            if cur != self._last_current:  # MISSION_CURRENT on every change, as PX4
                self._last_current = cur
                self._emit_mission_current_all()
        for lk in links:
            if lk.param_next < lk.param_end:
                self._send_param_batch(lk)
            if now >= lk.next_due:
                self._send_streams(lk)
            if lk.out:
                self._flush(lk)
        if wall - self._last_peer_check > 1.0:
            self._last_peer_check = wall
            for lk in self._links:
                lk.expire_peers(wall)
                lk.read_drops()

    def close(self) -> None:
        """Close both sockets (idempotent)."""
        self.closed = True
        for lk in getattr(self, "links", {}).values():
            lk.close()

    def __enter__(self) -> GcsEndpoints:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receiving

    def _receive(self, lk: _Link) -> None:
        st = lk.stats
        recv = lk.sock.recvfrom_into
        view = self._rxview
        self._budget = self.max_messages
        for _ in range(self.max_datagrams):
            try:
                n, addr = recv(view)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors reported on the socket: nothing to read
                st.tx_errors += 1
                continue
            st.rx_datagrams += 1
            st.rx_bytes += n
            self._datagram(lk, bytes(view[:n]), addr)
            if self._budget <= 0:
                break  # the rest waits in the socket for the next call
        lk.read_drops()  # a full batch: maybe a flood, see what the kernel dropped

    def _datagram(self, lk: _Link, data: bytes, addr: tuple[str, int]) -> None:
        """Parse one datagram: every frame CRC- (and signature-) checked on its own."""
        st = lk.stats
        n = len(data)
        i = 0
        key = self._key
        while i < n:
            b = data[i]
            if b == 0xFD:
                if n - i < 12:
                    st.bad_frames += 1
                    return
                plen = data[i + 1]
                incompat = data[i + 2]
                if incompat & 0xFE:
                    st.bad_frames += 1
                    i = self._resync(data, i + 1)
                    continue
                signed = incompat & 1
                hdr = 10
                total = 12 + plen + (13 if signed else 0)
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            elif b == 0xFE:
                if n - i < 8:
                    st.bad_frames += 1
                    return
                plen = data[i + 1]
                signed = 0
                hdr = 6
                total = 8 + plen
                msgid = data[i + 5]
            else:
                st.bad_frames += 1
                i = self._resync(data, i + 1)
                continue
            if i + total > n:
                st.bad_frames += 1
                i = self._resync(data, i + 1)
                continue
            extra = _CRC_EXTRA.get(msgid)
            if extra is None:
                st.unknown += 1
                i += total
                continue
            end = i + hdr + plen
            if _crc(data[i + 1:end], extra) != data[end] | (data[end + 1] << 8):
                st.bad_crc += 1
                i = self._resync(data, i + 1)
                continue
            if self._budget <= 0:
                st.dropped += self._count_frames(data, i)
                return
            frame = data[i:i + total]
            i += total
            self._budget -= 1
            trusted = True
            if key is not None:
                if not signed:
                    if msgid not in ALLOWED_UNSIGNED:
                        st.unsigned_rejected += 1
                        continue
                    trusted = False  # allowed, but its sender does not become a peer
                elif not self._check_signature(lk, frame, hdr):
                    st.bad_signature += 1
                    continue
            fast = _FAST_DECODE.get(msgid) if b == 0xFD else None
            try:
                m = (fast.message(frame) if fast is not None
                     else lk.decoder.decode(bytearray(frame)))
            except Exception:  # noqa: BLE001 - a malformed payload must not stop the sim
                st.bad_frames += 1
                continue
            st.rx_messages += 1
            src = (m.get_srcSystem(), m.get_srcComponent())
            if src == (self.system_id, self.component_id):
                st.ignored += 1  # our own messages echoed by a router
                continue
            if trusted:
                lk.heard(addr, self._wall)
            handler = self._handlers.get(msgid)
            if handler is None:
                st.ignored += 1
                continue
            try:
                handler(lk, m)
            except (ValueError, TypeError, OverflowError, struct.error):
                st.invalid += 1

    @staticmethod
    def _count_frames(data: bytes, i: int) -> int:
        """How many frames the rest of a datagram holds (by their lengths only)."""
        n = len(data)
        k = 0
        while i < n:
            b = data[i]
            if b == 0xFD and i + 2 < n:
                i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            elif b == 0xFE and i + 1 < n:
                i += 8 + data[i + 1]
            else:
                i += 1
                continue
            k += 1
        return k

    @staticmethod
    def _resync(data: bytes, start: int) -> int:
        """Index of the next MAVLink start byte at or after `start` (len(data) if none)."""
        a = data.find(b"\xfd", start)
        b = data.find(b"\xfe", start)
        if a < 0:
            return b if b >= 0 else len(data)
        return a if b < 0 or a < b else b

    def _check_signature(self, lk: _Link, frame: bytes, hdr: int) -> bool:
        """MAVLink 2 signature and replay check; the stream's timestamp advances only for a
        valid signature (a forged packet cannot lock the stream out)."""
        key = self._key
        assert key is not None
        sig = frame[-6:]
        expect = hashlib.sha256(key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(sig, expect):
            return False
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[hdr - 5], frame[hdr - 4])  # (link id, sysid, compid)
        last = lk.sign_streams.get(stream)
        if last is not None:
            if ts <= last:
                return False
        elif ts + _STALE_STREAM < lk.sign_clock:
            return False
        elif len(lk.sign_streams) >= _MAX_SIGNING_STREAMS:
            oldest = min(lk.sign_streams, key=lk.sign_streams.__getitem__)
            del lk.sign_streams[oldest]
        lk.sign_streams[stream] = ts
        if ts > lk.mav.signing.timestamp:
            lk.mav.signing.timestamp = ts
        return True

    def _for_us(self, lk: _Link, m: mavlink.MAVLink_message, mission: bool = False) -> bool:
        ts = m.target_system
        tc = m.target_component
        if (ts == 0 or ts == self.system_id) and (
                tc == 0 or tc == self.component_id or (mission and tc == MISSION_PLANNER_COMPID)):
            return True
        lk.stats.wrong_target += 1
        return False

    def _on_ignored(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        lk.stats.ignored += 1

    # -- sending

    def _emit(self, lk: _Link, msg: mavlink.MAVLink_message) -> None:
        """Append one message to the link's batch."""
        mav = lk.mav
        fast = _FAST_PACK.get(type(msg))
        try:
            if fast is not None:
                buf = fast[0].pack(mav, fast[1](msg))  # seq += 1 there
            else:
                buf = msg.pack(mav)
                mav.seq = (mav.seq + 1) & 0xFF
        except (struct.error, OverflowError, TypeError, ValueError):
            lk.stats.tx_errors += 1
            return
        self._append(lk, buf)

    def _emit_raw(self, lk: _Link, msg: mavlink.MAVLink_message, crc_extra: int,
                  payload: bytes) -> None:
        """Append a message packed from a payload we built (exact bytes, e.g. INT32 params)."""
        mav = lk.mav
        buf = msg._pack(mav, crc_extra, payload)
        mav.seq = (mav.seq + 1) & 0xFF
        self._append(lk, buf)

    def _append(self, lk: _Link, buf: bytes) -> None:
        lk.stats.tx_messages += 1
        out = lk.out
        if out and len(out) + len(buf) > FLUSH_AT:
            self._flush(lk)
        out += buf

    def _emit_all(self, msg: mavlink.MAVLink_message) -> None:
        for lk in self._links:
            self._emit(lk, msg)

    def _flush(self, lk: _Link) -> None:
        data = bytes(lk.out)
        lk.out.clear()
        st = lk.stats
        for addr in lk.targets:
            try:
                lk.sock.sendto(data, addr)
                st.tx_datagrams += 1
                st.tx_bytes += len(data)
            except OSError:  # no route, buffer full, peer gone: UDP is best effort
                st.tx_errors += 1

    def _vehicle(self) -> VehicleStatus:
        """The core's status, fetched at most once per service()."""
        s = self._status
        if s is None:
            s = self._status = self.core.status()
        return s

    def _kinematic(self) -> VehicleKinematics | VehicleStatus:
        """Time, estimate and mission item as the status has them: the status when fetched
        already in this service(), else the core's `kinematics()` (if it has one)."""
        k = self._status or self._kin
        if k is None:
            f = self._core_kinematics
            k = self._kin = f() if f is not None else self._vehicle()
        return k

    def _send_streams(self, lk: _Link) -> None:
        now = self._now
        s = None
        nxt = now + 3_600_000_000
        due = lk.due
        for mid, interval in lk.interval.items():
            if interval <= 0:
                continue
            d = due[mid]
            if d <= now:
                if mid in _KINEMATIC_STREAMS:
                    msg = self._builders[mid](self._kinematic())
                else:
                    if s is None:
                        s = self._vehicle()
                    msg = self._builders[mid](s)
                if msg is not None:
                    self._emit(lk, msg)
                    if (mid == MISSION_CURRENT and lk.reached_resends > 0
                            and now > self._reached_at):
                        lk.reached_resends -= 1  # repeat the last reached item a few times
                        self._emit(lk, mavlink.MAVLink_mission_item_reached_message(
                            self._last_reached))
                d += interval
                if d <= now:  # fell behind (or just enabled): restart the phase
                    d = now + interval
                due[mid] = d
            if d < nxt:
                nxt = d
        lk.next_due = nxt

    def _ack(self, lk: _Link, m: mavlink.MAVLink_message, command: int, result: int) -> None:
        self._emit(lk, mavlink.MAVLink_command_ack_message(
            command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for both links (sent at the next service())."""
        if len(self._texts) >= _STATUSTEXT_QUEUE:
            self._texts.popleft()
            for lk in self._links:
                lk.stats.dropped += 1
        self._texts.append((max(0, min(7, int(severity))), str(text)))

    def heartbeat_now(self) -> None:
        """Send a HEARTBEAT on both links at once (while the simulation is held, so that a
        client starting late still finds the autopilot)."""
        if self.closed:
            return
        self._emit_all(self._heartbeat(self._vehicle()))
        for lk in self._links:
            if lk.out:
                self._flush(lk)

    def _send_texts(self) -> None:
        for _ in range(min(16, len(self._texts))):
            sev, text = self._texts.popleft()
            raw = text.encode("ascii", "replace")[:_STATUSTEXT_MAX]
            if len(raw) <= 50:
                self._emit_all(mavlink.MAVLink_statustext_message(sev, raw, 0, 0))
                continue
            self._text_id = self._text_id % 65535 + 1
            chunks = [raw[k:k + 50] for k in range(0, len(raw), 50)]
            if len(chunks[-1]) == 50:
                chunks.append(b"")
            for seq, chunk in enumerate(chunks):
                self._emit_all(mavlink.MAVLink_statustext_message(
                    sev, chunk, self._text_id, seq))

    def _handle_events(self, events: list) -> None:
        for e in events:
            if isinstance(e, StatusText):
                self.statustext(e.severity, e.text)
            elif isinstance(e, MissionReached):
                seq = max(0, min(65535, int(e.seq)))
                self._last_reached = seq
                self._reached_at = self._now
                for lk in self._links:
                    lk.reached_resends = 3
                self._emit_all(mavlink.MAVLink_mission_item_reached_message(seq))

    # -- stream messages (one builder per message id)

    def _heartbeat(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        mode = s.mode
        flags = _F_CUSTOM | _MODE_FLAGS.get(mode, _F_AUTO)
        if s.armed:
            flags |= _F_ARMED
            state = mavlink.MAV_STATE_ACTIVE
        else:
            state = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            MAV_TYPE_OCTOROTOR, MAV_AUTOPILOT_PX4, flags, int(mode) & 0xFFFFFFFF, state, 3)

    def _sys_status(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        health = _CONTROL_BITS
        for name, bit in _SENSOR_BITS.items():
            if s.sensors_healthy.get(name, False):
                health |= bit
        remaining = s.battery_remaining
        if remaining == remaining and remaining > 0.0:
            health |= _BATTERY_BIT
        if s.armable:
            health |= _PREARM_BIT
        pct = -1 if remaining != remaining else clamp_int(remaining * 100.0, 0, 100)
        return mavlink.MAVLink_sys_status_message(
            _PRESENT, _PRESENT, health, 0, clamp_int(s.battery_voltage * 1000.0, 0, 65534), -1,
            pct, 0, 0, 0, 0, 0, 0)

    # (a finite value beyond float32 makes pack() raise: that message is skipped, counted)
    def _attitude(self, s: VehicleStatus | VehicleKinematics) -> mavlink.MAVLink_message:
        m = self._m_att
        a, w = s.attitude, s.body_rates
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.roll, m.pitch, m.yaw = a[0], a[1], a[2]
        m.rollspeed, m.pitchspeed, m.yawspeed = w[0], w[1], w[2]
        return m

    def _attitude_quaternion(self, s: VehicleStatus | VehicleKinematics
                             ) -> mavlink.MAVLink_message:
        m = self._m_attq
        q, w = s.quaternion, s.body_rates
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.q1, m.q2, m.q3, m.q4 = q[0], q[1], q[2], q[3]
        m.rollspeed, m.pitchspeed, m.yawspeed = w[0], w[1], w[2]
        return m

    def _local_position(self, s: VehicleStatus | VehicleKinematics) -> mavlink.MAVLink_message:
        m = self._m_lpos
        p, v = s.position, s.velocity
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.x, m.y, m.z = p[0], p[1], p[2]
        m.vx, m.vy, m.vz = v[0], v[1], v[2]
        return m

    def _global_position(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        m = self._m_gpos
        v = s.velocity
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.lat = clamp_int(s.latitude_deg * 1e7, -900000000, 900000000)
        m.lon = clamp_int(s.longitude_deg * 1e7, -1800000000, 1800000000)
        m.alt = clamp_int(s.altitude_amsl_m * 1000.0, -2**31, 2**31 - 1)
        m.relative_alt = clamp_int(-s.position[2] * 1000.0, -2**31, 2**31 - 1)
        m.vx = clamp_int(v[0] * 100.0, -32767, 32767)
        m.vy = clamp_int(v[1] * 100.0, -32767, 32767)
        m.vz = clamp_int(v[2] * 100.0, -32767, 32767)
        yaw = s.attitude[2]
        m.hdg = 65535 if yaw != yaw else clamp_int(math.degrees(yaw) % 360.0 * 100.0, 0, 35999)
        return m

    def _home_position(self, s: VehicleStatus) -> mavlink.MAVLink_message | None:
        if s.home is None:
            return None
        lat, lon, alt = s.home
        return mavlink.MAVLink_home_position_message(
            clamp_int(lat * 1e7, -900000000, 900000000),
            clamp_int(lon * 1e7, -1800000000, 1800000000),
            clamp_int(alt * 1000.0, -2**31, 2**31 - 1), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, max(0, s.time_usec))

    def _gps_raw(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        vn, ve, _vd = s.gps_velocity
        ground = math.hypot(vn, ve)
        if ground >= 0.1:
            cog = clamp_int((math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0, 0, 35999)
        else:
            cog = 65535
        eph, epv = s.gps_eph_m, s.gps_epv_m
        return mavlink.MAVLink_gps_raw_int_message(
            max(0, s.time_usec), max(0, min(255, int(s.gps_fix_type))),
            clamp_int(s.gps_latitude_deg * 1e7, -900000000, 900000000),
            clamp_int(s.gps_longitude_deg * 1e7, -1800000000, 1800000000),
            clamp_int(s.gps_altitude_m * 1000.0, -2**31, 2**31 - 1),
            clamp_int(eph * 100.0, 0, 65534) if eph == eph else 65535,
            clamp_int(epv * 100.0, 0, 65534) if epv == epv else 65535,
            clamp_int(ground * 100.0, 0, 65534), cog,
            max(0, min(255, int(s.gps_satellites))), 0,
            clamp_int(eph * 1000.0, 0, 2**32 - 1), clamp_int(epv * 1000.0, 0, 2**32 - 1),
            0, 0, 0)

    def _extended_sys_state(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(s.landed_state))

    def _battery(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        remaining = s.battery_remaining
        pct = -1 if remaining != remaining else clamp_int(remaining * 100.0, 0, 100)
        if pct < 0:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_UNDEFINED
        elif pct <= 10:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif pct <= 15:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_OK
        volts = [clamp_int(s.battery_voltage * 1000.0, 0, 65534)] + [65535] * 9
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
            -1, -1, -1, pct, 0, charge, [0, 0, 0, 0], 0, 0)

    def _vfr_hud(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        v = s.velocity
        ground = _f32(math.hypot(v[0], v[1]))
        yaw = s.attitude[2]
        heading = 0 if yaw != yaw else clamp_int(math.degrees(yaw) % 360.0, 0, 359)
        return mavlink.MAVLink_vfr_hud_message(
            ground, ground, heading, 0, _f32(s.altitude_amsl_m), _f32(-v[2]))

    def _mission_current(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        count = max(0, int(s.mission_count))
        seq = max(0, min(65535, int(s.mission_current)))
        in_mission = s.mode == FlightMode.AUTO_MISSION
        if in_mission:
            self._mission_started = True
        if count == 0:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif in_mission:
            state = mavlink.MISSION_STATE_ACTIVE
        elif self._last_reached >= count - 1 and self._mission_started:
            state = mavlink.MISSION_STATE_COMPLETE
        elif self._mission_started:
            state = mavlink.MISSION_STATE_PAUSED
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        return mavlink.MAVLink_mission_current_message(
            seq, count if count > 0 else 65535, state, 1 if in_mission else 2)

    def _autopilot_version(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        uid = 0x4F43544F00000000 | self.system_id  # "OCTO" + system id
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, uid, [0] * 18)

    def _emit_protocol_version(self, lk: _Link) -> None:
        payload = struct.pack("<HHH8s8s", 200, 100, 200, b"\0" * 8, b"\0" * 8)
        self._emit_raw(lk, self._m_proto, _PROTOCOL_VERSION_CRC, payload)

    # -- commands

    def _on_command_long(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(lk, m, int(m.command), p, None)

    def _on_command_int(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(lk, m, int(m.command), p, int(m.frame))

    def _command(self, lk: _Link, m: mavlink.MAVLink_message, cmd: int,
                 p: tuple[float, ...], frame: int | None) -> None:
        lk.stats.commands += 1
        follow: list[Callable[[], None]] = []
        try:
            result, reason = self._run_command(lk, cmd, p, frame, follow)
        except (ValueError, TypeError, OverflowError):
            lk.stats.invalid += 1
            result, reason = CommandResult.DENIED, "invalid command parameters"
        self._ack(lk, m, cmd, int(result))
        for f in follow:
            f()
        if result != CommandResult.ACCEPTED and reason:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL if result == CommandResult.DENIED
                            else mavlink.MAV_SEVERITY_WARNING, reason)

    def _run_command(self, lk: _Link, cmd: int, p: tuple[float, ...], frame: int | None,
                     follow: list[Callable[[], None]]) -> tuple[CommandResult, str]:
        core = self.core
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == 21196.0
            if p[0] == 1.0:
                return core.arm(force)
            if p[0] == 0.0:
                return core.disarm(force)
            lk.stats.invalid += 1
            return CommandResult.DENIED, "arm/disarm: param1 must be 0 or 1"
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode(p[0], p[1], p[2])
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return core.takeoff(self._takeoff_altitude(p[6], frame))
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return core.land()
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return core.return_to_launch()
        if cmd == mavlink.MAV_CMD_MISSION_START:
            return core.start_mission()
        if cmd == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
            if p[0] == 0.0:
                return core.set_mode(int(FlightMode.AUTO_LOITER))
            if p[0] == 1.0:
                return core.set_mode(int(FlightMode.AUTO_MISSION))
            return CommandResult.DENIED, "pause/continue: param1 must be 0 or 1"
        if cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not (math.isfinite(p[0]) and 0 <= p[0] < 65535):
                return CommandResult.DENIED, "mission current: bad sequence number"
            res = core.set_current_mission_item(int(p[0]))
            if res[0] == CommandResult.ACCEPTED:
                follow.append(self._emit_mission_current_all)
            return res
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._cmd_message_interval(lk, p[0], p[1])
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]):
                return CommandResult.DENIED, ""
            mid = int(p[0])
            follow.append(lambda: self._emit(lk, mavlink.MAVLink_message_interval_message(
                mid & 0xFFFF, lk.interval.get(mid, 0))))
            return CommandResult.ACCEPTED, ""
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._cmd_request_message(lk, p[0], follow)
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            follow.append(lambda: self._emit(lk, self._autopilot_version(self._vehicle())))
            return CommandResult.ACCEPTED, ""
        if cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            follow.append(lambda: self._emit_protocol_version(lk))
            return CommandResult.ACCEPTED, ""
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            return self._cmd_request_message(lk, float(HOME_POSITION), follow)
        return CommandResult.UNSUPPORTED, ""

    def _takeoff_altitude(self, z: float, frame: int | None) -> float | None:
        """NAV_TAKEOFF's altitude above home (param7 is AMSL, or relative for COMMAND_INT in a
        relative-altitude frame); None (MIS_TAKEOFF_ALT) when unset or not above home."""
        if not math.isfinite(z):
            return None
        if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                     mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            rel = z
        else:
            s = self._vehicle()
            home_alt = s.home[2] if s.home is not None else s.altitude_amsl_m + s.position[2]
            rel = z - home_alt
        return rel if rel > 0.0 else None

    def _set_mode(self, base: float, main: float, sub: float) -> tuple[CommandResult, str]:
        if not _finite(base, main, sub) or not (0 <= main < 256 and 0 <= sub < 256):
            return CommandResult.DENIED, "set mode: bad mode numbers"
        if not int(base) & _F_CUSTOM:
            return CommandResult.UNSUPPORTED, "set mode: only PX4 custom modes are supported"
        custom = (int(main) << 16) | (int(sub) << 24)
        try:
            mode = FlightMode(custom)
        except ValueError:
            return CommandResult.UNSUPPORTED, f"mode {int(main)}/{int(sub)} not supported"
        return self.core.set_mode(int(mode))

    def _cmd_message_interval(self, lk: _Link, msg_id: float,
                              interval: float) -> tuple[CommandResult, str]:
        if not _finite(msg_id, interval) or interval < -1:
            return CommandResult.DENIED, ""
        mid = int(msg_id)
        if mid not in STREAMABLE:
            return CommandResult.UNSUPPORTED, ""
        us = -1 if interval < 0 else int(interval)
        self.set_message_interval(lk.name, mid, us)
        return CommandResult.ACCEPTED, ""

    def _cmd_request_message(self, lk: _Link, msg_id: float,
                             follow: list[Callable[[], None]]) -> tuple[CommandResult, str]:
        if not math.isfinite(msg_id):
            return CommandResult.DENIED, ""
        mid = int(msg_id)
        if mid not in REQUESTABLE:
            return CommandResult.UNSUPPORTED, ""
        if mid == PROTOCOL_VERSION:
            follow.append(lambda: self._emit_protocol_version(lk))
            return CommandResult.ACCEPTED, ""
        msg = self._builders[mid](self._vehicle())
        if msg is None:
            return CommandResult.TEMPORARILY_REJECTED, ""
        follow.append(lambda: self._emit(lk, msg))
        return CommandResult.ACCEPTED, ""

    def _on_set_mode(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        """SET_MODE (QGC's way of changing modes): no ack, the heartbeat shows the result."""
        if m.target_system not in (0, self.system_id):
            lk.stats.wrong_target += 1
            return
        custom = int(m.custom_mode)
        res, reason = self._set_mode(float(m.base_mode), float((custom >> 16) & 0xFF),
                                     float((custom >> 24) & 0xFF))
        if res != CommandResult.ACCEPTED and reason:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)

    def _on_timesync(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if m.tc1 == 0:  # a request: answer with our (sim) clock in ns
            self._emit(lk, mavlink.MAVLink_timesync_message(self._now * 1000, m.ts1))
        else:
            lk.stats.ignored += 1

    # -- parameters

    def _names(self) -> list[str]:
        params = self.core.params.params
        if len(self._param_names) != len(params):
            self._param_names = list(params)
        return self._param_names

    def _emit_param(self, lk: _Link, p: Param, index: int, count: int) -> None:
        if p.kind == PARAM_INT32:
            value = _INT32.pack(clamp_int(p.value, -2**31, 2**31 - 1))
            kind = PARAM_INT32
        else:
            value = _FLOAT.pack(_f32(p.value))
            kind = PARAM_REAL32
        payload = _PARAM_VALUE.pack(value, count, index, p.name.encode("ascii", "replace"), kind)
        self._emit_raw(lk, self._m_param, _PARAM_VALUE_CRC, payload)

    def _emit_param_all(self, name: str) -> None:
        names = self._names()
        p = self.core.params.params[name]
        idx = names.index(name)
        for lk in self._links:
            self._emit_param(lk, p, idx, len(names))

    def _on_param_request_list(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        lk.param_next = 0
        lk.param_end = len(self._names())

    def _send_param_batch(self, lk: _Link) -> None:
        names = self._names()
        params = self.core.params.params
        count = len(names)
        end = min(lk.param_end, count, lk.param_next + PARAMS_PER_SERVICE)
        for i in range(lk.param_next, end):
            self._emit_param(lk, params[names[i]], i, count)
        lk.param_next = end
        if end >= count:
            lk.param_end = 0
            lk.param_next = 0

    def _on_param_request_read(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        names = self._names()
        params = self.core.params.params
        idx = int(m.param_index)
        if idx >= 0:
            if idx >= len(names):
                lk.stats.invalid += 1
                return
            name = names[idx]
        else:
            name = _text(m.param_id)
            if name not in params:
                lk.stats.invalid += 1
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
                return
            idx = names.index(name)
        self._emit_param(lk, params[name], idx, len(names))

    def _on_param_set(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        name = _text(m.param_id)
        store = self.core.params
        if name not in store.params:
            lk.stats.invalid += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
            return
        raw = bytes(m._msgbuf[10:14] if m._msgbuf[0] == 0xFD else m._msgbuf[6:10])
        raw = raw.ljust(4, b"\0")
        dec = _PARAM_RAW.get(int(m.param_type))
        if dec is None:
            lk.stats.invalid += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING,
                            f"{name}: parameter type {int(m.param_type)} not supported")
            self._emit_param_all(name)
            return
        value = dec.unpack(raw[:dec.size])[0]
        try:
            store.set(name, float(value))
        except ValueError as e:
            lk.stats.invalid += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"param set rejected: {e}")
        except OSError as e:  # the value is set, persisting it failed
            self.statustext(mavlink.MAV_SEVERITY_ERROR, f"parameters not saved: {e}")
        self._emit_param_all(name)

    # -- missions

    def _mission_ack(self, lk: _Link, sysid: int, compid: int, result: int,
                     mission_type: int = 0) -> None:
        self._emit(lk, mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type))

    def _request_item(self, up: _Upload, seq: int) -> None:
        self._emit(up.link, mavlink.MAVLink_mission_request_int_message(
            up.sysid, up.compid, seq, 0))
        up.last_req = (self._now, self._wall)

    def _on_mission_count(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m, mission=True):
            return
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        mtype = int(getattr(m, "mission_type", 0))
        count = int(m.count)
        if mtype != mavlink.MAV_MISSION_TYPE_MISSION:
            lk.stats.unsupported += int(count > 0)
            self._mission_ack(lk, sysid, compid, mavlink.MAV_MISSION_ACCEPTED if count == 0
                              else mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        up = self._upload
        if up is not None and (up.link is not lk or (up.sysid, up.compid) != (sysid, compid)):
            self._mission_ack(lk, sysid, compid, mavlink.MAV_MISSION_ERROR)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "mission upload busy, rejected")
            return
        self._download = None
        if count > MISSION_MAX_ITEMS:
            self._upload = None
            self._mission_ack(lk, sysid, compid, mavlink.MAV_MISSION_NO_SPACE)
            return
        if count == 0:
            self._upload = None
            self._store_mission(lk, sysid, compid, [])
            return
        stamp = (self._now, self._wall)
        self._upload = _Upload(lk, sysid, compid, count, [], stamp, stamp)
        self._request_item(self._upload, 0)

    def _on_mission_item(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m, mission=True):
            return
        up = self._upload
        if up is None or up.link is not lk or (up.sysid, up.compid) != (
                m.get_srcSystem(), m.get_srcComponent()):
            lk.stats.ignored += 1
            return
        if int(getattr(m, "mission_type", 0)) != 0:
            return
        seq = int(m.seq)
        expected = len(up.items)
        if seq != expected:  # a duplicate or out of order: ask again for the one we need
            self._request_item(up, expected)
            return
        frame = int(m.frame)
        if m.get_msgId() == mavlink.MAVLINK_MSG_ID_MISSION_ITEM:  # float x, y
            scale = 1e7 if frame in _GLOBAL_FRAMES else 1e4
            x = clamp_int(m.x * scale, -2**31, 2**31 - 1)
            y = clamp_int(m.y * scale, -2**31, 2**31 - 1)
        else:
            x, y = int(m.x), int(m.y)
        up.items.append(MissionItem(seq, frame, int(m.command), float(m.param1),
                                    float(m.param2), float(m.param3), float(m.param4), x, y,
                                    float(m.z), bool(m.autocontinue)))
        up.last_rx = (self._now, self._wall)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_item(up, len(up.items))
            return
        self._upload = None
        self._store_mission(lk, up.sysid, up.compid, up.items)

    def _store_mission(self, lk: _Link, sysid: int, compid: int,
                       items: list[MissionItem]) -> None:
        res, reason = self.core.set_mission(items)
        result = {CommandResult.ACCEPTED: mavlink.MAV_MISSION_ACCEPTED,
                  CommandResult.DENIED: mavlink.MAV_MISSION_DENIED,
                  CommandResult.UNSUPPORTED: mavlink.MAV_MISSION_UNSUPPORTED,
                  }.get(res, mavlink.MAV_MISSION_ERROR)
        self._mission_ack(lk, sysid, compid, result)
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self._last_reached = -1
            for lk_ in self._links:
                lk_.reached_resends = 0
            self._mission_started = False
            self._status = self._kin = None
            self._emit_mission_current_all()
        elif reason:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)

    def _on_mission_request_list(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m, mission=True):
            return
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        mtype = int(getattr(m, "mission_type", 0))
        if mtype != mavlink.MAV_MISSION_TYPE_MISSION:
            self._emit(lk, mavlink.MAVLink_mission_count_message(sysid, compid, 0, mtype))
            return
        items = list(self.core.mission())
        self._emit(lk, mavlink.MAVLink_mission_count_message(sysid, compid, len(items), 0))
        self._download = (_Download(lk, sysid, compid, items, (self._now, self._wall))
                          if items else None)

    def _on_mission_request(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m, mission=True):
            return
        down = self._download
        if down is None or down.link is not lk or (down.sysid, down.compid) != (
                m.get_srcSystem(), m.get_srcComponent()):
            lk.stats.ignored += 1  # PX4 silently ignores requests outside a transfer too
            return
        if int(getattr(m, "mission_type", 0)) != 0:
            return
        seq = int(m.seq)
        if not 0 <= seq < len(down.items):
            self._download = None
            self._mission_ack(lk, down.sysid, down.compid, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        down.last_rx = (self._now, self._wall)
        it = down.items[seq]
        current = 1 if seq == self._vehicle().mission_current else 0
        if m.get_msgId() == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST:
            scale = 1e-7 if it.frame in _GLOBAL_FRAMES else 1e-4
            self._emit(lk, mavlink.MAVLink_mission_item_message(
                down.sysid, down.compid, seq, it.frame, it.command, current,
                int(it.autocontinue), it.param1, it.param2, it.param3, it.param4,
                it.x * scale, it.y * scale, it.z, 0))
        else:
            self._emit(lk, mavlink.MAVLink_mission_item_int_message(
                down.sysid, down.compid, seq, it.frame, it.command, current,
                int(it.autocontinue), _f32(it.param1), _f32(it.param2), _f32(it.param3),
                _f32(it.param4), it.x, it.y, _f32(it.z), 0))

    def _on_mission_ack(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m, mission=True):
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        down = self._download
        if down is not None and down.link is lk and (down.sysid, down.compid) == src:
            self._download = None
        up = self._upload
        if (up is not None and up.link is lk and (up.sysid, up.compid) == src
                and m.type == mavlink.MAV_MISSION_OPERATION_CANCELLED):
            self._upload = None

    def _on_mission_clear_all(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m, mission=True):
            return
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        mtype = int(getattr(m, "mission_type", 0))
        if mtype not in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._mission_ack(lk, sysid, compid, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        self._upload = None
        self._download = None
        self._store_mission(lk, sysid, compid, [])

    def _on_mission_set_current(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m, mission=True):
            return
        res, reason = self.core.set_current_mission_item(int(m.seq))
        if res == CommandResult.ACCEPTED:
            self._status = self._kin = None
            self._emit_mission_current_all()
        elif reason:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)

    def _emit_mission_current_all(self) -> None:
        self._status = self._kin = None
        s = self._vehicle()
        self._last_current = s.mission_current
        self._emit_all(self._mission_current(s))

    def _mission_timeouts(self) -> None:
        now, wall = self._now, self._wall
        up = self._upload
        if up is not None:
            if (now - up.last_rx[0] > MISSION_TIMEOUT_US
                    and wall - up.last_rx[1] > MISSION_TIMEOUT_US * 1e-6) or (
                    up.retries >= MISSION_RETRIES):
                self._upload = None
                self._mission_ack(up.link, up.sysid, up.compid,
                                  mavlink.MAV_MISSION_OPERATION_CANCELLED)
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "mission upload timed out")
            elif (now - up.last_req[0] > MISSION_RETRY_US
                  and wall - up.last_req[1] > MISSION_RETRY_US * 1e-6):
                up.retries += 1
                self._request_item(up, len(up.items))
        down = self._download
        if down is not None and (now - down.last_rx[0] > MISSION_TIMEOUT_US
                                 and wall - down.last_rx[1] > MISSION_TIMEOUT_US * 1e-6):
            self._download = None

    # -- offboard setpoints (stamped with the sender's time field: time_boot_ms * 1000 or
    # time_usec; our companion stamps with the sim time of the sample it answered, which the
    # runner's deterministic mode waits for)

    def _on_position_target(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        mask = int(m.type_mask)
        frame = int(m.coordinate_frame)
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            lk.stats.unsupported += 1
            return
        use_pos = not mask & _PT_POS
        use_vel = not mask & _PT_VEL
        use_yaw = not mask & _PT_YAW
        if ((mask & _PT_POS) not in (0, _PT_POS) or (mask & _PT_VEL) not in (0, _PT_VEL)
                or not (use_pos or use_vel or use_yaw)):
            lk.stats.unsupported += 1  # per-axis masks cannot be expressed in the seam
            return
        pos = (m.x, m.y, m.z) if use_pos else None
        vel = (m.vx, m.vy, m.vz) if use_vel else None
        yaw = m.yaw if use_yaw else None
        if ((pos is not None and not _finite(*pos)) or (vel is not None and not _finite(*vel))
                or (yaw is not None and not math.isfinite(yaw))):
            lk.stats.invalid += 1
            return
        if frame == mavlink.MAV_FRAME_BODY_NED:  # offsets in the yaw-rotated body frame
            s = self._vehicle()
            psi = s.attitude[2]
            c, sn = math.cos(psi), math.sin(psi)
            if pos is not None:
                px, py, pz = s.position
                pos = (px + c * pos[0] - sn * pos[1], py + sn * pos[0] + c * pos[1], pz + pos[2])
            if vel is not None:
                vel = (c * vel[0] - sn * vel[1], sn * vel[0] + c * vel[1], vel[2])
        self.core.offboard_setpoint(PositionSetpoint(int(m.time_boot_ms) * 1000, pos, vel, yaw))

    def _on_attitude_target(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        mask = int(m.type_mask)
        if mask & _AT_THROTTLE or (mask & _AT_RATES) not in (0, _AT_RATES):
            lk.stats.unsupported += 1
            return
        q = None
        if not mask & _AT_ATTITUDE:
            w, x, y, z = (float(v) for v in m.q)
            norm = math.sqrt(w * w + x * x + y * y + z * z) if _finite(w, x, y, z) else 0.0
            if not 0.5 < norm < 1.5:
                lk.stats.invalid += 1
                return
            q = (w / norm, x / norm, y / norm, z / norm)
        rates = None
        if not mask & _AT_RATES:
            rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
            if not _finite(*rates):
                lk.stats.invalid += 1
                return
        thrust = m.thrust
        if (q is None and rates is None) or not math.isfinite(thrust):
            lk.stats.invalid += 1
            return
        self.core.offboard_setpoint(AttitudeSetpoint(
            int(m.time_boot_ms) * 1000, q, rates, min(1.0, max(0.0, thrust))))

    def _on_actuator_target(self, lk: _Link, m: mavlink.MAVLink_message) -> None:
        if not self._for_us(lk, m):
            return
        if int(m.group_mlx) != 0:
            lk.stats.unsupported += 1
            return
        motors = tuple(map(float, m.controls[:8]))
        if not all(map(math.isfinite, motors)):
            lk.stats.invalid += 1
            return
        self.core.offboard_setpoint(ActuatorSetpoint(
            int(m.time_usec), tuple([min(1.0, max(0.0, v)) for v in motors])))


__all__ = [
    "API_LOCAL_PORT", "API_PORT", "CAPABILITIES", "FLIGHT_SW_VERSION", "GCS_LOCAL_PORT",
    "GCS_PORT", "NORMAL_RATES", "ONBOARD_RATES", "EndpointStats", "GcsEndpoints",
    "signing_key_from_text",
]
