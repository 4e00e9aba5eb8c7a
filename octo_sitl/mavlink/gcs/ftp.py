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

Files are added by other microservices (`files.add(path, producer)`, the producer called
when the file is opened). Paths are relative to the root; "/" and "" name the root, "."
and ".." components are refused (FileNotFound).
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
BURST_BYTES = 35_000  # PX4: a burst ends after ~35 kB (burst_complete), the client asks again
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
    """Read-only files by path; a file's bytes come from its producer when opened."""

    def __init__(self) -> None:
        self._files: dict[str, Callable[[], bytes]] = {}

    @staticmethod
    def normalise(path: str) -> str:
        """`path` relative to the root, without empty components; FtpError(FileNotFound)
        for "." or ".." components."""
        parts = [p for p in path.split("/") if p]
        if any(p in (".", "..") for p in parts):
            raise FtpError(ERR_NOT_FOUND)
        return "/".join(parts)

    def add(self, path: str, producer: Callable[[], bytes]) -> None:
        """Serve `producer()` as the file `path`."""
        self._files[self.normalise(path)] = producer

    def read(self, path: str) -> bytes:
        """The bytes of `path` (FtpError FileNotFound when there is no such file)."""
        producer = self._files.get(self.normalise(path))
        if producer is None:
            raise FtpError(ERR_NOT_FOUND)
        return bytes(producer())

    def listing(self, path: str) -> list[tuple[str, str, int]]:
        """(kind "F"/"D", name, size) of a directory's entries, sorted (FileNotFound when it
        is no directory)."""
        base = self.normalise(path)
        prefix = base + "/" if base else ""
        dirs: set[str] = set()
        files: list[tuple[str, str, int]] = []
        for p, producer in self._files.items():
            if not p.startswith(prefix):
                continue
            rest = p[len(prefix):].split("/")
            if len(rest) > 1:
                dirs.add(rest[0])
            else:
                files.append(("F", rest[0], len(producer())))
        if not dirs and not files and base:
            raise FtpError(ERR_NOT_FOUND)
        return sorted([("D", d, 0) for d in dirs] + files, key=lambda e: (e[0], e[1]))


@dataclass
class _Session:
    data: bytes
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
        # sender -> (last request, its reply)
        self._last: dict[tuple[Link, int, int], tuple[bytes, bytes]] = {}
        ep.on(mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL, self._on_ftp)
        ep.ticks.append(self.tick)

    def tick(self) -> None:
        """Send the chunks of the burst reads in progress."""
        for sid, s in list(self.sessions.items()):
            if s.burst is not None:
                self._burst(sid, s)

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
            self._last[sender] = (raw, reply)
            self._send(lk, sender[1:], reply)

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
            self.sessions[sid] = _Session(content)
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
            crc = zlib.crc32(self.files.read(_cstr(data))) & 0xFFFFFFFF
            return self._ack(seq, session, opcode, 0, struct.pack("<I", crc))
        if opcode in _WRITES:
            raise FtpError(ERR_ERRNO, errno.EROFS)
        raise FtpError(ERR_UNKNOWN)

    def _session(self, session: int) -> _Session:
        s = self.sessions.get(session)
        if s is None:
            raise FtpError(ERR_SESSION)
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
        lk.emit(mavlink.MAVLink_file_transfer_protocol_message(
            0, target[0], target[1], list(payload.ljust(251, b"\0"))))


def _cstr(data: bytes) -> str:
    """A path from a request's data (up to the first NUL)."""
    return data.split(b"\0", 1)[0].decode("ascii", "replace")
