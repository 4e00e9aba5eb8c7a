"""One UDP MAVLink link of the endpoints: socket, peers, MAVLink 2 signing, the datagram
parser and the outgoing batch. No microservice logic here.

Each link also sends to every address a valid packet came from (a few peers at most; silent
peers expire). All messages of one `service()` go out in one datagram per peer (MAVLink allows
several messages per UDP datagram; PX4, MAVSDK, QGC and pymavlink parse them).

Robustness: every datagram is parsed on its own (a torn or forged frame cannot swallow the
next datagram); bad CRCs, garbage and unknown ids are counted and dropped; at most a budget of
messages per call is decoded (the rest of an oversized datagram is dropped, counted) and the
kernel's own drops on a full socket buffer are read through SO_MEMINFO (`kernel_drops`, Linux).
The parsing cost per byte is bounded: a candidate frame whose length cannot be its message's
(longer than the message's payload) is skipped without a CRC, garbage between frames is skipped
by bytes.find, and after MAX_BAD_STARTS failed candidates the rest of the datagram is dropped
(`truncated`), so no datagram costs more than ~MAX_BAD_STARTS CRCs of 263 bytes (a 65 kB
datagram of 0xFE, every byte a candidate v1 frame, took ~0.1 s before this bound). Each call
also reads at most `max_bytes` (the rest waits in the socket buffer, then the kernel drops it).

Signing (`key`, 32 bytes): outgoing messages are signed (link id 0 GCS, 1 API; timestamps
from the wall clock, 10 us since 2015-01-01); incoming messages must carry a valid signature
with a timestamp newer than the last one of their (link id, system, component) stream (a new
stream may be at most 60 s behind our wall clock) and at most 60 s (SIGNING_AHEAD) ahead of
our wall clock: a frame stamped further ahead is rejected, so that one frame from a client
with a wrong clock (a year ahead, say) cannot move the link's timestamp and lock every client
with a correct clock out (the signing spec leaves the window to the implementation).
Nothing unsigned is accepted except RADIO_STATUS (the signing spec's allowance for a local
radio). Rejected messages are counted and never
answered, and their sender is not added as a peer.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import operator
import socket
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, fields

from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.simulator_link import FastPacker, FastUnpacker

try:  # pymavlink's own CRC uses fastcrc when installed; call it directly (no object per CRC)
    from fastcrc import crc16 as _fastcrc16

    def _crc(buf: bytes, extra: bytes) -> int:
        return _fastcrc16.mcrf4xx(extra, _fastcrc16.mcrf4xx(buf, 0xFFFF))
except ImportError:  # pragma: no cover - fastcrc ships with the project's pymavlink
    def _crc(buf: bytes, extra: bytes) -> int:
        c = mavlink.x25crc(buf)
        c.accumulate(extra)
        return c.crc

MAX_PEERS = 4
PEER_TIMEOUT_S = 30.0
FLUSH_AT = 1400  # bytes: send the batch before it grows past one Ethernet frame
ALLOWED_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
_SO_MEMINFO = getattr(socket, "SO_MEMINFO", 55)
_SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z
_STALE_STREAM = 6_000_000  # 60 s in 10 us units
SIGNING_AHEAD = 6_000_000  # 60 s in 10 us units: the most a signed frame may be ahead of us
_MAX_SIGNING_STREAMS = 64
_CRC_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in mavlink.mavlink_map.items()}
# the longest payload of each message (all fields with extensions): a frame claiming more is
# no frame of that message, skipped without a CRC (ids added by extra_crc: 255)
_MAX_LEN = {mid: cls.unpacker.size for mid, cls in mavlink.mavlink_map.items()}
MAX_BAD_STARTS = 16  # failed frame candidates per datagram before its rest is dropped
# Read whatever the wall clock says, per link and call: the first MIN_DATAGRAMS datagrams, the
# first message of each datagram read and MIN_MESSAGES messages (normal traffic, so that a
# deterministic run stays deterministic on a loaded machine); beyond them the call's input
# deadline stops reading datagrams (they wait in the socket) and cuts a datagram of many
# messages (the rest counted as dropped).
MIN_DATAGRAMS = 8
MIN_MESSAGES = 16
# simulator_link's fast codec (byte-identical to pymavlink's pack and equal to its decode;
# mavlink_tests/test_fast_mavlink.py) for the messages of every step: the streams (classes
# without array fields, so that every error is pymavlink's, plus ATTITUDE_QUATERNION, 100 Hz
# on the API link, whose only array is the constant repr_offset_q the telemetry builder
# fills) and the offboard setpoints.
_FAST_PACK = {cls: (FastPacker(cls), operator.attrgetter(*cls.fieldnames)) for cls in (
    mavlink.MAVLink_attitude_message, mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_global_position_int_message, mavlink.MAVLink_sys_status_message,
    mavlink.MAVLink_extended_sys_state_message, mavlink.MAVLink_heartbeat_message,
    mavlink.MAVLink_vfr_hud_message, mavlink.MAVLink_gps_raw_int_message,
    mavlink.MAVLink_mission_current_message, mavlink.MAVLink_command_ack_message)
    if not any(cls.array_lengths)}
_FAST_PACK[mavlink.MAVLink_attitude_quaternion_message] = (
    FastPacker(mavlink.MAVLink_attitude_quaternion_message),
    operator.attrgetter(*mavlink.MAVLink_attitude_quaternion_message.fieldnames))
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


def extra_crc(msgid: int, crc_extra: int) -> None:
    """Let the parser accept a message id pymavlink's common dialect lacks (its CRC extra)."""
    _CRC_EXTRA.setdefault(msgid, bytes((crc_extra,)))
    _MAX_LEN.setdefault(msgid, 255)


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
    truncated: int = 0  # datagrams whose rest was dropped after MAX_BAD_STARTS bad candidates
    deferred: int = 0  # service() calls that left datagrams in the socket (datagram/byte budget)
    kernel_drops: int = 0  # datagrams the kernel dropped on a full receive buffer
    commands: int = 0  # COMMAND_LONG / COMMAND_INT answered

    def add(self, other: EndpointStats) -> EndpointStats:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
        return self


# (link, message, sender address, trusted: may become a peer)
Deliver = Callable[["Link", mavlink.MAVLink_message, tuple[str, int], bool], None]


class Link:
    """A UDP socket, its peers, encoder, signing state, outgoing batch and counters."""

    def __init__(self, name: str, link_id: int, bind: tuple[str, int],
                 remote: tuple[str, int], sysid: int, compid: int,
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
        self.key = key
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = _signing_now()
        self.sign_streams: dict[tuple[int, int, int], int] = {}
        self.sign_clock = self.mav.signing.timestamp
        self.out = bytearray()
        self.budget = 0
        self.deadline = math.inf  # monotonic s: no further input work after it (a flood)
        self.handled = 0  # messages accepted in this receive() call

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

    def tick_signing(self) -> None:
        """Move the outgoing signing clock to the wall clock (called once per service)."""
        clock = _signing_now()
        if self.mav.signing.timestamp < clock:
            self.mav.signing.timestamp = clock
        self.sign_clock = clock  # the wall clock: what incoming timestamps are judged by

    def close(self) -> None:
        self.sock.close()

    # -- receiving

    def receive(self, view: memoryview, max_datagrams: int, max_messages: int,
                deliver: Deliver, max_bytes: int = 1 << 18,
                deadline: float = math.inf) -> None:
        """Read up to `max_datagrams` datagrams (at most `max_messages` messages, `max_bytes`
        bytes, until the monotonic `deadline`) and hand each accepted message to `deliver`;
        what is left waits in the socket for the next call (`deferred` counts such calls)."""
        st = self.stats
        recv = self.sock.recvfrom_into
        self.budget = max_messages
        self.deadline = deadline
        self.handled = 0
        left = max_bytes
        clock = time.monotonic
        for k in range(max_datagrams):
            try:
                n, addr = recv(view)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors reported on the socket: nothing to read
                st.tx_errors += 1
                continue
            st.rx_datagrams += 1
            st.rx_bytes += n
            self.datagram(bytes(view[:n]), addr, deliver)
            left -= n
            if self.budget <= 0 or left <= 0 or (k + 1 >= MIN_DATAGRAMS and clock() > deadline):
                break  # the rest waits in the socket for the next call
        st.deferred += 1
        self.read_drops()  # a full batch: maybe a flood, see what the kernel dropped

    def datagram(self, data: bytes, addr: tuple[str, int], deliver: Deliver) -> None:
        """Parse one datagram: every frame CRC- (and signature-) checked on its own."""
        st = self.stats
        n = len(data)
        i = 0
        key = self.key
        bad = 0  # failed frame candidates (each costs at most one CRC)
        first = self.handled  # a datagram's first message is never cut by the deadline
        while i < n:
            if bad >= MAX_BAD_STARTS:
                st.truncated += 1
                return
            b = data[i]
            if b == 0xFD:
                if n - i < 12:
                    st.bad_frames += 1
                    return
                plen = data[i + 1]
                incompat = data[i + 2]
                if incompat & 0xFE:
                    st.bad_frames += 1
                    bad += 1
                    i = _resync(data, i + 1)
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
                i = _resync(data, i + 1)
                continue
            if i + total > n:
                st.bad_frames += 1
                bad += 1
                i = _resync(data, i + 1)
                continue
            extra = _CRC_EXTRA.get(msgid)
            if extra is None:
                st.unknown += 1
                i += total
                self.budget -= 1  # skipped cheaply, but still work: within the budget
                if self.budget <= 0:
                    st.dropped += _count_frames(data, i)
                    return
                continue
            if plen > _MAX_LEN[msgid]:  # no frame of this message: no CRC needed to know
                st.bad_frames += 1
                bad += 1
                i = _resync(data, i + 1)
                continue
            end = i + hdr + plen
            if _crc(data[i + 1:end], extra) != data[end] | (data[end + 1] << 8):
                st.bad_crc += 1
                bad += 1
                i = _resync(data, i + 1)
                continue
            if self.budget <= 0 or (first < self.handled and self.handled >= MIN_MESSAGES
                                    and time.monotonic() > self.deadline):
                st.dropped += _count_frames(data, i)
                return
            frame = data[i:i + total]
            i += total
            self.budget -= 1
            self.handled += 1
            trusted = True
            if key is not None:
                if not signed:
                    if msgid not in ALLOWED_UNSIGNED:
                        st.unsigned_rejected += 1
                        continue
                    trusted = False  # allowed, but its sender does not become a peer
                elif not self._check_signature(frame, hdr):
                    st.bad_signature += 1
                    continue
            fast = _FAST_DECODE.get(msgid) if b == 0xFD else None
            try:
                m = (fast.message(frame) if fast is not None
                     else self.decoder.decode(bytearray(frame)))
            except Exception:  # noqa: BLE001 - a malformed payload must not stop the sim
                st.bad_frames += 1
                continue
            st.rx_messages += 1
            deliver(self, m, addr, trusted)

    def _check_signature(self, frame: bytes, hdr: int) -> bool:
        """MAVLink 2 signature and replay check; the stream's timestamp advances only for a
        valid signature (a forged packet cannot lock the stream out)."""
        key = self.key
        assert key is not None
        sig = frame[-6:]
        expect = hashlib.sha256(key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(sig, expect):
            return False
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        if ts > self.sign_clock + SIGNING_AHEAD:
            return False  # from the future: it must not move any clock
        stream = (link_id, frame[hdr - 5], frame[hdr - 4])  # (link id, sysid, compid)
        streams = self.sign_streams
        last = streams.get(stream)
        if last is not None:
            if ts <= last:
                return False
        elif ts + _STALE_STREAM < self.sign_clock:
            return False
        elif len(streams) >= _MAX_SIGNING_STREAMS:
            oldest = min(streams, key=streams.__getitem__)
            del streams[oldest]
        streams[stream] = ts
        if ts > self.mav.signing.timestamp:
            self.mav.signing.timestamp = ts
        return True

    # -- sending

    def emit(self, msg: mavlink.MAVLink_message) -> None:
        """Append one message to the batch."""
        mav = self.mav
        fast = _FAST_PACK.get(type(msg))
        try:
            if fast is not None:
                buf = fast[0].pack(mav, fast[1](msg))  # seq += 1 there
            else:
                buf = msg.pack(mav)
                mav.seq = (mav.seq + 1) & 0xFF
        except (struct.error, OverflowError, TypeError, ValueError):
            self.stats.tx_errors += 1
            return
        self.append(buf)

    def emit_raw(self, msg: mavlink.MAVLink_message, crc_extra: int, payload: bytes) -> None:
        """Append a message packed from a payload we built (exact bytes, e.g. INT32 params,
        or messages pymavlink's common dialect lacks)."""
        mav = self.mav
        buf = msg._pack(mav, crc_extra, payload)
        mav.seq = (mav.seq + 1) & 0xFF
        self.append(buf)

    def append(self, buf: bytes) -> None:
        self.stats.tx_messages += 1
        out = self.out
        if out and len(out) + len(buf) > FLUSH_AT:
            self.flush()
        out += buf

    def flush(self) -> None:
        """Send the batch to the remote address and every peer."""
        data = bytes(self.out)
        self.out.clear()
        st = self.stats
        for addr in self.targets:
            try:
                self.sock.sendto(data, addr)
                st.tx_datagrams += 1
                st.tx_bytes += len(data)
            except OSError:  # no route, buffer full, peer gone: UDP is best effort
                st.tx_errors += 1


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
            i = _resync(data, i + 1)
            continue
        k += 1
    return k


def _resync(data: bytes, start: int) -> int:
    """Index of the next MAVLink start byte at or after `start` (len(data) if none)."""
    a = data.find(b"\xfd", start)
    b = data.find(b"\xfe", start)
    if a < 0:
        return b if b >= 0 else len(data)
    return a if b < 0 or a < b else b
