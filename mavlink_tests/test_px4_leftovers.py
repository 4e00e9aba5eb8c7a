"""sim/px4_leftovers.py: a PX4 client left by a dead PX4 is killed, a live PX4's is not.

The processes are real: a group leader standing in for the PX4 server (it starts the group,
as the launcher's `start_new_session` PX4 does) and a child whose command line is a PX4
client's (`px4-param --instance N ...`, argv[0] set with bash's `exec -a`), as PX4's rcS
runs them (PX4 v1.15 ROMFS/px4fmu_common/init.d-posix/rcS: `param set ...` runs as the
`px4-param` client with `--instance $px4_instance`)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from real_px4 import px4_instance

from octo_sitl.sim.px4_leftovers import _client_instance, kill_leftovers, leftover_groups

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")


def _start_group(instance: int, leader_exits: bool) -> tuple[subprocess.Popen, int]:
    """A new session whose leader starts a `px4-param --instance N` client (the client's
    pid is printed); the leader then exits or sleeps. Returns (leader, client pid)."""
    client = (f"exec -a px4-param {sys.executable} -c 'import time; time.sleep(120)' "
              f"--instance {instance} set MAV_SYS_ID 2")
    tail = "" if leader_exits else "; exec sleep 120"
    leader = subprocess.Popen(["bash", "-c", f"({client}) & echo $!{tail}"],
                              stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert leader.stdout is not None
    return leader, int(leader.stdout.readline())


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _wait_gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while _alive(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _wait_cmdline(pid: int, timeout: float = 10.0) -> None:
    """Until `pid` has exec'd into the client (its argv[0] is px4-param)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            argv = []
        if argv and argv[0] == b"px4-param":
            return
        time.sleep(0.02)
    raise AssertionError(f"process {pid} never became the px4-param client")


def test_client_command_lines_are_recognised():
    assert _client_instance(["px4-param", "--instance", "3", "set", "X", "1"]) == 3
    assert _client_instance(["/b/bin/px4-commander", "--instance", "0", "status"]) == 0
    assert _client_instance(["px4", "-i", "3", "-d"]) is None  # the server itself
    assert _client_instance(["px4-param", "--instance"]) is None
    assert _client_instance(["px4-param", "--instance", "x"]) is None
    assert _client_instance(["python", "--instance", "3"]) is None
    assert _client_instance([]) is None


def test_a_dead_px4s_client_is_killed_and_a_live_ones_is_not():
    with px4_instance() as n:
        dead_leader, orphan = _start_group(n, leader_exits=True)
        live_leader, client = _start_group(n, leader_exits=False)
        try:
            dead_leader.wait(10.0)
            _wait_cmdline(orphan)
            _wait_cmdline(client)
            assert os.getpgid(orphan) == dead_leader.pid
            groups = leftover_groups([n])
            assert dead_leader.pid in groups and live_leader.pid not in groups
            assert leftover_groups([n + 100]) == set()  # another instance's: not ours
            assert kill_leftovers([n]) == [dead_leader.pid]
            assert _wait_gone(orphan), "the orphaned client outlived kill_leftovers"
            assert _alive(client), "a live PX4's client was killed"
        finally:
            for pid in (orphan, client):
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)
            live_leader.kill()
            live_leader.wait(10.0)
            for p in (dead_leader, live_leader):
                p.stdout.close()
