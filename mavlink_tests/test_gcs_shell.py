"""The MAVLink shell (SERIAL_CONTROL, device SHELL) on our autopilot and on real PX4 v1.15.4,
by the same pymavlink client (as QGC's MAVLink console and MAVSDK's `shell` use it).

PX4: src/modules/mavlink/mavlink_shell.cpp; measured on PX4 v1.15.4 SITL: each line is echoed,
its output follows, then the prompt "pxh> "; an unknown command prints "Invalid command: NAME".
"""

from __future__ import annotations

import time

import pytest
from real_px4 import OurSitl, Px4Sitl, px4_instance

from octo_sitl.mavlink.gcs.shell import CHUNK, DEV_SHELL, FLAG_REPLY, PROMPT

pytest.importorskip("pymavlink")
from pymavlink import mavutil  # noqa: E402

RESPOND, EXCLUSIVE = 2, 4  # SERIAL_CONTROL_FLAG_*


def shell(conn, line: str, timeout: float = 20.0) -> str:
    """Send one line, poll (as clients do) until the prompt comes back; the whole reply."""
    data = (line + "\n").encode()
    out = b""
    conn.mav.serial_control_send(DEV_SHELL, RESPOND | EXCLUSIVE, 0, 0, len(data),
                                 list(data.ljust(CHUNK, b"\0")))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not out.endswith(PROMPT.encode()):
        m = conn.recv_match(type="SERIAL_CONTROL", blocking=True, timeout=0.3)
        if m is None:
            conn.mav.serial_control_send(DEV_SHELL, RESPOND | EXCLUSIVE, 0, 0, 0, [0] * CHUNK)
            continue
        assert m.device == DEV_SHELL and m.flags & FLAG_REPLY and 0 < m.count <= CHUNK
        out += bytes(m.data[:m.count])
    return out.decode(errors="replace")


def _answers(api_port: int, flood: bool = False) -> dict[str, str]:
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api_port}", source_system=245)
    try:
        assert conn.wait_heartbeat(timeout=120) is not None
        answers = {line: shell(conn, line) for line in ("ver all", "no_such_command")}
        if flood:  # a line that never ends: refused past MAX_LINE, the next line answered
            for _ in range(20):
                conn.mav.serial_control_send(DEV_SHELL, RESPOND, 0, 0, CHUNK, [120] * CHUNK)
            answers["flood"] = shell(conn, "")  # ends the refused line
            answers["after a flood"] = shell(conn, "ver all")
        return answers
    finally:
        conn.close()


def _check(answers: dict[str, str]) -> None:
    ver = answers["ver all"]
    assert ver.startswith("ver all\n") and ver.endswith(PROMPT), ver
    assert "HW arch:" in ver and "PX4 version: 1.15." in ver and "OS: Linux" in ver, ver
    bad = answers["no_such_command"]
    assert "Invalid command: no_such_command" in bad and bad.endswith(PROMPT), bad


def test_shell_on_our_autopilot(tmp_path):
    with px4_instance() as n, OurSitl(tmp_path, n) as sitl:
        answers = _answers(sitl.api_port, flood=True)
    _check(answers)
    assert "HW arch: OCTO_SITL" in answers["ver all"]
    assert "line too long" in answers["flood"], answers["flood"]
    assert answers["after a flood"] == answers["ver all"], answers["after a flood"]


def test_shell_on_real_px4(px4_build, tmp_path):
    with px4_instance() as n, Px4Sitl(px4_build, tmp_path / "px4", n) as sitl:
        sitl.wait_console("Simulator connected")
        answers = _answers(sitl.api_port)
    _check(answers)
    assert "HW arch: PX4_SITL" in answers["ver all"]


