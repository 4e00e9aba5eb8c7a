"""PX4's simulator MAVLink protocol over TCP (SPEC §7): protocol only, no physics.

The simulator is the TCP server (127.0.0.1:4560 + instance); PX4 connects as the client. Per
lockstep step the simulator sends HIL_SENSOR (and, when due, HIL_GPS and HIL_STATE_QUATERNION)
and PX4 answers with one HIL_ACTUATOR_CONTROLS. PX4 also sends one HEARTBEAT and one
COMMAND_LONG SET_MESSAGE_INTERVAL(115, 5000 us), which the simulator acknowledges.

Messages are encoded and decoded with pymavlink's generated `dialects.v20.common` classes; the
typed dataclasses of `physics.sensors` and `actuators` are the seams to the rest of the code.
Units change here and only here: SI in, MAVLink units (gauss, hPa, degC, degE7, mm, cm, cm/s,
cdeg, mG) on the wire.

Robustness: the decoder resynchronises on malformed bytes and bad CRCs (counted, skipped), and
drops the first byte of a frame that stays incomplete for `resync_after` s so that a forged
length cannot swallow the next real message. Reads are bounded (64 KiB per call), so floods
cost time but never memory or a stall.
"""

from __future__ import annotations

import binascii
import errno
import hashlib
import math
import os
import select
import socket
import struct
import time
from collections import deque, namedtuple
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.actuators import ActuatorCommand  # noqa: E402
from octo_sitl.physics.environment import GAUSS_PER_TESLA  # noqa: E402
from octo_sitl.physics.mocap import MocapSample  # noqa: E402
from octo_sitl.physics.optical_flow import FlowSample  # noqa: E402
from octo_sitl.physics.rangefinder import RangeSample  # noqa: E402
from octo_sitl.physics.sensors import GpsSample, SensorSample  # noqa: E402

# HIL_SENSOR.fields_updated groups as PX4 reads them (SPEC §7).
FIELDS_ACCEL = 0x7
FIELDS_GYRO = 0x38
FIELDS_MAG = 0x1C0
FIELDS_BARO = 0x1A00  # abs_pressure (bit 9), pressure_alt (bit 11), temperature (bit 12)
FIELDS_DIFF_PRESSURE = 0x400
FIELDS_IMU = FIELDS_ACCEL | FIELDS_GYRO

MSG_ID_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115
MSG_ID_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR  # 107
MSG_ID_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS  # 113
MSG_ID_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY  # 331
# ODOMETRY's estimator types as PX4 v1.15's simulator_mavlink routes them
# (src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp, handle_message_odometry):
# VISION -> vehicle_visual_odometry (EKF2's external vision input); MOCAP ->
# vehicle_mocap_odometry (which EKF2 v1.15 does not subscribe to).
ESTIMATOR_TYPES = {"vision": mavlink.MAV_ESTIMATOR_TYPE_VISION,  # 2
                   "mocap": mavlink.MAV_ESTIMATOR_TYPE_MOCAP}  # 6
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED = mavlink.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = mavlink.MAV_COMP_ID_IMU  # 200: we are the vehicle's sensors
PX4_SIM_PORT = 4560  # + instance

_G_MG = 9.80665e-3  # m/s^2 per mG
_ACT = mavlink.MAVLink_hil_actuator_controls_message.unpacker  # wire order: <QQ16fB
_ACT_ID = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ACT_CRC_EXTRA = bytes([mavlink.MAVLink_hil_actuator_controls_message.crc_extra])
_RECV_SIZE = 65536
_COMPACT_AT = 65536


class LinkClosed(ConnectionError):
    """The autopilot closed the connection or it failed."""


@dataclass(frozen=True, slots=True)
class StateSample:
    """Ground truth for HIL_STATE_QUATERNION (SI): body->NED quaternion (w, x, y, z), FRD
    rates, geodetic position (deg, m AMSL), NED velocity and acceleration, airspeed."""

    time_usec: int
    quaternion: tuple[float, float, float, float]
    body_rates: tuple[float, float, float]  # rad/s
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    velocity: tuple[float, float, float]  # m/s, NED
    acceleration: tuple[float, float, float]  # m/s^2, NED
    airspeed: float  # m/s


@dataclass(frozen=True, slots=True)
class MessageIntervalRequest:
    """COMMAND_LONG SET_MESSAGE_INTERVAL: param1 message id, param2 interval (us; -1 stop,
    0 default), as sent (floats, may be garbage)."""

    message_id: float
    interval_us: float
    source_system: int
    source_component: int


@dataclass(frozen=True, slots=True)
class CommandRequest:
    """Any other COMMAND_LONG (answered MAV_RESULT_UNSUPPORTED by the plant)."""

    command: int
    source_system: int
    source_component: int


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT from the autopilot."""

    source_system: int
    source_component: int
    autopilot: int
    vehicle_type: int
    base_mode: int


@dataclass(frozen=True, slots=True)
class OtherMessage:
    """A valid message the plant does not use (counted, reported once per type)."""

    name: str
    msg_id: int


LinkEvent = ActuatorCommand | MessageIntervalRequest | CommandRequest | Heartbeat | OtherMessage


@dataclass
class LinkStats:
    """Counters of one connection."""

    bytes_received: int = 0
    bytes_sent: int = 0
    messages: int = 0
    bad_frames: int = 0  # bad CRC, bad prefix bytes, undecodable payloads
    unknown: int = 0  # messages of ids not in the common dialect
    other: int = 0  # valid messages the plant ignores
    resyncs: int = 0  # incomplete frames dropped after resync_after


# ---------------------------------------------------------------------------- encoding
#
# Field values are computed once (in the generated class's constructor order) and then either
# handed to pymavlink's class (`*_message`, the reference) or packed by `FastPacker` with the
# class's own generated struct, crc_extra and wire order: the same bytes (proven by
# mavlink_tests/test_plant_link.py), without pymavlink's pure-Python CRC loop.


def clamp_int(v: float, lo: int, hi: int) -> int:
    """round(v) clamped to [lo, hi]; NaN -> 0 (MAVLink integer fields cannot hold NaN)."""
    if v != v:
        return 0
    if v <= lo:
        return lo
    if v >= hi:
        return hi
    return int(round(v))


def hil_sensor_values(s: SensorSample, sensor_id: int = 0) -> tuple:
    """HIL_SENSOR fields: FRD m/s^2, rad/s, gauss, hPa, m, degC; fields_updated groups."""
    fields = FIELDS_IMU
    if s.mag_updated:
        fields |= FIELDS_MAG
    if s.baro_updated:
        fields |= FIELDS_BARO
    a, g, m = s.accel, s.gyro, s.mag
    k = GAUSS_PER_TESLA
    return (max(0, s.time_usec), a[0], a[1], a[2], g[0], g[1], g[2], m[0] * k, m[1] * k,
            m[2] * k, s.pressure * 0.01, 0.0, s.pressure_altitude, s.temperature - 273.15,
            fields, sensor_id)


def hil_gps_values(gps: GpsSample, gps_id: int = 0) -> tuple:
    """HIL_GPS fields: degE7, mm AMSL, eph/epv cm, velocities cm/s, cog cdeg (65535 when
    slower than 0.1 m/s), fix type, satellites."""
    vn, ve, vd = gps.velocity
    ground = math.hypot(vn, ve)
    if ground >= 0.1:
        cog = clamp_int((math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0, 0, 35999)
    else:
        cog = 65535
    return (max(0, gps.time_usec), max(0, min(255, gps.fix_type)),
            clamp_int(gps.latitude_deg * 1e7, -900000000, 900000000),
            clamp_int(gps.longitude_deg * 1e7, -1800000000, 1800000000),
            clamp_int(gps.altitude_m * 1000.0, -2**31, 2**31 - 1),
            clamp_int(gps.eph * 100.0, 0, 65534), clamp_int(gps.epv * 100.0, 0, 65534),
            clamp_int(ground * 100.0, 0, 65534),
            clamp_int(vn * 100.0, -32767, 32767), clamp_int(ve * 100.0, -32767, 32767),
            clamp_int(vd * 100.0, -32767, 32767), cog, max(0, min(255, gps.satellites)),
            gps_id, 0)


def hil_state_values(s: StateSample) -> tuple:
    """HIL_STATE_QUATERNION fields (ground truth): degE7, mm, cm/s, NED acceleration in mG."""
    v, acc = s.velocity, s.acceleration
    speed = clamp_int(s.airspeed * 100.0, 0, 65535)
    return (max(0, s.time_usec), tuple(s.quaternion), s.body_rates[0], s.body_rates[1],
            s.body_rates[2],
            clamp_int(s.latitude_deg * 1e7, -900000000, 900000000),
            clamp_int(s.longitude_deg * 1e7, -1800000000, 1800000000),
            clamp_int(s.altitude_m * 1000.0, -2**31, 2**31 - 1),
            clamp_int(v[0] * 100.0, -32767, 32767), clamp_int(v[1] * 100.0, -32767, 32767),
            clamp_int(v[2] * 100.0, -32767, 32767), speed, speed,
            clamp_int(acc[0] / _G_MG, -32767, 32767), clamp_int(acc[1] / _G_MG, -32767, 32767),
            clamp_int(acc[2] / _G_MG, -32767, 32767))


_NAN = float("nan")


def odometry_values(m: MocapSample, estimator: int = mavlink.MAV_ESTIMATOR_TYPE_VISION,
                    quality: int = 100) -> tuple:
    """ODOMETRY fields of one motion-capture pose: frame_id MAV_FRAME_LOCAL_FRD (position m,
    body->local quaternion), child_frame_id MAV_FRAME_BODY_FRD (velocity m/s), body rates
    unknown (NaN), variances on the diagonals (pose: x, y, z at 0, 6, 11; roll, pitch, yaw at
    15, 18, 20 of the upper triangle; velocity: 0, 6, 11)."""
    pv, av, vv = m.position_sigma ** 2, m.attitude_sigma ** 2, m.velocity_sigma ** 2
    pose = [0.0] * 21
    pose[0] = pose[6] = pose[11] = pv
    pose[15] = pose[18] = pose[20] = av
    vel = [0.0] * 21
    vel[0] = vel[6] = vel[11] = vv
    p, v = m.position, m.velocity_body
    return (max(0, m.time_usec), mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD,
            p[0], p[1], p[2], tuple(m.quaternion), v[0], v[1], v[2], _NAN, _NAN, _NAN,
            tuple(pose), tuple(vel), 0, estimator, max(-1, min(100, quality)))


def distance_sensor_values(r: RangeSample) -> tuple:
    """DISTANCE_SENSOR fields (cm): a laser (type 0) with its id and orientation, covariance
    the noise variance in cm^2; no object in range: max + 1 cm and signal quality 1 (PX4's 0 %;
    0 would mean "unknown"), else quality 100."""
    c = r.config
    lo, hi = clamp_int(c.min_m * 100.0, 0, 65534), clamp_int(c.max_m * 100.0, 0, 65534)
    if r.distance is None:
        cur, quality = hi + 1, 1
    else:
        cur, quality = clamp_int(r.distance * 100.0, 0, 65535), 100
    cov = clamp_int((c.noise_m * 100.0) ** 2, 0, 254)
    return (max(0, r.time_usec) // 1000 & 0xFFFFFFFF, lo, hi, cur,
            mavlink.MAV_DISTANCE_SENSOR_LASER, r.sensor_id, r.orientation, cov, 0.0, 0.0,
            (0.0, 0.0, 0.0, 0.0), quality)


def hil_optical_flow_values(f: FlowSample) -> tuple:
    """HIL_OPTICAL_FLOW fields of one flow sample: sensor 0, the integration time, the flow
    and gyro integrals (rad), temperature 20 degC (cdegC), quality, distance m (-1 unknown)."""
    return (max(0, f.time_usec), 0, max(0, min(2**32 - 1, f.integration_us)), f.flow[0],
            f.flow[1], f.gyro[0], f.gyro[1], f.gyro[2], 2000, max(0, min(255, f.quality)), 0,
            f.distance)


def odometry_message(m: MocapSample, estimator: int = mavlink.MAV_ESTIMATOR_TYPE_VISION
                     ) -> mavlink.MAVLink_odometry_message:
    """ODOMETRY as a pymavlink message."""
    v = odometry_values(m, estimator)
    return mavlink.MAVLink_odometry_message(*v[:6], list(v[6]), *v[7:13], list(v[13]),
                                            list(v[14]), *v[15:])


def hil_sensor_message(s: SensorSample) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR as a pymavlink message."""
    return mavlink.MAVLink_hil_sensor_message(*hil_sensor_values(s))


def hil_gps_message(g: GpsSample) -> mavlink.MAVLink_hil_gps_message:
    """HIL_GPS as a pymavlink message."""
    return mavlink.MAVLink_hil_gps_message(*hil_gps_values(g))


def hil_state_message(s: StateSample) -> mavlink.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION as a pymavlink message."""
    v = hil_state_values(s)
    return mavlink.MAVLink_hil_state_quaternion_message(v[0], list(v[1]), *v[2:])


_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _x25_crc_hqx(data: bytes) -> int:
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


try:  # the C implementation pymavlink itself uses when installed
    from fastcrc import crc16 as _fastcrc16

    def x25_crc(data: bytes) -> int:
        """MAVLink's CRC-16/MCRF4XX of `data` (reflected CCITT, init 0xFFFF; equal to
        pymavlink's x25crc), with fastcrc (else binascii.crc_hqx on bit-reversed bytes)."""
        return _fastcrc16.mcrf4xx(data, 0xFFFF)
except ImportError:  # pragma: no cover - fastcrc ships with the project's pymavlink
    x25_crc = _x25_crc_hqx


_V2_HEADER = struct.Struct("<BBBBBBBHB")
_SIGN_TAIL = struct.Struct("<BQ")  # link id, 48-bit timestamp (7 of its 9 bytes are sent)


class FastPacker:
    """MAVLink 2 framing of one generated message class, byte-identical to
    `cls(*values).pack(mav)` (signed when `mav.signing.sign_outgoing`, as pymavlink signs:
    link id, timestamp, SHA-256 signature; the timestamp then advances by one)."""

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.msg_id = cls.id
        self.crc_extra = bytes([cls.crc_extra])
        self.struct = cls.unpacker
        names = list(cls.fieldnames)
        self.n_fields = len(names)
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        self.order = [(names.index(n), lengths[n] > 0) for n in cls.ordered_fieldnames]
        # constructor order -> wire order as one generated expression: (v[0], *v[4], v[1], ..)
        items = [f"*v[{i}]" if is_array else f"v[{i}]" for i, is_array in self.order]
        self._wire = eval(f"lambda v: ({', '.join(items)},)")  # noqa: S307 - indices only

    def pack(self, mav: mavlink.MAVLink, values: tuple) -> bytes:
        """Frame `values` (constructor order) with mav's seq/system/component; seq += 1."""
        payload = self.struct.pack(*self._wire(values))
        n = len(payload.rstrip(b"\0")) or 1  # MAVLink 2 trailing-zero truncation (>= 1 byte)
        mid = self.msg_id
        signing = mav.signing
        signed = signing.sign_outgoing
        frame = _V2_HEADER.pack(253, n, 1 if signed else 0, 0, mav.seq, mav.srcSystem,
                                mav.srcComponent, mid & 0xFFFF, mid >> 16) + payload[:n]
        mav.seq = (mav.seq + 1) & 0xFF
        frame += x25_crc(frame[1:] + self.crc_extra).to_bytes(2, "little")
        if signed:
            frame += _SIGN_TAIL.pack(signing.link_id, signing.timestamp)[:7]
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
            signing.timestamp += 1
        return frame


class FastUnpacker:
    """Decoding of one generated message class, equal to pymavlink's `MAVLink.decode` (a
    truncated payload zero-padded, a longer one cut), without its generic per-field machinery.
    `message(frame)` gives the same pymavlink object (fields, header, CRC, message buffer);
    `record(payload)` the fields only, as a named tuple (attribute access as on the message,
    arrays as lists). Numeric fields only (no char arrays)."""

    def __init__(self, cls: type) -> None:
        if "s" in cls.unpacker.format or "c" in cls.unpacker.format:
            raise ValueError(f"{cls.msgname}: char fields are not supported")
        self.cls = cls
        self.msg_id = cls.id
        self.crc_extra = bytes([cls.crc_extra])
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        # pymavlink's decode: constructor field i is wire element(s) from `orders`/`lengths`
        fields: list[tuple[int, int]] = []
        lengths = cls.lengths
        for order in cls.orders:
            fields.append((sum(lengths[:order]), lengths[order]))
        self.fields = fields
        self.identity = (all(n == 1 for _, n in fields)
                         and [f[0] for f in fields] == list(range(len(fields))))
        # the reordering as one generated expression: (t[0], [t[1], t[2], ...], t[5], ...)
        items = [f"t[{i}]" if n == 1 else "[" + ", ".join(f"t[{i + j}]" for j in range(n)) + "]"
                 for i, n in fields]
        self._order = eval(f"lambda t: ({', '.join(items)},)")  # noqa: S307 - indices only
        self.record_type = namedtuple(cls.msgname, cls.fieldnames)  # type: ignore[misc]

    def values(self, payload: bytes) -> tuple:
        """Constructor-order field values of a payload (arrays as lists, as pymavlink)."""
        if len(payload) < self.size:
            payload = payload + bytes(self.size - len(payload))
        t = self.struct.unpack_from(payload)
        if self.identity:
            return t
        return self._order(t)

    def record(self, payload: bytes) -> tuple:
        """The fields of a payload as a named tuple (`values` with attribute names)."""
        return tuple.__new__(self.record_type, self.values(payload))

    def message(self, frame: bytes) -> mavlink.MAVLink_message:
        """The message of one complete MAVLink 2 frame of this class (CRC and, when signed,
        signature already checked), as a `MAVLink.decode` without a signing key gives it."""
        sig = 13 if frame[2] & 1 else 0
        m = self.cls(*self.values(frame[10:len(frame) - 2 - sig]))
        m._signed = False
        m._msgbuf = buf = bytearray(frame)
        m._payload = buf[6:len(buf) - 2 - sig]
        m._crc = frame[-2 - sig] | (frame[-1 - sig] << 8)
        m._header = mavlink.MAVLink_header(self.msg_id, frame[2], frame[3], frame[1], frame[4],
                                           frame[5], frame[6])
        return m


class FastDecoder:
    """Decodes the leading complete, CRC-valid, unsigned MAVLink 2 frames of chosen message
    classes straight from bytes; the first other frame (any other id, a signed or bad frame,
    garbage, an incomplete frame) and everything after it are left to pymavlink's parser, so
    that its resynchronisation and error reporting are unchanged."""

    def __init__(self, classes) -> None:
        self.by_id = {cls.id: FastUnpacker(cls) for cls in classes}

    def leading(self, data: bytes, out: list) -> int:
        """Append `(msg_id, seq, source system, source component, record)` for each leading
        fast frame of `data` to `out`; return the index of the first byte left to pymavlink
        (len(data) when none)."""
        pos, end = 0, len(data)
        by_id = self.by_id
        crc = x25_crc
        while end - pos >= 12 and data[pos] == 253 and data[pos + 2] == 0:
            stop = pos + 12 + data[pos + 1]
            if stop > end:
                break
            msg_id = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
            u = by_id.get(msg_id)
            if u is None:
                break
            if crc(data[pos + 1:stop - 2] + u.crc_extra) != data[stop - 2] | (data[stop - 1] << 8):
                break
            out.append((msg_id, data[pos + 4], data[pos + 5], data[pos + 6],
                        u.record(data[pos + 10:stop - 2])))
            pos = stop
        return pos


FAST_HIL_SENSOR = FastPacker(mavlink.MAVLink_hil_sensor_message)
FAST_HIL_GPS = FastPacker(mavlink.MAVLink_hil_gps_message)
FAST_HIL_STATE = FastPacker(mavlink.MAVLink_hil_state_quaternion_message)
FAST_ODOMETRY = FastPacker(mavlink.MAVLink_odometry_message)
FAST_DISTANCE = FastPacker(mavlink.MAVLink_distance_sensor_message)


# ---------------------------------------------------------------------------- decoding


class _Decoder:
    """pymavlink's parser with resynchronisation, bounded buffering and typed events."""

    def __init__(self, stats: LinkStats) -> None:
        self.stats = stats
        self._new_parser()

    def _new_parser(self) -> None:
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True

    def pending(self) -> int:
        """Bytes held in an incomplete frame."""
        return self.mav.buf_len()

    def feed(self, data: bytes, out: deque) -> None:
        """Parse `data`, appending typed events to `out`."""
        mav = self.mav
        if mav.buf_len() == 0:
            data = self._fast_actuators(data, out)
            if not data:
                return
        chunk = data
        while True:
            head = mav.buf_index
            try:
                m = mav.parse_char(chunk)
            except Exception:  # noqa: BLE001 - a decoder bug must not take the plant down
                self.stats.bad_frames += 1
                if mav.buf_index == head:  # stuck on the head frame: skip its first byte
                    chunk = self._drop_first_byte()
                    mav = self.mav
                else:  # that frame was consumed: go on
                    chunk = b""
                continue
            chunk = b""
            if m is None:
                break
            self._event(m, out)
        if mav.buf_index > _COMPACT_AT:
            mav.buf = mav.buf[mav.buf_index:]
            mav.buf_index = 0

    def _fast_actuators(self, data: bytes, out: deque) -> bytes:
        """Decode the leading complete, valid, unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS frames
        of `data` directly (the lockstep hot path); return the rest for pymavlink. Equal to
        pymavlink's decoding (zero-padded or truncated payload; tested)."""
        pos, end = 0, len(data)
        unpack, extra, size = _ACT.unpack, _ACT_CRC_EXTRA, _ACT.size
        while end - pos >= 12 and data[pos] == 253 and data[pos + 2] == 0:
            plen = data[pos + 1]
            stop = pos + 12 + plen
            if (stop > end or data[pos + 7] != _ACT_ID or data[pos + 8] != 0
                    or data[pos + 9] != 0):
                break
            body = data[pos + 1:stop - 2]
            if x25_crc(body + extra) != data[stop - 2] | (data[stop - 1] << 8):
                break
            payload = data[pos + 10:stop - 2]
            if plen < size:
                payload += bytes(size - plen)
            v = unpack(payload[:size])
            out.append(ActuatorCommand(v[0], v[2:18], v[18], v[1]))
            self.stats.messages += 1
            pos = stop
        return data[pos:] if pos else data

    def resync(self, out: deque) -> None:
        """Give up on the incomplete frame at the head of the buffer: drop its first byte."""
        self.stats.resyncs += 1
        rest = self._drop_first_byte()
        if rest:
            self.feed(rest, out)

    def _drop_first_byte(self) -> bytes:
        rest = bytes(self.mav.buf[self.mav.buf_index + 1:])
        self._new_parser()
        return rest

    def _event(self, m: mavlink.MAVLink_message, out: deque) -> None:
        st = self.stats
        msg_id = m.get_msgId()
        if msg_id == mavlink.MAVLINK_MSG_ID_BAD_DATA:
            st.bad_frames += 1
            return
        if msg_id == mavlink.MAVLINK_MSG_ID_UNKNOWN:
            st.unknown += 1
            return
        st.messages += 1
        if msg_id == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            out.append(ActuatorCommand(int(m.time_usec), tuple(m.controls), int(m.mode),
                                       int(m.flags)))
        elif msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            if m.command == MAV_CMD_SET_MESSAGE_INTERVAL:
                out.append(MessageIntervalRequest(float(m.param1), float(m.param2),
                                                  m.get_srcSystem(), m.get_srcComponent()))
            else:
                out.append(CommandRequest(int(m.command), m.get_srcSystem(),
                                          m.get_srcComponent()))
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            out.append(Heartbeat(m.get_srcSystem(), m.get_srcComponent(), int(m.autopilot),
                                 int(m.type), int(m.base_mode)))
        else:
            st.other += 1
            out.append(OtherMessage(m.get_type(), msg_id))


# ---------------------------------------------------------------------------- transport


class SimulatorServer:
    """The listening TCP socket; `port=0` picks a free port (see `.port`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = PX4_SIM_PORT) -> None:
        self.host = host
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(1)
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        self._sock = sock
        self.port = sock.getsockname()[1]

    def accept(self, timeout: float, *, system_id: int = SIM_SYSTEM_ID,
               component_id: int = SIM_COMPONENT_ID) -> SimulatorConnection | None:
        """Wait up to `timeout` s for the autopilot; None when nobody connected."""
        r, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        if not r:
            return None
        try:
            conn, peer = self._sock.accept()
        except (BlockingIOError, InterruptedError):
            return None
        return SimulatorConnection(conn, peer, system_id=system_id, component_id=component_id)

    def close(self) -> None:
        """Stop listening."""
        self._sock.close()


class SimulatorConnection:
    """One autopilot connection: send sensor messages, receive typed events."""

    def __init__(self, sock: socket.socket, peer: tuple, *, system_id: int = SIM_SYSTEM_ID,
                 component_id: int = SIM_COMPONENT_ID, resync_after: float = 0.1,
                 fast: bool = True) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock
        self.peer = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)
        self.stats = LinkStats()
        self._encoder = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._decoder = _Decoder(self.stats)
        self._events: deque = deque()
        self._poll = select.poll()
        self._poll.register(sock.fileno(), select.POLLIN)
        self.resync_after = resync_after
        self.fast = fast  # FastPacker for the hot-path messages (False: pymavlink's pack)
        self._partial_since: float | None = None
        self.closed = False
        self._last_event: LinkEvent | None = None

    @property
    def last_received_name(self) -> str:
        """What the autopilot sent last (for stall reports)."""
        ev = self._last_event
        return "nothing" if ev is None else _event_name(ev)

    # -- sending

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """Encode one message with this link's sequence number."""
        enc = self._encoder
        buf = msg.pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        return buf

    def send_step(self, sensor: SensorSample, gps: GpsSample | None = None,
                  state: StateSample | None = None, odometry: MocapSample | None = None,
                  estimator: int = mavlink.MAV_ESTIMATOR_TYPE_VISION,
                  ranges: list[RangeSample] | None = None,
                  flow: FlowSample | None = None) -> None:
        """One step's messages in one write: HIL_GPS, ODOMETRY, DISTANCE_SENSOR,
        HIL_OPTICAL_FLOW, HIL_STATE_QUATERNION, then
        HIL_SENSOR (PX4's clock and control loop advance on HIL_SENSOR, so the others come
        first; PX4 stamps ODOMETRY with its clock on receipt, i.e. the previous step's time)."""
        enc = self._encoder
        if self.fast:
            data = b""
            if gps is not None:
                data += FAST_HIL_GPS.pack(enc, hil_gps_values(gps))
            if odometry is not None:
                data += FAST_ODOMETRY.pack(enc, odometry_values(odometry, estimator))
            for r in ranges or ():
                data += FAST_DISTANCE.pack(enc, distance_sensor_values(r))
            if flow is not None:
                data += self.pack(mavlink.MAVLink_hil_optical_flow_message(
                    *hil_optical_flow_values(flow)))
            if state is not None:
                data += FAST_HIL_STATE.pack(enc, hil_state_values(state))
            data += FAST_HIL_SENSOR.pack(enc, hil_sensor_values(sensor))
        else:
            data = b""
            if gps is not None:
                data += self.pack(hil_gps_message(gps))
            if odometry is not None:
                data += self.pack(odometry_message(odometry, estimator))
            for r in ranges or ():
                v = distance_sensor_values(r)
                data += self.pack(mavlink.MAVLink_distance_sensor_message(*v[:10], list(v[10]),
                                                                          v[11]))
            if flow is not None:
                data += self.pack(mavlink.MAVLink_hil_optical_flow_message(
                    *hil_optical_flow_values(flow)))
            if state is not None:
                data += self.pack(hil_state_message(state))
            data += self.pack(hil_sensor_message(sensor))
        self.send(data)

    def send_ack(self, command: int, result: int, target_system: int = 0,
                 target_component: int = 0) -> None:
        """COMMAND_ACK for `command`."""
        self.send(self.pack(mavlink.MAVLink_command_ack_message(
            command, result, 0, 0, target_system, target_component)))

    def send(self, data: bytes, timeout: float = 5.0) -> None:
        """Write all of `data`; LinkClosed when the peer is gone or stops reading."""
        if self.closed:
            raise LinkClosed("connection already closed")
        view = memoryview(data)
        deadline = None
        while view:
            try:
                n = self._sock.send(view)
                view = view[n:]
                self.stats.bytes_sent += n
            except (BlockingIOError, InterruptedError):
                now = time.monotonic()
                deadline = deadline or now + timeout
                if now >= deadline:
                    self.close()
                    raise LinkClosed(f"autopilot stopped reading for {timeout:.1f} s") from None
                select.select([], [self._sock], [], min(0.05, deadline - now))
            except OSError as e:
                self.close()
                raise LinkClosed(_describe(e)) from None

    # -- receiving

    def next_event(self, timeout: float) -> LinkEvent | None:
        """The next event, waiting up to `timeout` s; None on timeout. LinkClosed when the
        connection is gone (after the events received before the close)."""
        events = self._events
        if events:
            return events.popleft()
        if self.closed:
            raise LinkClosed("connection closed")
        deadline = time.monotonic() + timeout
        while True:
            wait = max(0.0, deadline - time.monotonic())
            if self._decoder.pending():
                wait = min(wait, self.resync_after)
            ready = self._poll.poll(wait * 1000.0)
            if ready:
                self._read()
                if events:
                    return events.popleft()
            elif self._decoder.pending():
                now = time.monotonic()
                if self._partial_since is None:
                    self._partial_since = now
                elif now - self._partial_since >= self.resync_after:
                    self._partial_since = None
                    self._decoder.resync(events)
                    if events:
                        return events.popleft()
            if time.monotonic() >= deadline:
                return None

    def _read(self) -> None:
        try:
            data = self._sock.recv(_RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self.close()
            if self._events:
                return
            raise LinkClosed(_describe(e)) from None
        if not data:
            self.close()
            if self._events:
                return
            raise LinkClosed("autopilot closed the connection")
        self.stats.bytes_received += len(data)
        self._partial_since = None
        before = len(self._events)
        self._decoder.feed(data, self._events)
        if len(self._events) > before:
            ev = self._events[-1]
            self._last_event = ev

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if not self.closed:
            self.closed = True
            try:
                self._poll.unregister(self._sock.fileno())
            except (KeyError, ValueError, OSError):
                pass
            self._sock.close()


def _event_name(ev: LinkEvent) -> str:
    if isinstance(ev, ActuatorCommand):
        return f"HIL_ACTUATOR_CONTROLS time_usec={ev.time_usec}"
    if isinstance(ev, MessageIntervalRequest | CommandRequest):
        return "COMMAND_LONG"
    if isinstance(ev, Heartbeat):
        return "HEARTBEAT"
    return ev.name


def _describe(e: OSError) -> str:
    if e.errno in (errno.ECONNRESET, errno.EPIPE):
        return "connection reset by the autopilot"
    return f"socket error: {e.strerror or e}"
