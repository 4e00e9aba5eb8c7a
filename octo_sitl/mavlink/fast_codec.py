"""The lockstep messages' fast MAVLink v2 codec (SPEC §7): `FastPacker` packs a message's
field values with pymavlink's own generated struct, crc_extra and wire order (the same bytes
as pymavlink, proven by mavlink_tests/test_plant_link.py) without its pure-Python CRC loop;
`FastUnpacker` / `FastDecoder` read them back. Protocol only."""

from __future__ import annotations

import binascii
import hashlib
import os
import struct
from collections import namedtuple

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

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
