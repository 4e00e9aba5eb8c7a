"""PX4's simulator MAVLink protocol over TCP (SPEC §7): protocol only, no physics.

The simulator is the TCP server (127.0.0.1:4560 + instance); PX4 connects as the client. Per
lockstep step the simulator sends HIL_SENSOR (and, when due, HIL_GPS and HIL_STATE_QUATERNION)
and PX4 answers with one HIL_ACTUATOR_CONTROLS. PX4 also sends one HEARTBEAT and one
COMMAND_LONG SET_MESSAGE_INTERVAL(115, 5000 us), which the simulator acknowledges.

Messages are encoded and decoded with pymavlink's generated `dialects.v20.common` classes; the
typed dataclasses of `physics.sensors` and `actuators` are the seams to the rest of the code.
This module is the transport (the server, the connection, the decoder); the field values and
units of the messages are `sim_messages.py`, the fast codec `fast_codec.py` (both re-exported
here).

Robustness: the decoder resynchronises on malformed bytes and bad CRCs (counted, skipped), and
drops the first byte of a frame that stays incomplete for `resync_after` s so that a forged
length cannot swallow the next real message. Reads are bounded (64 KiB per call), so floods
cost time but never memory or a stall.
"""

from __future__ import annotations

import os
import select
import socket
import time
from collections import deque
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.actuators import ActuatorCommand  # noqa: E402
from octo_sitl.mavlink.fast_codec import (  # noqa: E402, F401 (re-exported)
    FAST_DISTANCE,
    FAST_HIL_GPS,
    FAST_HIL_SENSOR,
    FAST_HIL_STATE,
    FAST_ODOMETRY,
    FastDecoder,
    FastPacker,
    FastUnpacker,
    _x25_crc_hqx,
    x25_crc,
)
from octo_sitl.mavlink.sim_messages import (  # noqa: E402, F401 (re-exported)
    _G_MG,
    ESTIMATOR_TYPES,
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_DIFF_PRESSURE,
    FIELDS_GYRO,
    FIELDS_IMU,
    FIELDS_MAG,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MSG_ID_HIL_GPS,
    MSG_ID_HIL_SENSOR,
    MSG_ID_HIL_STATE_QUATERNION,
    MSG_ID_ODOMETRY,
    PX4_SIM_PORT,
    SIM_COMPONENT_ID,
    SIM_SYSTEM_ID,
    StateSample,
    clamp_int,
    distance_sensor_values,
    hil_gps_message,
    hil_gps_values,
    hil_optical_flow_values,
    hil_sensor_message,
    hil_sensor_values,
    hil_state_message,
    hil_state_values,
    odometry_message,
    odometry_values,
)
from octo_sitl.mavlink.stream_socket import (  # noqa: E402, F401 (LinkClosed re-exported)
    LinkClosed,
    describe_error,
    send_all,
)
from octo_sitl.physics.mocap import MocapSample  # noqa: E402
from octo_sitl.physics.optical_flow import FlowSample  # noqa: E402
from octo_sitl.physics.rangefinder import RangeSample  # noqa: E402
from octo_sitl.physics.sensors import GpsSample, SensorSample  # noqa: E402

_ACT = mavlink.MAVLink_hil_actuator_controls_message.unpacker  # wire order: <QQ16fB
_ACT_ID = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ACT_CRC_EXTRA = bytes([mavlink.MAVLink_hil_actuator_controls_message.crc_extra])
_RECV_SIZE = 65536
_COMPACT_AT = 65536
_PEER = "the autopilot"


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
        self._held: list[bytes] | None = None  # sent data kept by `hold`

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

    def hold(self) -> None:
        """Keep what is sent from now on until `flush` (several links' steps are then
        written back to back: the first autopilot woken by its data cannot delay the
        sampling of the others)."""
        if self._held is None:
            self._held = []

    def flush(self) -> None:
        """Write what `hold` kept (LinkClosed as `send`)."""
        held, self._held = self._held, None
        if held:
            self.send(b"".join(held))

    def send(self, data: bytes, timeout: float = 5.0) -> None:
        """Write all of `data` (kept while held); LinkClosed when the peer is gone or stops
        reading."""
        if self.closed:
            raise LinkClosed("connection already closed")
        if self._held is not None:
            self._held.append(data)
            return
        self.stats.bytes_sent += send_all(self._sock, data, timeout=timeout, peer=_PEER,
                                          close=self.close)

    # -- receiving

    def fileno(self) -> int:
        """The socket's descriptor (-1 once closed), for waiting on several links at once."""
        return -1 if self.closed else self._sock.fileno()

    @property
    def has_events(self) -> bool:
        """Events already received and not yet taken by `next_event`."""
        return bool(self._events)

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
            raise LinkClosed(describe_error(e, _PEER)) from None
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

