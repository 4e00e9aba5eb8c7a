"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) over a small read-only in-memory file system, as
PX4's src/modules/mavlink/mavlink_ftp.cpp answers it: ListDirectory, OpenFileRO, ReadFile,
BurstReadFile, CalcFileCRC32, TerminateSession, ResetSessions; NAK FileNotFound (10) for a
path that does not exist (PX4 maps ENOENT to it), EOF (6) past the end, InvalidSession (4),
NoSessionsAvailable (5), UnknownCommand (7), InvalidDataSize (3); writes are refused with
FailErrno EROFS (our file system is read-only, as PX4's ROMFS /etc is).

A request that repeats the last one of its sender byte for byte (a retry after a lost
answer) gets the same reply again (PX4 keeps its last small reply for this). What MAVProxy
asks for on connect (ArduPilot's `@PARAM/param.pck`) does not exist here, as on PX4: it gets
FileNotFound at once and falls back to the parameter protocol.

Files are added by other microservices (`files.add(path, producer, version)`): with a
`version` (a cheap callable) the file is built once per version and cached with its size and
CRC-32 (ListDirectory, OpenFileRO and CalcFileCRC32 then cost no rebuild; a flood of them
cannot stall the simulation), without one the producer is called when the file is used.
Paths are relative to the root; "/" and "" name the root, "." and ".." components are refused
(FileNotFound).

Idle sessions close as PX4's do: PX4 v1.15 `MavlinkFTP::send()` closes its session after 10 s
without FTP activity ("Session was closed without activity"; its hrt clock is sim time in
SITL). Ours close each session SESSION_TIMEOUT_US of sim time after its own last request
(or burst chunk), with PX4's text as STATUSTEXT, so four sessions left open block a later
client for 10 s at most. The last reply kept per sender for retries is dropped after the same
idle time, and at most MAX_SENDERS senders are remembered (the oldest is forgotten first).
"""

from __future__ import annotations

import errno
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link

# opcodes (MAVLink FTP spec; PX4 mavlink_ftp.h)
OP_NONE, OP_TERMINATE, OP_RESET, OP_LIST, OP_OPEN_RO, OP_READ = 0, 1, 2, 3, 4, 5
OP_CREATE, OP_WRITE, OP_REMOVE, OP_MKDIR, OP_RMDIR, OP_OPEN_WO = 6, 7, 8, 9, 10, 11
OP_TRUNCATE, OP_RENAME, OP_CRC32, OP_BURST = 12, 13, 14, 15
RSP_ACK, RSP_NAK = 128, 129
# NAK error codes
ERR_FAIL, ERR_ERRNO, ERR_SIZE, ERR_SESSION, ERR_NO_SESSIONS = 1, 2, 3, 4, 5
ERR_EOF, ERR_UNKNOWN, ERR_EXISTS, ERR_PROTECTED, ERR_NOT_FOUND = 6, 7, 8, 9, 10

MAX_DATA = 239  # payload bytes after the 12-byte header
MAX_SESSIONS = 4
SESSION_TIMEOUT_US = 10_000_000  # PX4 v1.15 mavlink_ftp.cpp send(): 10_s without activity
MAX_SENDERS = 16  # last replies kept for retries (one per sender)
BURST_BYTES = 35_000  # PX4: a burst ends after ~35 kB (burst_complete), the client asks again
_FTP_CRC = mavlink.MAVLink_file_transfer_protocol_message.crc_extra
_HEADER = struct.Struct("<HBBBBBxI")  # seq, session, opcode, size, req_opcode, burst, offset
_WRITES = frozenset({OP_CREATE, OP_WRITE, OP_REMOVE, OP_MKDIR, OP_RMDIR, OP_OPEN_WO,
                     OP_TRUNCATE, OP_RENAME})


class FtpError(Exception):
    """A request that gets a NAK: `code` (and for ERR_ERRNO the errno)."""

    def __init__(self, code: int, err: int = 0) -> None:
        super().__init__(code)
        self.code = code
        self.err = err


class FileStore:
    """Read-only files by path; a file's bytes come from its producer (cached per version when
    the file has a version callable)."""

    def __init__(self) -> None:
        self._files: dict[str, tuple[Callable[[], bytes], Callable[[], object] | None]] = {}
        self._cache: dict[str, tuple[object, bytes, int]] = {}  # path -> (version, data, crc)
        self.builds = 0  # producer calls (a flood of requests must not raise this)

    @staticmethod
    def normalise(path: str) -> str:
        """`path` relative to the root, without empty components; FtpError(FileNotFound)
        for "." or ".." components."""
        parts = [p for p in path.split("/") if p]
        if any(p in (".", "..") for p in parts):
            raise FtpError(ERR_NOT_FOUND)
        return "/".join(parts)

    def add(self, path: str, producer: Callable[[], bytes],
            version: Callable[[], object] | None = None) -> None:
        """Serve `producer()` as the file `path` (built once per `version()` when given)."""
        key = self.normalise(path)
        self._files[key] = (producer, version)
        self._cache.pop(key, None)

    def _entry(self, key: str) -> tuple[bytes, int | None]:
        """(bytes, CRC-32 or None when not computed) of the file at normalised `key`."""
        found = self._files.get(key)
        if found is None:
            raise FtpError(ERR_NOT_FOUND)
        producer, version = found
        if version is None:
            self.builds += 1
            return bytes(producer()), None
        v = version()
        cached = self._cache.get(key)
        if cached is None or cached[0] != v:
            self.builds += 1
            data = bytes(producer())
            cached = self._cache[key] = (v, data, zlib.crc32(data) & 0xFFFFFFFF)
        return cached[1], cached[2]

    def read(self, path: str) -> bytes:
        """The bytes of `path` (FtpError FileNotFound when there is no such file)."""
        return self._entry(self.normalise(path))[0]

    def crc32(self, path: str) -> int:
        """CRC-32 (zlib, as PX4's crc32part) of `path` (cached with the file)."""
        data, crc = self._entry(self.normalise(path))
        return zlib.crc32(data) & 0xFFFFFFFF if crc is None else crc

    def listing(self, path: str) -> list[tuple[str, str, int]]:
        """(kind "F"/"D", name, size) of a directory's entries, sorted (FileNotFound when it
        is no directory)."""
        base = self.normalise(path)
        prefix = base + "/" if base else ""
        dirs: set[str] = set()
        files: list[tuple[str, str, int]] = []
        for p in self._files:
            if not p.startswith(prefix):
                continue
            rest = p[len(prefix):].split("/")
            if len(rest) > 1:
                dirs.add(rest[0])
            else:
                files.append(("F", rest[0], len(self._entry(p)[0])))
        if not dirs and not files and base:
            raise FtpError(ERR_NOT_FOUND)
        return sorted([("D", d, 0) for d in dirs] + files, key=lambda e: (e[0], e[1]))


@dataclass
class _Session:
    data: bytes
    last_used: int  # sim time of its last request or burst chunk, us
    burst: _Burst | None = None


@dataclass
class _Burst:
    link: Link
    target: tuple[int, int]
    offset: int
    seq: int
    sent: int = 0


class Ftp:
    """FILE_TRANSFER_PROTOCOL requests on either link."""

    def __init__(self, ep: Dispatch) -> None:
        self.ep = ep
        self.files = FileStore()
        self.sessions: dict[int, _Session] = {}
        # sender -> (last request, its reply, sim time us), oldest first
        self._last: dict[tuple[Link, int, int], tuple[bytes, bytes, int]] = {}
        self.expired = 0  # sessions closed for inactivity
        self._m_ftp = mavlink.MAVLink_message(mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
                                              "FILE_TRANSFER_PROTOCOL")
        self._next_expiry = 0  # sim time of the next idle check, us
        ep.on(mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL, self._on_ftp)
        ep.ticks.append(self.tick)

    def tick(self) -> None:
        """Send the chunks of the burst reads in progress; close idle sessions."""
        now = self.ep.now
        for sid, s in list(self.sessions.items()):
            if s.burst is not None:
                s.last_used = now
                self._burst(sid, s)
        if now >= self._next_expiry or now < self._next_expiry - 1_000_000:
            self._next_expiry = now + 100_000  # every 0.1 s of sim time
            self._expire(now)

    def _expire(self, now: int) -> None:
        """Close the sessions and forget the senders idle for SESSION_TIMEOUT_US."""
        for sid, s in list(self.sessions.items()):
            if not 0 <= now - s.last_used <= SESSION_TIMEOUT_US:
                del self.sessions[sid]
                self.expired += 1
                self.ep.statustext(mavlink.MAV_SEVERITY_WARNING,
                                   "Session was closed without activity")
        for sender, last in list(self._last.items()):
            if not 0 <= now - last[2] <= SESSION_TIMEOUT_US:
                del self._last[sender]

    # -- the protocol

    def _on_ftp(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if m.target_system not in (0, ep.system_id) or m.target_component not in (
                0, ep.component_id):
            lk.stats.wrong_target += 1
            return
        raw = bytes(m.payload).ljust(251, b"\0")
        seq, session, opcode, size, _req, _burst, offset = _HEADER.unpack_from(raw)
        sender = (lk, m.get_srcSystem(), m.get_srcComponent())
        last = self._last.get(sender)
        if last is not None and last[0] == raw and opcode != OP_BURST:
            self._send(lk, sender[1:], last[1])  # a repeated request: the same answer
            return
        if size > MAX_DATA:
            reply = self._nak(seq, session, opcode, ERR_SIZE)
        else:
            data = raw[12:12 + size]
            try:
                reply = self._handle(lk, sender[1:], seq, session, opcode, offset, data)
            except FtpError as e:
                reply = self._nak(seq, session, opcode, e.code, e.err, offset)
        if reply is not None:
            self._remember(sender, raw, reply)
            self._send(lk, sender[1:], reply)

    def _remember(self, sender: tuple[Link, int, int], raw: bytes, reply: bytes) -> None:
        """Keep the sender's last reply (for a retry), MAX_SENDERS senders at most."""
        last = self._last
        last.pop(sender, None)
        if len(last) >= MAX_SENDERS:
            del last[next(iter(last))]  # the least recently heard sender
        last[sender] = (raw, reply, self.ep.now)

    def _handle(self, lk: Link, target: tuple[int, int], seq: int, session: int, opcode: int,
                offset: int, data: bytes) -> bytes | None:
        if opcode == OP_NONE:
            return self._ack(seq, session, opcode, offset, b"")
        if opcode == OP_LIST:
            return self._ack(seq, session, opcode, offset, self._list(_cstr(data), offset))
        if opcode == OP_OPEN_RO:
            if len(self.sessions) >= MAX_SESSIONS:
                raise FtpError(ERR_NO_SESSIONS)
            content = self.files.read(_cstr(data))
            sid = next(k for k in range(256) if k not in self.sessions)
            self.sessions[sid] = _Session(content, self.ep.now)
            return self._ack(seq, sid, opcode, 0, struct.pack("<I", len(content)))
        if opcode == OP_READ:
            s = self._session(session)
            if offset >= len(s.data):
                raise FtpError(ERR_EOF)
            return self._ack(seq, session, opcode, offset, s.data[offset:offset + MAX_DATA])
        if opcode == OP_BURST:
            s = self._session(session)
            s.burst = _Burst(lk, target, offset, seq + 1)
            self._burst(session, s)
            return None  # the chunks are the answer
        if opcode == OP_TERMINATE:
            self._session(session)
            del self.sessions[session]
            return self._ack(seq, session, opcode, 0, b"")
        if opcode == OP_RESET:
            self.sessions.clear()
            return self._ack(seq, session, opcode, 0, b"")
        if opcode == OP_CRC32:
            crc = self.files.crc32(_cstr(data))
            return self._ack(seq, session, opcode, 0, struct.pack("<I", crc))
        if opcode in _WRITES:
            raise FtpError(ERR_ERRNO, errno.EROFS)
        raise FtpError(ERR_UNKNOWN)

    def _session(self, session: int) -> _Session:
        s = self.sessions.get(session)
        if s is None:
            raise FtpError(ERR_SESSION)
        s.last_used = self.ep.now
        return s

    def _list(self, path: str, offset: int) -> bytes:
        """Entries from index `offset` as PX4 lists them: "F<name>\\t<size>\\0", "D<name>\\0",
        as many as fit; EOF when `offset` is past the last entry."""
        entries = self.files.listing(path)
        if offset > 0 and offset >= len(entries):
            raise FtpError(ERR_EOF)
        out = bytearray()
        for kind, name, size in entries[offset:]:
            text = f"{name}\t{size}" if kind == "F" else name
            item = kind.encode() + text.encode("ascii", "replace") + b"\0"
            if len(out) + len(item) > MAX_DATA:
                break
            out += item
        return bytes(out)

    def _burst(self, sid: int, s: _Session) -> None:
        """The next chunks of a burst read: up to BURST_BYTES per burst (the last chunk then
        says burst_complete), NAK EOF after the end of the file (PX4 `MavlinkFTP::send`)."""
        b = s.burst
        assert b is not None
        for _ in range(16):  # per service(): 16 chunks, ~4 kB on the link
            if b.offset >= len(s.data):
                self._send(b.link, b.target, self._nak(b.seq - 1, sid, OP_BURST, ERR_EOF,
                                                          offset=b.offset))
                s.burst = None
                return
            chunk = s.data[b.offset:b.offset + MAX_DATA]
            b.sent += len(chunk)
            done = b.sent >= BURST_BYTES
            self._send(b.link, b.target, self._reply(b.seq, sid, RSP_ACK, OP_BURST, b.offset,
                                                     chunk, burst_complete=done))
            b.seq = (b.seq + 1) & 0xFFFF
            b.offset += len(chunk)
            if done:
                s.burst = None
                return

    # -- replies

    @staticmethod
    def _reply(seq: int, session: int, opcode: int, req: int, offset: int, data: bytes,
               burst_complete: bool = False) -> bytes:
        return _HEADER.pack(seq & 0xFFFF, session & 0xFF, opcode, len(data), req,
                            int(burst_complete), offset & 0xFFFFFFFF) + data

    def _ack(self, seq: int, session: int, req: int, offset: int, data: bytes) -> bytes:
        return self._reply(seq + 1, session, RSP_ACK, req, offset, data)

    def _nak(self, seq: int, session: int, req: int, code: int, err: int = 0,
             offset: int = 0) -> bytes:
        data = bytes((code, err)) if code == ERR_ERRNO else bytes((code,))
        return self._reply(seq + 1, session, RSP_NAK, req, offset, data)

    def _send(self, lk: Link, target: tuple[int, int], payload: bytes) -> None:
        """One FILE_TRANSFER_PROTOCOL, packed from its bytes (target_network 0, system,
        component, payload[251]; pymavlink's pack of the 251-element list costs ~5x more)."""
        lk.emit_raw(self._m_ftp, _FTP_CRC,
                    bytes((0, target[0] & 0xFF, target[1] & 0xFF)) + payload.ljust(251, b"\0"))


def _cstr(data: bytes) -> str:
    """A path from a request's data (up to the first NUL)."""
    return data.split(b"\0", 1)[0].decode("ascii", "replace")
