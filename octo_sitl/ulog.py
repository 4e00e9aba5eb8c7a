"""A ULog writer (PX4 dev guide, "ULog File Format", file version 1), buffered in numpy.

A topic is declared with PX4's format string ("uint64_t timestamp;float[4] q;..." with its
padding fields, as PX4's logger writes it in the 'F' message); its rows are appended as numpy
structured arrays (or one row at a time) and held in memory. `close()` writes the file at once:

    header (magic, version 1, start time in us)
    'B' flag bits (no compatible/incompatible flags, no appended data)
    'F' formats, 'I' info, 'M' multi info, 'P' initial parameters, 'Q' defaults
    'A' subscriptions, then the data section in timestamp order: 'D' data (without the
    trailing padding, as PX4's logger writes o_size_no_padding bytes), 'L' logged messages,
    'P' changed parameters and an 'S' sync message per second of log time.

Why not pyulog's writer: pyulog 1.3 has `ULog.write_ulog`, but it only writes a ULog object
back that pyulog read (there is no public way to build one), and it packs every field of every
sample with `struct.pack` (seconds per 10^5 samples); this writer packs whole arrays at once.
pyulog reads what it writes (the tests check every field).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
SYNC_PERIOD_US = 1_000_000
PENDING_ROWS = 4096  # rows of `Topic.add` buffered as tuples before they are packed

_TYPES: dict[str, str] = {
    "int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2",
    "int32_t": "<i4", "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8",
    "float": "<f4", "double": "<f8", "bool": "u1", "char": "S1",
}
_FIELD = re.compile(r"^(\w+)(?:\[(\d+)\])? (\w+)$")

# Log levels of 'L' messages: the ASCII digit of the syslog level (MAV_SEVERITY 0..7).
LEVEL_EMERG, LEVEL_ALERT, LEVEL_CRIT, LEVEL_ERR = 0, 1, 2, 3
LEVEL_WARNING, LEVEL_NOTICE, LEVEL_INFO, LEVEL_DEBUG = 4, 5, 6, 7


def parse_format(fmt: str) -> list[tuple[str, int, str]]:
    """'uint64_t timestamp;float[4] q;' -> [(type, array length or 0, name), ...]."""
    out = []
    for part in fmt.strip().strip(";").split(";"):
        m = _FIELD.match(part.strip())
        if m is None or m.group(1) not in _TYPES:
            raise ValueError(f"bad ULog field {part!r} (basic types only)")
        out.append((m.group(1), int(m.group(2) or 0), m.group(3)))
    return out


def format_dtype(fmt: str) -> np.dtype:
    """The packed little-endian numpy dtype of a topic's format (padding fields included)."""
    fields = []
    for typ, n, name in parse_format(fmt):
        base = _TYPES[typ]
        fields.append((name, base, (n,)) if n else (name, base))
    return np.dtype(fields)


def _no_padding_size(fmt: str) -> int:
    """Bytes of a data message's payload: the format without its trailing padding fields."""
    fields = parse_format(fmt)
    while fields and fields[-1][2].startswith("_padding"):
        fields.pop()
    return sum(np.dtype(_TYPES[t]).itemsize * max(n, 1) for t, n, _ in fields)


class Topic:
    """One logged topic instance: its format and its buffered rows."""

    def __init__(self, name: str, fmt: str, msg_id: int, multi_id: int = 0) -> None:
        self.name, self.fmt, self.msg_id, self.multi_id = name, fmt, msg_id, multi_id
        self.dtype = format_dtype(fmt)
        if self.dtype.names is None or self.dtype.names[0] != "timestamp":
            raise ValueError(f"topic {name}: the first field must be the timestamp")
        self.size = _no_padding_size(fmt)
        self._rows = np.zeros(64, self.dtype)
        self.n = 0
        self._pending: list[tuple] = []
        self._bound: list[tuple[str, int]] = []
        self._width = 0

    def empty(self, n: int) -> np.ndarray:
        """n zeroed rows of this topic's dtype, to fill and `append`."""
        return np.zeros(n, self.dtype)

    def append(self, rows: np.ndarray) -> None:
        """Buffer rows (a structured array of `dtype`, or one record)."""
        rows = np.atleast_1d(rows)
        if self._pending:
            self._materialise()
        need = self.n + len(rows)
        if need > len(self._rows):
            grown = np.zeros(max(need, 2 * len(self._rows)), self.dtype)
            grown[:self.n] = self._rows[:self.n]
            self._rows = grown
        self._rows[self.n:need] = rows
        self.n = need

    def bind(self, *fields: str) -> Topic:
        """The fields `add` fills, in order (an array field takes its length of values)."""
        self._bound = [(f, int(np.prod(self.dtype[f].shape))) for f in fields]
        self._width = sum(n for _, n in self._bound)
        return self

    def add(self, values: tuple) -> None:
        """Buffer one row: the bound fields' values, flat (cheap: a tuple per row; packed
        into the numpy rows every PENDING_ROWS rows, so a long log holds no Python tuples)."""
        pending = self._pending
        pending.append(values)
        if len(pending) >= PENDING_ROWS:
            self._materialise()

    def _materialise(self) -> None:
        if not self._pending:
            return
        cols = np.array(self._pending, np.float64).reshape(len(self._pending), self._width)
        self._pending = []
        rows = self.empty(len(cols))
        j = 0
        for name, n in self._bound:
            dst = rows[name]
            if dst.dtype.kind in "ui" and n == 1 and name.startswith("timestamp"):
                dst[:] = np.round(cols[:, j]).astype(dst.dtype)
            elif n == 1:
                dst[:] = cols[:, j]
            else:
                dst[:] = cols[:, j:j + n]
            j += n
        self.append(rows)

    @property
    def rows(self) -> np.ndarray:
        self._materialise()
        return self._rows[:self.n]


@dataclass
class ULogWriter:
    """Collects a ULog file's definitions and data; `close()` writes it to `path`."""

    path: Path
    start_us: int = 0  # us, the header's timestamp
    info: dict[str, object] = field(default_factory=dict)  # key -> str | int | float
    multi_info: dict[str, list[str]] = field(default_factory=dict)
    params: dict[str, int | float] = field(default_factory=dict)  # initial values
    default_params: dict[str, int | float] = field(default_factory=dict)  # system defaults
    topics: list[Topic] = field(default_factory=list)
    messages: list[tuple[int, int, str]] = field(default_factory=list)  # (us, level, text)
    changed_params: list[tuple[int, str, int | float]] = field(default_factory=list)
    _formats: dict[str, str] = field(default_factory=dict)

    def topic(self, name: str, fmt: str, multi_id: int = 0) -> Topic:
        """Declare a topic instance (its format once per name)."""
        if self._formats.get(name, fmt) != fmt:
            raise ValueError(f"topic {name} declared with two formats")
        t = Topic(name, fmt, len(self.topics), multi_id)  # (checks the format)
        self._formats[name] = fmt
        self.topics.append(t)
        return t

    def log(self, t_us: int, level: int, text: str) -> None:
        """A logged message ('L'), syslog level 0..7."""
        self.messages.append((int(t_us), max(0, min(7, int(level))), str(text)))

    def param_changed(self, t_us: int, name: str, value: int | float) -> None:
        self.changed_params.append((int(t_us), name, value))

    def close(self) -> int:
        """Write the file; returns its size in bytes."""
        data = self.to_bytes()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_bytes(data)
        tmp.replace(self.path)
        return len(data)

    # -- encoding

    def to_bytes(self) -> bytes:
        out = bytearray(MAGIC + bytes((VERSION,)) + struct.pack("<Q", self.start_us))
        out += _msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        for name, fmt in self._formats.items():
            out += _msg(b"F", f"{name}:{fmt.strip()}".encode())
        for k, v in self.info.items():
            out += _msg(b"I", _key_value(k, v))
        for k, values in self.multi_info.items():
            for i, v in enumerate(values):
                out += _msg(b"M", bytes((i > 0,)) + _key_value(k, v))
        for k, v in self.params.items():
            out += _msg(b"P", _param(k, v))
        for k, v in self.default_params.items():
            out += _msg(b"Q", bytes((1,)) + _param(k, v))  # bit 0: system default
        for t in self.topics:
            out += _msg(b"A", struct.pack("<BH", t.multi_id, t.msg_id) + t.name.encode())
        out += self._data_section()
        return bytes(out)

    def _data_section(self) -> bytes:
        """Every 'D', 'L', 'P' (changed) and 'S' message, in timestamp order (stable: by
        topic, then messages, at equal times). Each topic's records have one length, so they
        are cut from one buffer per topic and joined in time order."""
        recs: list[np.ndarray] = []  # (n, length) uint8 records of each topic
        stamps: list[np.ndarray] = []
        for t in self.topics:
            rows = t.rows
            if not len(rows):
                continue
            raw = rows.view(np.uint8).reshape(len(rows), rows.dtype.itemsize)[:, :t.size]
            rec = np.empty((len(rows), 5 + t.size), np.uint8)
            rec[:, :5] = np.frombuffer(struct.pack("<HcH", t.size + 2, b"D", t.msg_id),
                                       np.uint8)
            rec[:, 5:] = raw
            recs.append(rec)
            stamps.append(rows["timestamp"].astype(np.int64))
        extra = [(ts, _msg(b"L", struct.pack("<BQ", 0x30 + lv, ts) + txt.encode()))
                 for ts, lv, txt in self.messages]
        extra += [(ts, _msg(b"P", _param(k, v))) for ts, k, v in self.changed_params]
        t_end = max([int(s[-1]) for s in stamps] + [ts for ts, _ in extra] + [self.start_us])
        extra += [(ts, _msg(b"S", SYNC_MAGIC))
                  for ts in range(self.start_us, t_end + 1, SYNC_PERIOD_US)]
        if not recs and not extra:
            return b""
        stamp = np.concatenate(stamps + [np.array([ts for ts, _ in extra], np.int64)])
        order = np.argsort(stamp, kind="stable").tolist()
        items: list[bytes] = []  # every record as bytes (slices of one buffer per topic)
        for rec in recs:
            blob, n = rec.tobytes(), rec.shape[1]
            items += [blob[i:i + n] for i in range(0, len(blob), n)]
        items += [m for _, m in extra]
        return b"".join([items[i] for i in order])


def _msg(kind: bytes, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError("ULog message longer than 65535 bytes")
    return struct.pack("<Hc", len(payload), kind) + payload


def _key_value(key: str, value: object) -> bytes:
    """An info message's key ("type name") and value."""
    if isinstance(value, bool):
        raise TypeError(f"info {key}: bool values are not ULog info types")
    if isinstance(value, int):
        typed, raw = f"int32_t {key}", struct.pack("<i", value)
    elif isinstance(value, float):
        typed, raw = f"float {key}", struct.pack("<f", value)
    elif isinstance(value, tuple) and len(value) == 2:  # (ULog type, value)
        typ, v = value
        typed, raw = f"{typ} {key}", struct.pack("<" + np.dtype(_TYPES[typ]).char, v)
    else:
        raw = str(value).encode()
        typed = f"char[{len(raw)}] {key}"
    k = typed.encode()
    if len(k) > 255:
        raise ValueError(f"info key too long: {key}")
    return bytes((len(k),)) + k + raw


def _param(name: str, value: int | float) -> bytes:
    """A parameter ('P', 'Q'): int32_t for int, float otherwise."""
    if isinstance(value, bool | int | np.integer):
        return _key_value(name, int(value))
    return _key_value(name, float(value))
