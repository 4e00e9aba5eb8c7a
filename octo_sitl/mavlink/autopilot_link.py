"""The PX4 side of the simulator protocol (SPEC §7): a TCP client to the plant. Protocol only.

As PX4's simulator_mavlink: connect to 127.0.0.1:4560 (+instance), retrying until the
simulator listens; send one HEARTBEAT and one COMMAND_LONG SET_MESSAGE_INTERVAL(115
HIL_STATE_QUATERNION, 5000 us); then, for every HIL_SENSOR received, send exactly one
HIL_ACTUATOR_CONTROLS (controls[0..7] motors in [0, 1], mode 129 armed / 1 disarmed, flags
bit 0 = lockstep, time_usec = that HIL_SENSOR's time).

Received messages become typed samples, in SI (the units change here and only here): HIL_SENSOR
-> `SensorSample` (accel m/s^2 FRD, gyro rad/s, mag gauss -> T, abs_pressure hPa -> Pa,
pressure_alt m, temperature degC -> K; mag/baro "updated" from fields_updated), HIL_GPS ->
`GpsSample` (degE7 -> deg, mm -> m, eph/epv cm -> m, cm/s -> m/s), HIL_STATE_QUATERNION ->
`StateSample` (ground truth: logged, never estimated from), ODOMETRY (motion capture) ->
`MocapSample` stamped on receipt with the time of the last HIL_SENSOR, as PX4's
simulator_mavlink stamps it with its clock (estimator types UNKNOWN, NAIVE, VISION, VIO only:
PX4 v1.15 publishes MOCAP to vehicle_mocap_odometry, which EKF2 does not fuse; a pose with a
non-finite position, an unusable quaternion or another frame is counted bad), HIL_OPTICAL_FLOW
-> `FlowSample` and the downward DISTANCE_SENSOR (orientation PITCH_270) -> `RangeSample`, both
stamped on receipt as PX4's simulator_mavlink stamps them (handle_message_optical_flow,
handle_message_distance_sensor: timestamp hrt_absolute_time; an integration time beyond 0.5 s,
a non-finite integral or a reading with 0 % signal quality is kept as a sample the fusion
rejects, a malformed one is counted bad). Each HIL_SENSOR closes a `SimStep` with the GPS fix,
truth, pose, flow and range that preceded it.

Robustness: the parser resynchronises on garbage and bad CRCs (counted, skipped): a bad frame
is re-parsed from its second byte, so that a forged length cannot swallow the real frames
inside it, and a frame that stays incomplete for `resync_after` s loses its first byte; reads
are bounded. A closed or reset connection raises
`LinkClosed` (the runner then exits or reconnects, per its option).
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from collections import deque
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.mavlink.simulator_link import (  # noqa: E402
    FIELDS_BARO,
    FIELDS_MAG,
    MSG_ID_HIL_STATE_QUATERNION,
    PX4_SIM_PORT,
    FastDecoder,
    FastPacker,
    LinkClosed,
    StateSample,
)
from octo_sitl.mavlink.stream_socket import describe_error, send_all  # noqa: E402
from octo_sitl.physics.mocap import MocapSample  # noqa: E402
from octo_sitl.physics.optical_flow import FlowSample  # noqa: E402
from octo_sitl.physics.rangefinder import RangeConfig, RangeSample  # noqa: E402
from octo_sitl.physics.sensors import GpsSample, SensorSample  # noqa: E402

GAUSS_PER_TESLA = 1.0e4
STATE_INTERVAL_US = 5000  # PX4 asks for HIL_STATE_QUATERNION every 5 ms
MODE_ARMED = 129  # MAV_MODE_FLAG_SAFETY_ARMED | MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MODE_DISARMED = 1
FLAG_LOCKSTEP = 1
_RECV_SIZE = 65536
_PEER = "the simulator"
_G_MG = 9.80665e-3  # m/s^2 per mG
# the lockstep messages through simulator_link's fast codec (equal to pymavlink's; tested)
_SIM_DECODER = FastDecoder([mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_hil_gps_message,
                            mavlink.MAVLink_hil_state_quaternion_message])
_CONTROLS = FastPacker(mavlink.MAVLink_hil_actuator_controls_message)

__all__ = ["AutopilotLink", "LinkClosed", "LinkStats", "SimStep", "PX4_SIM_PORT"]


@dataclass
class LinkStats:
    """Counters of one connection."""

    bytes_received: int = 0
    bytes_sent: int = 0
    sensors: int = 0  # HIL_SENSOR received
    gps: int = 0
    states: int = 0
    odometry: int = 0  # ODOMETRY poses taken (estimator types EKF2 fuses)
    flow: int = 0  # HIL_OPTICAL_FLOW samples taken
    ranges: int = 0  # downward DISTANCE_SENSOR readings taken
    answers: int = 0  # HIL_ACTUATOR_CONTROLS sent
    bad_frames: int = 0  # bad CRC / undecodable
    resyncs: int = 0
    other: dict[str, int] = field(default_factory=dict)  # other valid messages by name


@dataclass(frozen=True, slots=True)
class SimStep:
    """One lockstep step as received: the HIL_SENSOR sample and what preceded it."""

    sensor: SensorSample
    gps: GpsSample | None  # the latest HIL_GPS since the previous step
    truth: StateSample | None  # the latest HIL_STATE_QUATERNION since the previous step
    sensor_id: int = 0
    vision: MocapSample | None = None  # the latest ODOMETRY pose since the previous step
    flow: FlowSample | None = None  # the latest HIL_OPTICAL_FLOW since the previous step
    range_down: RangeSample | None = None  # the latest downward DISTANCE_SENSOR since then


def sensor_sample(m: mavlink.MAVLink_hil_sensor_message) -> SensorSample:
    """HIL_SENSOR -> SensorSample (SI)."""
    f = int(m.fields_updated)
    k = 1.0 / GAUSS_PER_TESLA
    return SensorSample(
        int(m.time_usec), (float(m.xacc), float(m.yacc), float(m.zacc)),
        (float(m.xgyro), float(m.ygyro), float(m.zgyro)),
        (float(m.xmag) * k, float(m.ymag) * k, float(m.zmag) * k),
        float(m.abs_pressure) * 100.0, float(m.pressure_alt), float(m.temperature) + 273.15,
        bool(f & FIELDS_MAG), bool(f & FIELDS_BARO))


def gps_sample(m: mavlink.MAVLink_hil_gps_message) -> GpsSample:
    """HIL_GPS -> GpsSample (SI); unknown accuracies (65535) become inf."""
    eph = float("inf") if m.eph == 65535 else m.eph * 0.01
    epv = float("inf") if m.epv == 65535 else m.epv * 0.01
    sats = 0 if m.satellites_visible == 255 else int(m.satellites_visible)
    return GpsSample(int(m.time_usec), m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                     (m.vn * 0.01, m.ve * 0.01, m.vd * 0.01), eph, epv, int(m.fix_type), sats)


# ODOMETRY estimator types PX4 v1.15 publishes as vehicle_visual_odometry (EKF2 fuses those)
_VISUAL_TYPES = (mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, mavlink.MAV_ESTIMATOR_TYPE_NAIVE,
                 mavlink.MAV_ESTIMATOR_TYPE_VISION, mavlink.MAV_ESTIMATOR_TYPE_VIO)
_POSE_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD)


def odometry_sample(m: mavlink.MAVLink_odometry_message, stamp_usec: int) -> MocapSample | None:
    """ODOMETRY -> MocapSample stamped `stamp_usec` (None: not a pose EKF2 would fuse);
    ValueError for an unusable pose."""
    if m.estimator_type not in _VISUAL_TYPES:
        return None
    if m.frame_id not in _POSE_FRAMES:
        raise ValueError(f"frame {m.frame_id}")
    p = (float(m.x), float(m.y), float(m.z))
    q = tuple(float(v) for v in m.q)
    n = math.sqrt(sum(v * v for v in q))
    if not (all(math.isfinite(v) for v in p) and math.isfinite(n) and 0.5 < n < 1.5):
        raise ValueError("non-finite position or quaternion")
    q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
    cov = m.pose_covariance
    sp = math.sqrt(cov[0]) if math.isfinite(cov[0]) and cov[0] > 0 else math.nan
    sa = math.sqrt(cov[15]) if math.isfinite(cov[15]) and cov[15] > 0 else math.nan
    v = (float(m.vx), float(m.vy), float(m.vz))
    return MocapSample(stamp_usec, p, q, v, sp, sa, math.nan)


RANGE_DOWN = mavlink.MAV_SENSOR_ROTATION_PITCH_270  # 25, the downward facing laser


def flow_sample(m: mavlink.MAVLink_hil_optical_flow_message, stamp_usec: int) -> FlowSample:
    """HIL_OPTICAL_FLOW -> FlowSample stamped `stamp_usec` (rad, the sensor's convention;
    distance m, -1 unknown). ValueError for a negative integration time."""
    span = int(m.integration_time_us)
    if span < 0:
        raise ValueError("integration time")
    return FlowSample(stamp_usec, span, (float(m.integrated_x), float(m.integrated_y)),
                      (float(m.integrated_xgyro), float(m.integrated_ygyro),
                       float(m.integrated_zgyro)), float(m.distance), int(m.quality))


def range_sample(m: mavlink.MAVLink_distance_sensor_message, stamp_usec: int
                 ) -> RangeSample | None:
    """The downward DISTANCE_SENSOR -> RangeSample stamped `stamp_usec` (None: another
    orientation). Outside [min, max] or at signal quality 1 (PX4's 0 %) the distance is None."""
    if m.orientation != RANGE_DOWN:
        return None
    lo, hi, cur = m.min_distance * 0.01, m.max_distance * 0.01, m.current_distance * 0.01
    if not hi > lo:
        raise ValueError("range limits")
    cov = float(m.covariance) if m.covariance not in (0, 255) else 1.0
    cfg = RangeConfig(min_m=lo, max_m=hi, noise_m=math.sqrt(cov) * 0.01)
    ok = lo <= cur <= hi and m.signal_quality != 1
    return RangeSample(stamp_usec, int(m.id), int(m.orientation), cur if ok else None, cfg)


def state_sample(m: mavlink.MAVLink_hil_state_quaternion_message) -> StateSample:
    """HIL_STATE_QUATERNION -> StateSample (SI; ground truth)."""
    q = tuple(float(v) for v in m.attitude_quaternion)
    return StateSample(
        int(m.time_usec), (q[0], q[1], q[2], q[3]),
        (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)),
        m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
        (m.xacc * _G_MG, m.yacc * _G_MG, m.zacc * _G_MG), m.true_airspeed * 0.01)


class AutopilotLink:
    """The autopilot's TCP connection to the simulator."""

    def __init__(self, host: str = "127.0.0.1", port: int = PX4_SIM_PORT, *,
                 system_id: int = 1, component_id: int = 1, resync_after: float = 0.1) -> None:
        self.host = host
        self.port = port
        self.resync_after = resync_after
        self._enc = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._sock: socket.socket | None = None
        self.stats = LinkStats()
        self.closed = True

    # -- connection

    def connect(self, timeout: float | None = None, retry: float = 0.2,
                should_stop=None) -> bool:
        """Connect, retrying every `retry` s until the simulator listens (forever when
        `timeout` is None, as PX4). False on timeout or when `should_stop()` turns true."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if should_stop is not None and should_stop():
                return False
            try:
                sock = socket.create_connection((self.host, self.port), timeout=1.0)
            except OSError:
                if deadline is not None and time.monotonic() >= deadline:
                    return False
                time.sleep(retry)
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            self._sock = sock
            self._poll = select.poll()
            self._poll.register(sock.fileno(), select.POLLIN)
            self._reset_stream()
            self.closed = False
            return True

    def _reset_stream(self) -> None:
        """A new connection's parser, pending steps, latest samples and counters."""
        self._new_parser()
        self._pending: deque = deque()
        self._gps: GpsSample | None = None
        self._truth: StateSample | None = None
        self._vision: MocapSample | None = None
        self._flow: FlowSample | None = None
        self._range: RangeSample | None = None
        self._last_sensor_usec: int | None = None
        self._partial_since: float | None = None
        self.stats = LinkStats()

    def handshake(self, state_interval_us: int = STATE_INTERVAL_US) -> None:
        """PX4's opening: one HEARTBEAT, one SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION)."""
        hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
        cmd = mavlink.MAVLink_command_long_message(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_ID_HIL_STATE_QUATERNION,
            float(state_interval_us), 0, 0, 0, 0, 0)
        self._send(self._pack(hb) + self._pack(cmd))

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            try:
                self._poll.unregister(self._sock.fileno())
            except (KeyError, ValueError, OSError):
                pass
            self._sock.close()
            self._sock = None
        self.closed = True

    def fileno(self) -> int:
        return -1 if self._sock is None else self._sock.fileno()

    # -- sending

    def _pack(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self._enc)
        self._enc.seq = (self._enc.seq + 1) & 0xFF
        return buf

    def send_controls(self, time_usec: int, controls: tuple[float, ...], armed: bool) -> None:
        """The HIL_ACTUATOR_CONTROLS answering the HIL_SENSOR of `time_usec`."""
        c = list(controls[:16])
        if len(c) < 16:
            c += [0.0] * (16 - len(c))
        self._send(_CONTROLS.pack(self._enc, (time_usec, c, MODE_ARMED if armed else
                                              MODE_DISARMED, FLAG_LOCKSTEP)))
        self.stats.answers += 1

    def _send(self, data: bytes, timeout: float = 5.0) -> None:
        if self._sock is None:
            raise LinkClosed("not connected")
        self.stats.bytes_sent += send_all(self._sock, data, timeout=timeout, peer=_PEER,
                                          close=self.close)

    # -- receiving

    def _new_parser(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True

    def next_step(self, timeout: float) -> SimStep | None:
        """The next HIL_SENSOR (with the GPS fix and truth received before it); None after
        `timeout` s (wall). LinkClosed when the simulator is gone."""
        if self._pending:
            return self._pending.popleft()
        if self._sock is None:
            raise LinkClosed("not connected")
        deadline = time.monotonic() + timeout
        while True:
            wait = max(0.0, deadline - time.monotonic())
            partial = self._mav.buf_len() > 0
            if partial:
                wait = min(wait, self.resync_after)
            ready = self._poll.poll(wait * 1000.0)
            if ready:
                self._read()
                if self._pending:
                    return self._pending.popleft()
            elif partial:
                now = time.monotonic()
                if self._partial_since is None:
                    self._partial_since = now
                elif now - self._partial_since >= self.resync_after:
                    self._partial_since = None
                    self._resync()
                    if self._pending:
                        return self._pending.popleft()
            if time.monotonic() >= deadline:
                return None

    def _read(self) -> None:
        assert self._sock is not None
        try:
            data = self._sock.recv(_RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self.close()
            raise LinkClosed(describe_error(e, _PEER)) from None
        if not data:
            self.close()
            raise LinkClosed("the simulator closed the connection")
        self.stats.bytes_received += len(data)
        self._partial_since = None
        self._feed(data)

    def _feed(self, data: bytes) -> None:
        mav = self._mav
        if mav.buf_len() == 0:  # the lockstep messages directly, the rest through pymavlink
            fast: list = []
            pos = _SIM_DECODER.leading(data, fast)
            for msg_id, _, _, _, record in fast:
                self._message(record, msg_id)
            if pos:
                data = data[pos:]
                if not data:
                    return
        chunk = data
        while True:
            try:
                m = mav.parse_char(chunk)
            except Exception:  # noqa: BLE001 - a parser error must not stop the autopilot
                self.stats.bad_frames += 1
                rest = bytes(mav.buf[mav.buf_index + 1:])
                self._new_parser()
                mav = self._mav
                chunk = rest
                continue
            chunk = b""
            if m is None:
                break
            if m.get_msgId() == mavlink.MAVLINK_MSG_ID_BAD_DATA:
                # a bad frame (CRC, forged length) may hold real frames: re-parse all of it
                # but its first byte
                self.stats.bad_frames += 1
                bad = bytes(getattr(m, "data", b"") or b"")
                rest = bad[1:] + bytes(mav.buf[mav.buf_index:])
                self._new_parser()
                mav = self._mav
                chunk = rest
                if not chunk:
                    break
                continue
            self._message(m)
        if mav.buf_index > 65536:
            mav.buf = mav.buf[mav.buf_index:]
            mav.buf_index = 0

    def _resync(self) -> None:
        """Drop the first byte of a frame that stayed incomplete."""
        self.stats.resyncs += 1
        mav = self._mav
        rest = bytes(mav.buf[mav.buf_index + 1:])
        self._new_parser()
        if rest:
            self._feed(rest)

    def _message(self, m, mid: int | None = None) -> None:
        """One message: a pymavlink message, or a fast decoder's record with its id."""
        st = self.stats
        if mid is None:
            mid = m.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
            try:
                s = sensor_sample(m)
            except (TypeError, ValueError, OverflowError):
                st.bad_frames += 1
                return
            st.sensors += 1
            self._pending.append(SimStep(s, self._gps, self._truth, int(m.id), self._vision,
                                         self._flow, self._range))
            self._gps = None
            self._truth = None
            self._vision = None
            self._flow = None
            self._range = None
            self._last_sensor_usec = s.time_usec
        elif mid == mavlink.MAVLINK_MSG_ID_HIL_GPS:
            try:
                self._gps = gps_sample(m)
                st.gps += 1
            except (TypeError, ValueError, OverflowError):
                st.bad_frames += 1
        elif mid == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            try:
                self._truth = state_sample(m)
                st.states += 1
            except (TypeError, ValueError, OverflowError):
                st.bad_frames += 1
        elif mid == mavlink.MAVLINK_MSG_ID_ODOMETRY and self._last_sensor_usec is not None:
            try:
                v = odometry_sample(m, self._last_sensor_usec)
            except (TypeError, ValueError, OverflowError, IndexError):
                st.bad_frames += 1
                return
            if v is None:
                st.other["ODOMETRY (not fused)"] = st.other.get("ODOMETRY (not fused)", 0) + 1
            else:
                self._vision = v
                st.odometry += 1
        elif mid == mavlink.MAVLINK_MSG_ID_HIL_OPTICAL_FLOW and \
                self._last_sensor_usec is not None:
            try:
                self._flow = flow_sample(m, self._last_sensor_usec)
                st.flow += 1
            except (TypeError, ValueError, OverflowError):
                st.bad_frames += 1
        elif mid == mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR and self._last_sensor_usec is not None:
            try:
                r = range_sample(m, self._last_sensor_usec)
            except (TypeError, ValueError, OverflowError):
                st.bad_frames += 1
                return
            if r is None:
                st.other["DISTANCE_SENSOR"] = st.other.get("DISTANCE_SENSOR", 0) + 1
            else:
                self._range = r
                st.ranges += 1
        elif mid in (mavlink.MAVLINK_MSG_ID_BAD_DATA, mavlink.MAVLINK_MSG_ID_UNKNOWN):
            st.bad_frames += 1
        else:
            name = m.get_type()
            st.other[name] = st.other.get(name, 0) + 1

