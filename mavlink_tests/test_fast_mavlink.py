"""The fast MAVLink codec of `octo_sitl.mavlink.simulator_link` (FastPacker, FastUnpacker,
FastDecoder) against pymavlink itself, and every place that uses it: the companion's
OffboardClient, the autopilot's simulator link and its GCS/API endpoints.

Encoding must be byte-identical to pymavlink's (sequence numbers, MAVLink 2 trailing-zero
truncation, extension fields, signing); decoding must give pymavlink's values (truncated
payloads, payloads longer than the dialect knows); anything the fast path does not take (other
ids, signed or damaged frames, garbage) must reach pymavlink unchanged.
"""

from __future__ import annotations

import math
import os
import random
import socket
import struct
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from pymavlink.generator.mavcrc import x25crc_slow  # noqa: E402

from octo_sitl.mavlink import gcs_endpoint as ge  # noqa: E402
from octo_sitl.mavlink import simulator_link as link  # noqa: E402
from octo_sitl.mavlink.autopilot_link import AutopilotLink  # noqa: E402
from octo_sitl.mavlink.gcs import transport as gt  # noqa: E402
from octo_sitl.mavlink.offboard_client import OffboardClient  # noqa: E402
from octo_sitl.physics.sensors import GpsSample, SensorSample  # noqa: E402

KEY = bytes(range(32))
# numeric classes of every shape: extension fields (HIL_SENSOR.id, HIL_GPS.id/yaw,
# SYS_STATUS.*_extended, GPS_RAW_INT.alt_ellipsoid.., ATTITUDE_QUATERNION.repr_offset_q,
# HOME_POSITION.time_usec), arrays, 8-bit to 64-bit integers, floats
CLASSES = [
    mavlink.MAVLink_attitude_message, mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_set_actuator_control_target_message,
    mavlink.MAVLink_set_attitude_target_message,
    mavlink.MAVLink_set_position_target_local_ned_message,
    mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_hil_gps_message,
    mavlink.MAVLink_hil_state_quaternion_message, mavlink.MAVLink_hil_actuator_controls_message,
    mavlink.MAVLink_sys_status_message, mavlink.MAVLink_gps_raw_int_message,
    mavlink.MAVLink_attitude_quaternion_message, mavlink.MAVLink_home_position_message,
    mavlink.MAVLink_global_position_int_message, mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_command_ack_message, mavlink.MAVLink_extended_sys_state_message,
    mavlink.MAVLink_vfr_hud_message, mavlink.MAVLink_mission_current_message,
    mavlink.MAVLink_battery_status_message, mavlink.MAVLink_command_long_message,
]
_INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
               "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
               "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
               "int64_t": (-2**63, 2**63 - 1)}
_SPECIAL = [0.0, -0.0, math.nan, math.inf, -math.inf, 1e-45, 3.4e38]


def _scalar(rng: random.Random, ftype: str):
    if ftype in _INT_RANGES:
        lo, hi = _INT_RANGES[ftype]
        return rng.choice([0, 0, lo, hi, rng.randint(lo, hi), rng.randint(0, 9)])
    assert ftype in ("float", "double"), ftype
    return rng.choice([0.0, rng.choice(_SPECIAL), rng.uniform(-1e4, 1e4), rng.random()])


def random_values(rng: random.Random, cls: type) -> tuple:
    """Constructor-order values for `cls`; often zero at the end (truncation)."""
    out = []
    zero_tail = rng.random() < 0.3
    for i, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if zero_tail and i > len(cls.fieldnames) // 2:
            v = [0] * n if n else 0
            if ftype in ("float", "double"):
                v = [0.0] * n if n else 0.0
        elif n:
            v = [_scalar(rng, ftype) for _ in range(n)]
        else:
            v = _scalar(rng, ftype)
        out.append(v)
    return tuple(out)


def _pair(signing: bool, link_id: int = 3) -> tuple[mavlink.MAVLink, mavlink.MAVLink]:
    a = mavlink.MAVLink(None, srcSystem=7, srcComponent=190)
    b = mavlink.MAVLink(None, srcSystem=7, srcComponent=190)
    if signing:
        for m in (a, b):
            m.signing.secret_key = KEY
            m.signing.link_id = link_id
            m.signing.sign_outgoing = True
            m.signing.timestamp = 123_456_789_012
    return a, b


def _same_fields(got, ref) -> None:
    for name in ref.get_fieldnames():
        g, r = getattr(got, name), getattr(ref, name)
        if isinstance(r, list):
            assert isinstance(g, list) and len(g) == len(r), name
            for x, y in zip(g, r, strict=True):
                assert x == y or (x != x and y != y), name
        else:
            assert type(g) is type(r) and (g == r or (g != g and r != r)), name


# ---------------------------------------------------------------------------- the codec


def test_x25_crc_both_implementations_match_pymavlink():
    rng = random.Random(3)
    for n in (0, 1, 2, 17, 255, 300):
        data = bytes(rng.getrandbits(8) for _ in range(n))
        assert link.x25_crc(data) == x25crc_slow(data).crc
        assert link._x25_crc_hqx(data) == x25crc_slow(data).crc


@pytest.mark.parametrize("signing", [False, True], ids=["unsigned", "signed"])
def test_fast_packer_is_byte_identical_to_pymavlink(signing):
    rng = random.Random(11)
    fast, ref = _pair(signing)
    packers = {cls: link.FastPacker(cls) for cls in CLASSES}
    n = 0
    for _ in range(60):
        for cls, packer in packers.items():
            values = random_values(rng, cls)
            try:
                expect = cls(*values).pack(ref)
            except (struct.error, OverflowError):  # e.g. 3.4e38 rounds past float32
                with pytest.raises((struct.error, OverflowError)):
                    packer.pack(fast, values)
                assert fast.seq == ref.seq
                continue
            ref.seq = (ref.seq + 1) & 0xFF
            assert packer.pack(fast, values) == expect, cls.msgname
            assert fast.seq == ref.seq
            assert fast.signing.timestamp == ref.signing.timestamp
            n += 1
    assert n > 1000


@pytest.mark.parametrize("signing", [False, True], ids=["unsigned", "signed"])
def test_fast_unpacker_equals_pymavlink_decode(signing):
    rng = random.Random(12)
    enc, _ = _pair(signing)
    dec = mavlink.MAVLink(None)  # no key: it parses signed frames without checking them
    unpackers = {cls: link.FastUnpacker(cls) for cls in CLASSES}
    for _ in range(40):
        for cls, u in unpackers.items():
            try:
                frame = cls(*random_values(rng, cls)).pack(enc)
            except (struct.error, OverflowError):
                continue
            enc.seq = (enc.seq + 1) & 0xFF
            ref = dec.decode(bytearray(frame))
            got = u.message(frame)
            assert type(got) is type(ref)
            _same_fields(got, ref)
            assert vars(got.get_header()) == vars(ref.get_header())
            assert got.get_msgbuf() == ref.get_msgbuf()
            assert got.get_crc() == ref.get_crc() and got._payload == ref._payload
            assert got.get_signed() == ref.get_signed()
            sig = 13 if signing else 0
            rec = u.record(frame[10:len(frame) - 2 - sig])
            _same_fields(rec, ref)


def _reframe(payload: bytes, cls: type, seq: int = 0) -> bytes:
    """An unsigned MAVLink 2 frame of `cls` with exactly this payload (no truncation)."""
    mid = cls.id
    head = struct.pack("<BBBBBBBHB", 253, len(payload), 0, 0, seq, 1, 1, mid & 0xFFFF, mid >> 16)
    body = head + payload
    return body + struct.pack("<H", x25crc_slow(body[1:] + bytes([cls.crc_extra])).crc)


def test_decoding_longer_and_shorter_payloads_as_pymavlink():
    """A payload longer than the dialect knows (a newer extension field) is cut, a short one
    zero-padded, as pymavlink does."""
    dec = mavlink.MAVLink(None)
    rng = random.Random(13)
    for cls in CLASSES:
        u = link.FastUnpacker(cls)
        size = cls.unpacker.size
        for plen in (1, size // 2, size - 1, size, size + 5, min(255, size + 40)):
            payload = bytes(rng.getrandbits(8) for _ in range(plen))
            frame = _reframe(payload, cls)
            ref = dec.decode(bytearray(frame))
            _same_fields(u.message(frame), ref)
            _same_fields(u.record(payload), ref)
            out: list = []
            assert link.FastDecoder([cls]).leading(frame, out) == len(frame)
            _same_fields(out[0][4], ref)


def test_fast_decoder_takes_leading_frames_and_leaves_the_rest_to_pymavlink():
    rng = random.Random(14)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    att, lpos = mavlink.MAVLink_attitude_message, mavlink.MAVLink_local_position_ned_message
    d = link.FastDecoder([att, lpos])

    def frame(cls=att):
        f = cls(*random_values(rng, cls)).pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        return f

    good = [frame(att), frame(lpos), frame(att)]
    hb = frame(mavlink.MAVLink_heartbeat_message)
    bad = bytearray(frame(lpos))
    bad[14] ^= 0x40
    signer, _ = _pair(True)
    signed = att(*random_values(rng, att)).pack(signer)
    for tail in (hb, bytes(bad), signed, b"\x00garbage", frame(att)[:-3]):
        data = b"".join(good) + tail + good[0]
        out: list = []
        pos = d.leading(data, out)
        assert pos == sum(map(len, good)) and len(out) == 3
        ref = mavlink.MAVLink(None)
        for (msg_id, seq, sysid, compid, rec), f in zip(out, good, strict=True):
            m = ref.decode(bytearray(f))
            assert (msg_id, seq, sysid, compid) == (m.get_msgId(), m.get_seq(),
                                                    m.get_srcSystem(), m.get_srcComponent())
            _same_fields(rec, m)
    out = []
    assert d.leading(b"", out) == 0 and d.leading(hb + good[0], out) == 0 and not out


# ---------------------------------------------------------------------------- the companion


def _client_pair(signing: bool = False):
    """An OffboardClient on a free UDP port and a pymavlink 'autopilot' socket talking to it."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    client = OffboardClient(f"udpin:127.0.0.1:{port}", signing_key=KEY if signing else None)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(2.0)
    return client, ap, ("127.0.0.1", port)


def _autopilot_datagrams(rng: random.Random, n: int, enc: mavlink.MAVLink) -> list[bytes]:
    """Telemetry as GcsEndpoints batches it: ATTITUDE + LOCAL_POSITION_NED per step, other
    messages now and then (first or last in the datagram), garbage, another system."""
    out = []
    for k in range(n):
        t = 1000 + 4 * k
        parts = []
        if k % 7 == 3:
            parts.append(mavlink.MAVLink_heartbeat_message(14, 12, 129, 393216, 4, 3))
        a = mavlink.MAVLink_attitude_message(t, *[rng.uniform(-1, 1) for _ in range(6)])
        p = mavlink.MAVLink_local_position_ned_message(t, *[rng.uniform(-5, 5) for _ in range(6)])
        parts += [a, p] if k % 2 else [p, a]
        if k % 5 == 1:
            parts.append(mavlink.MAVLink_extended_sys_state_message(0, 1 + k % 3))
        if k % 11 == 4:  # a non-finite estimate: that pair is skipped
            parts[-1 if isinstance(parts[-1], type(p)) else -2] = \
                mavlink.MAVLink_local_position_ned_message(t, math.nan, 0, 0, 0, 0, 0)
        data = b""
        for m in parts:
            data += m.pack(enc)
            enc.seq = (enc.seq + 1) & 0xFF
        if k % 13 == 6:
            data += b"\x01\x02junk"
        out.append(data)
    other = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    out.insert(5, mavlink.MAVLink_attitude_message(1016, 0, 0, 0, 0, 0, 0).pack(other))
    return out


@pytest.mark.parametrize("signing", [False, True], ids=["unsigned", "signed"])
def test_offboard_client_fast_path_equals_mavutil(signing):
    """The same datagrams through the fast UDP path and through mavutil's recv_match: the
    same samples, the same other messages in `last`, the same bytes for the setpoints."""
    results = []
    for fast in (True, False):
        rng = random.Random(21)
        client, ap, addr = _client_pair(signing)
        try:
            assert client._udp  # MAVLink 2 UDP: the fast path applies
            client._udp = fast
            enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            if signing:
                enc.signing.secret_key = KEY
                enc.signing.sign_outgoing = True
                enc.signing.link_id = 1
                enc.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            datagrams = _autopilot_datagrams(random.Random(22), 60, enc)
            for d in datagrams:
                ap.sendto(d, addr)
            samples, lasts, sent = [], [], []
            while True:
                try:
                    s = client.next_sample(0.3)
                except Exception:  # noqa: BLE001 - AutopilotTimeout: all read
                    break
                samples.append(s)
                ext = client.last.get("EXTENDED_SYS_STATE")
                lasts.append(None if ext is None else (ext.landed_state, ext.get_seq()))
                client.send_actuators(s.time_usec, tuple(rng.random() for _ in range(8)))
                client.send_attitude(s.time_usec, (1.0, 0.0, 0.0, 0.0), rng.random())
                sent.append(ap.recv(1000))
                sent.append(ap.recv(1000))
            results.append((samples, lasts, [x if not signing else x[:-13] for x in sent],
                            client.conn.mav.seq, "HEARTBEAT" in client.last))
        finally:
            client.close()
            ap.close()
    (s1, l1, b1, q1, h1), (s2, l2, b2, q2, h2) = results
    assert len(s1) > 40 and s1 == s2 and l1 == l2 and q1 == q2 and h1 == h2
    assert b1 == b2  # (signed: up to the signature, whose timestamp is the wall clock)
    if signing:  # the signed frames verify with the key
        assert all(x[2] & 1 for x in b1)


def test_offboard_client_setpoints_match_pymavlink_send():
    client, ap, addr = _client_pair()
    try:
        ap.sendto(mavlink.MAVLink_heartbeat_message(14, 12, 0, 0, 3, 3).pack(
            mavlink.MAVLink(None, srcSystem=1, srcComponent=1)), addr)
        client.wait_heartbeat(2.0)
        ref = mavlink.MAVLink(None, srcSystem=client.conn.mav.srcSystem,
                              srcComponent=client.conn.mav.srcComponent)
        ref.seq = client.conn.mav.seq
        rng = random.Random(23)
        for k in range(50):
            motors = tuple(rng.choice([0.0, 1.0, rng.random()]) for _ in range(8))
            client.send_actuators(1000 * k, motors)
            assert ap.recv(1000) == mavlink.MAVLink_set_actuator_control_target_message(
                1000 * k, 0, 1, 1, list(motors)).pack(ref)
            ref.seq = (ref.seq + 1) & 0xFF
            q = tuple(rng.uniform(-1, 1) for _ in range(4))
            client.send_attitude(4000 * k, q, 0.5)
            assert ap.recv(1000) == mavlink.MAVLink_set_attitude_target_message(
                4 * k, 1, 1, 0b111, list(q), 0.0, 0.0, 0.0, 0.5).pack(ref)
            ref.seq = (ref.seq + 1) & 0xFF
        assert client.conn.mav.total_packets_sent == 100
    finally:
        client.close()
        ap.close()


# ---------------------------------------------------------------------------- the autopilot


def _sim_stream(rng: random.Random, n: int) -> bytes:
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=200)
    data = b""
    for k in range(n):
        t = 2000 + 4000 * k
        if k % 25 == 0:
            g = GpsSample(t, 47.39 + rng.random() * 1e-3, 8.54, 488.0 + rng.random(),
                          (rng.random(), 0.0, -rng.random()), 0.8, 1.2, 3, 10)
            data += link.FAST_HIL_GPS.pack(enc, link.hil_gps_values(g))
        if k % 5 != 4:
            st = link.StateSample(t, (1.0, 0.0, 0.0, 0.0), (0.1, 0.2, 0.3), 47.39, 8.54, 488.0,
                                  (0.1, 0.0, 0.0), (0.0, 0.0, -9.8), 0.1)
            data += link.FAST_HIL_STATE.pack(enc, link.hil_state_values(st))
        s = SensorSample(t, (rng.uniform(-1, 1), 0.0, -9.8), (0.0, rng.uniform(-1, 1), 0.0),
                         (2e-5, 0.0, 4e-5), 95000.0 + rng.random(), 488.0, 288.0,
                         k % 2 == 0, k % 5 == 0)
        data += link.FAST_HIL_SENSOR.pack(enc, link.hil_sensor_values(s, k % 3))
        if k % 9 == 2:
            data += mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(enc)
    return data


def _fed_link(data: bytes, chunk: int, fast: bool, monkeypatch) -> tuple[list, dict]:
    from octo_sitl.mavlink import autopilot_link as al
    lk = AutopilotLink()
    lk._reset_stream()  # what connect() does once the socket is up
    with monkeypatch.context() as mp:
        if not fast:
            mp.setattr(al, "_SIM_DECODER", link.FastDecoder([]))
        for i in range(0, len(data), chunk):
            lk._feed(data[i:i + chunk])
    return list(lk._pending), vars(lk.stats)


@pytest.mark.parametrize("chunk", [1 << 20, 97, 13], ids=["whole", "torn97", "torn13"])
def test_autopilot_link_fast_decoding_equals_pymavlink(chunk, monkeypatch):
    data = _sim_stream(random.Random(31), 120)
    fast, st_fast = _fed_link(data, chunk, True, monkeypatch)
    slow, st_slow = _fed_link(data, chunk, False, monkeypatch)
    assert len(fast) == 120 and fast == slow and st_fast == st_slow


def test_autopilot_link_controls_are_byte_identical_to_pymavlink():
    a, b = socket.socketpair()
    try:
        lk = AutopilotLink()
        lk._sock = a
        ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        rng = random.Random(32)
        for k in range(100):
            c = tuple(rng.choice([0.0, 1.0, rng.random(), math.nan]) for _ in range(8))
            armed = k % 3 != 0
            lk.send_controls(4000 * k, c, armed)
            expect = mavlink.MAVLink_hil_actuator_controls_message(
                4000 * k, list(c) + [0.0] * 8, 129 if armed else 1, 1).pack(ref)
            ref.seq = (ref.seq + 1) & 0xFF
            assert b.recv(1000) == expect
    finally:
        a.close()
        b.close()


class _Core:
    """The real AutopilotCore, stepped by hand with synthetic samples."""

    def __init__(self):
        from octo_sitl.autopilot.core import AutopilotCore
        self.core = AutopilotCore()

    def step(self, k: int) -> None:
        t = 2000 + 4000 * k
        s = SensorSample(t, (0.01 * math.sin(k), 0.0, -9.80665), (0.001 * k % 0.3, 0.0, 0.0),
                         (2e-5, 0.0, 4e-5), 95000.0, 488.0, 288.0, k % 2 == 0, k % 5 == 0)
        g = GpsSample(t, 47.397742 + 1e-8 * k, 8.545594, 488.0, (0.01, 0.0, 0.0), 0.5, 0.8, 3,
                      10) if k % 25 == 0 else None
        self.core.step(s, g)


def test_core_kinematics_equal_its_status():
    c = _Core()
    for k in range(300):
        c.step(k)
        kin = c.core.kinematics()
        c.core._status = None
        fresh = c.core.kinematics()
        s = c.core.status()
        for got in (kin, fresh, c.core.kinematics()):
            assert got == (s.time_usec, s.position, s.velocity, s.attitude, s.quaternion,
                           s.body_rates, s.mission_current)


def _endpoint_run(monkeypatch, fast: bool, signing: bool, steps: int = 400):
    """Every datagram GcsEndpoints sends (real core, both links, default and 250 Hz
    streams) and every setpoint it hands the core, with or without the fast codec."""
    from octo_sitl.autopilot.interface import ActuatorSetpoint
    clock = iter(range(10**12, 10**13, 1000))
    monkeypatch.setattr(gt, "_signing_now", lambda: next(clock))
    if not fast:
        monkeypatch.setattr(gt, "_FAST_PACK", {})
        monkeypatch.setattr(gt, "_FAST_DECODE", {})
    c = _Core()
    got_setpoints = []
    real = c.core.offboard_setpoint
    c.core.offboard_setpoint = lambda sp: (got_setpoints.append(sp), real(sp))

    def sock():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        return s
    gcs, api = sock(), sock()
    ep = ge.GcsEndpoints(c.core, gcs_port=gcs.getsockname()[1], api_port=api.getsockname()[1],
                         gcs_local_port=0, api_local_port=0,
                         signing_key=KEY if signing else None)
    ep.set_message_interval("api", ge.ATTITUDE, 4000)
    ep.set_message_interval("api", ge.LOCAL_POSITION_NED, 4000)
    companion = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
    if signing:
        companion.signing.secret_key = KEY
        companion.signing.sign_outgoing = True
        companion.signing.link_id = 1
        companion.signing.timestamp = 10**12 + 5
    rng = random.Random(41)
    received = []
    try:
        for k in range(steps):
            c.step(k)
            t = 2000 + 4000 * k
            if k % 3 == 0:
                msgs = [mavlink.MAVLink_set_actuator_control_target_message(
                    t, 0, 1, 1, [rng.random() for _ in range(8)])]
                if k % 9 == 0:
                    msgs.append(mavlink.MAVLink_set_attitude_target_message(
                        t // 1000, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, rng.random()))
                if k % 15 == 0:
                    msgs.append(mavlink.MAVLink_set_position_target_local_ned_message(
                        t // 1000, 1, 1, 1, 0b0000_1001_1111_1000, 1.0, 2.0, -3.0,
                        0, 0, 0, 0, 0, 0, 0.5, 0))
                data = b""
                for m in msgs:
                    data += m.pack(companion)
                    companion.seq = (companion.seq + 1) & 0xFF
                api.sendto(data, ep.local_address("api"))
            ep.service(t)
            for s in (gcs, api):
                while True:
                    try:
                        received.append(s.recv(65536))
                    except BlockingIOError:
                        break
    finally:
        ep.close()
        gcs.close()
        api.close()
    return received, [(type(sp), vars(sp)) if not isinstance(sp, ActuatorSetpoint) else sp
                      for sp in got_setpoints], vars(ep.stats)


@pytest.mark.parametrize("signing", [False, True], ids=["unsigned", "signed"])
def test_gcs_endpoints_fast_codec_changes_no_byte(monkeypatch, signing):
    assert {mavlink.MAVLink_attitude_message, mavlink.MAVLink_local_position_ned_message,
            mavlink.MAVLink_heartbeat_message,
            mavlink.MAVLink_attitude_quaternion_message} <= set(gt._FAST_PACK)
    with monkeypatch.context() as mp:
        fast = _endpoint_run(mp, True, signing)
    with monkeypatch.context() as mp:
        slow = _endpoint_run(mp, False, signing)
    sent_fast, sp_fast, st_fast = fast
    sent_slow, sp_slow, st_slow = slow
    assert len(sent_fast) >= 400 and sent_fast == sent_slow
    assert len(sp_fast) > 150 and sp_fast == sp_slow
    assert st_fast == st_slow


# ---------------------------------------------------------------------------- log rows


class _NotOne(int):
    """1 for arithmetic, but not `== 1`: drives the plant's per-row accumulator path."""

    def __eq__(self, other):
        return False

    __hash__ = int.__hash__


def test_plant_log_row_per_step_equals_the_accumulated_row():
    import numpy as np

    from octo_sitl.actuators import RotorCommand
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.sim.plant_runner import ROW_FORMAT, PlantConfig, PlantRunner, _Row

    class Log(list):
        append = list.append

    runner = PlantRunner(load_airframe(), PlantConfig(write_log=False, noise=False))
    rng = np.random.default_rng(5)
    fast, slow = Log(), Log()
    row = _Row()
    for k in range(300):
        speeds = rng.uniform(0.0, 3000.0, 8)
        if k % 10 == 0:
            speeds[:] = 0.0
        runner.plant.step(speeds, 0.004)
        controls = tuple(rng.choice([0.0, -0.0, 1.0, rng.random()]) for _ in range(8))
        cmd = RotorCommand(speeds, controls, bool(k % 3), int(k % 4))
        tr = runner._truth()
        args = (tr, 0.004 * k, 2000 + 4000 * k, cmd, runner._c_a)
        runner._log_row(fast, row, 1, *args)
        runner._log_row(slow, row, _NotOne(1), *args)
    assert len(fast) == len(slow) == 300
    assert [ROW_FORMAT % r for r in fast] == [ROW_FORMAT % r for r in slow]
    for a, b in zip(fast, slow, strict=True):
        assert [type(x) for x in a] == [type(x) for x in b] or all(
            float(x) == float(y) or (x != x and y != y) for x, y in zip(a, b, strict=True))


def test_companion_row_equals_element_wise_float64():
    import numpy as np

    from octo_sitl.control import cascade as ctl
    from octo_sitl.sim import companion as comp
    from octo_sitl.sim import loop as L

    def reference(t, meas, ref, aux, gamma, w_cmd, gains, origin):
        row = np.full(len(L.COLUMNS), np.nan)
        row[L.L_T] = t
        for a in range(3):
            row[L.L_POS + a] = meas[a] - origin[a]
            row[L.L_VEL + a] = meas[3 + a]
            row[L.L_EULER + a] = meas[6 + a]
            row[L.L_RATES + a] = meas[9 + a]
            row[L.L_REF + a] = ref[a] - origin[a]
            row[L.L_VREF + a] = ref[4 + a]
        row[L.L_PSI_REF] = ref[3]
        row[L.L_PHI_REF] = aux[ctl.A_PHI_D]
        row[L.L_THETA_REF] = aux[ctl.A_THETA_D]
        row[L.L_GAMMA:L.L_GAMMA + 4] = gamma
        row[L.L_W:L.L_W + 8] = w_cmd
        row[L.L_DIST] = 0.0
        row[L.L_DIST_CMD] = aux[ctl.A_DIST_CMD]
        row[L.L_GAINS:L.L_GAINS + 18] = gains.reshape(-1)
        row[L.L_SAT] = aux[ctl.A_N_SAT]
        return row

    rng = np.random.default_rng(6)
    got, expect = [], []
    for i in range(2000):
        args = (rng.uniform(-30, 30), rng.normal(size=12) * 10.0 ** rng.integers(-8, 3),
                rng.normal(size=7), rng.normal(size=4), rng.normal(size=4),
                rng.normal(size=8) * 1e3, rng.normal(size=(6, 3)), rng.normal(size=3))
        if i % 7 == 0:
            args[7][:] = 0.0
        if i % 11 == 0:
            args[5][:] = math.nan
        got.append(comp._row(*args))
        expect.append(reference(*args))
    assert np.array_equal(np.array(got).view(np.int64), np.array(expect).view(np.int64))


def test_actuator_map_controls_equal_control():
    import dataclasses

    import numpy as np

    from octo_sitl.actuators import MAPS, ActuatorMap
    from octo_sitl.control.airframe_tables import load_airframe

    for kind in MAPS:
        _controls_equal(dataclasses.replace(ActuatorMap.from_airframe(load_airframe()),
                                            kind=kind), np.random.default_rng(7))


def _controls_equal(amap, rng):
    for _ in range(500):
        w = rng.uniform(-100.0, 3500.0, 8)
        assert amap.controls(w) == [amap.control(x) for x in w]


def test_percent_g_formatting_equals_format_spec():
    """estimate.csv rows: one '%.9g' format per row instead of f"{v:.9g}" per value."""
    rng = random.Random(8)
    values = [0.0, -0.0, math.nan, math.inf, -math.inf, 1, 0, 393216, 100925440, 2**40, -7,
              5e-324, 1.7976931348623157e308]
    values += [rng.uniform(-1e6, 1e6) * 10.0 ** rng.randint(-12, 12) for _ in range(3000)]
    for v in values:
        assert "%.9g" % v == f"{v:.9g}", v  # noqa: UP031 - the %-format is what is tested
