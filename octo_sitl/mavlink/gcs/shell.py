"""The MAVLink shell: SERIAL_CONTROL to device SHELL (10), answered as PX4's NSH answers it.

PX4 v1.15: src/modules/mavlink/mavlink_shell.cpp runs a shell on the link's SERIAL_CONTROL
messages of device SERIAL_CONTROL_DEV_SHELL; each reply is a SERIAL_CONTROL with flags REPLY
(1) and at most 70 bytes of output. Measured on PX4 v1.15.4 SITL: the shell echoes the line,
prints the command's output, then the prompt "pxh> "; an unknown command prints
"Invalid command: NAME" and "type 'help' for a list of commands". Clients (MAVSDK's `shell`,
QGC's MAVLink console, MAVProxy) poll with empty messages; only input with a newline runs.

Ours knows `ver` (as PX4 v1.15.4 SITL's `ver all`, HW arch OCTO_SITL), `help`, `param show
[NAME or PATTERN]` and `commander status` (mode, armed, landed); parameters are set with the
parameter protocol. Input is bounded (a line over 256 bytes is refused,
output per client is bounded), so a flood cannot grow memory.
"""

from __future__ import annotations

import fnmatch

from octo_sitl import __version__
from octo_sitl.autopilot.interface import PARAM_INT32, Param
from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import PX4_VERSION, mavlink
from octo_sitl.mavlink.gcs.transport import Link

DEV_SHELL = 10  # SERIAL_CONTROL_DEV_SHELL
FLAG_REPLY = 1  # SERIAL_CONTROL_FLAG_REPLY
CHUNK = 70  # SERIAL_CONTROL data bytes
PROMPT = "pxh> "
MAX_LINE = 256  # bytes of pending input per client
MAX_PENDING = 16384  # bytes of unsent output per client
MAX_CLIENTS = 16  # clients with shell state; the oldest is forgotten beyond


class _Session:
    """One client's shell: its pending input line and unsent output."""

    def __init__(self) -> None:
        self.line = b""
        self.out = b""
        self.discarding = False  # a line grew past MAX_LINE: drop input up to its newline


class Shell:
    """Registers SERIAL_CONTROL; replies go to the client that asked, on its link."""

    def __init__(self, ep: Dispatch) -> None:
        self.ep = ep
        self._sessions: dict[tuple, _Session] = {}
        ep.on(mavlink.MAVLINK_MSG_ID_SERIAL_CONTROL, self._on_serial_control)

    def _session(self, key: tuple) -> _Session:
        s = self._sessions.get(key)
        if s is None:
            if len(self._sessions) >= MAX_CLIENTS:
                self._sessions.pop(next(iter(self._sessions)))
            s = self._sessions[key] = _Session()
        return s

    def _on_serial_control(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if m.device != DEV_SHELL or m.flags & FLAG_REPLY or \
                getattr(m, "target_system", 0) not in (0, self.ep.system_id):
            return
        s = self._session((lk.name, m.get_srcSystem(), m.get_srcComponent()))
        count = max(0, min(int(m.count), CHUNK))
        s.line += bytes(m.data[:count])
        if s.discarding:
            if b"\n" not in s.line:
                s.line = b""
                return
            s.line, s.discarding = s.line.split(b"\n", 1)[1], False
        while b"\n" in s.line:
            raw, s.line = s.line.split(b"\n", 1)
            text = raw.decode(errors="replace").strip("\r")
            s.out += (text + "\n" + self.run(text) + PROMPT).encode()
        if len(s.line) > MAX_LINE:
            s.line, s.discarding = b"", True
            s.out += f"\nline too long (over {MAX_LINE} bytes): ignored\n{PROMPT}".encode()
        s.out = s.out[-MAX_PENDING:]
        # as PX4: output goes back as it is there, a reply per 70 bytes
        while s.out:
            chunk, s.out = s.out[:CHUNK], s.out[CHUNK:]
            lk.emit(mavlink.MAVLink_serial_control_message(
                DEV_SHELL, FLAG_REPLY, 0, 0, len(chunk), list(chunk.ljust(CHUNK, b"\0"))))

    # -- the commands ----------------------------------------------------------------------

    def run(self, text: str) -> str:
        """The output of one command line (with a trailing newline, or empty)."""
        words = text.split()
        if not words:
            return ""
        cmd, args = words[0], words[1:]
        if cmd == "ver":
            return self._ver()
        if cmd == "help":
            return ("Builtin Commands:\n  commander status\n  help\n  param show [NAME]\n"
                    "  ver [all]\n")
        if cmd == "param":
            return self._param(args)
        if cmd == "commander" and args[:1] == ["status"]:
            s = self.ep.vehicle()
            return (f"  arming state: {'ARMED' if s.armed else 'STANDBY'}\n"
                    f"  navigation mode: {s.mode.name}\n"
                    f"  landed state: {s.landed_state.name}\n")
        return f"Invalid command: {cmd}\ntype 'help' for a list of commands\n"

    def _ver(self) -> str:
        major, minor, patch = PX4_VERSION
        return (f"HW arch: OCTO_SITL\n"
                f"PX4 version: {major}.{minor}.{patch} 0 "
                f"({(major << 24) | (minor << 16) | (patch << 8)})\n"
                f"OS: Linux\nBuild variant: octo-sitl {__version__} (an autopilot standing "
                f"in for PX4 SITL)\n")

    def _param(self, args: list[str]) -> str:
        """`param show [PATTERN]` as PX4's (a shell glob: `param show MPC_*`)."""
        store = getattr(self.ep.core, "params", None)
        if store is None or args[:1] != ["show"]:
            return "usage: param show [NAME or PATTERN]\n"
        pattern = args[1] if len(args) > 1 else "*"
        params = list(store.params.values())
        lines = [f"    {p.name} [{i}]: {_value(p)}" for i, p in enumerate(params)
                 if fnmatch.fnmatchcase(p.name, pattern)]
        return "".join(ln + "\n" for ln in lines) + \
            f" {len(lines)}/{len(params)} parameters used.\n"


def _value(p: Param) -> str:
    return str(int(p.value)) if p.kind == PARAM_INT32 else f"{p.value:.4f}"
