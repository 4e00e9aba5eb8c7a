"""What a dead PX4 SITL instance left running: its start-up script's clients.

PX4's posix start-up script (etc/init.d-posix/rcS) runs one `px4-<module> --instance N ...`
client per command; each talks to the PX4 server over a socket. The launcher starts PX4 in
its own process group and, when it stops PX4, kills that whole group. When the launcher
itself is killed (SIGKILL), Linux kills PX4 (PR_SET_PDEATHSIG), but not the script and its
client of the moment: they carry no death signal, and the client then waits for good for a
server that is gone. Seen once after a CI run: `px4-param --instance 1 set MAV_SYS_ID 2` and
its `rcS` shell, reparented to init, alive 32 min later.

A client is left over when its process group's leader (the PX4 server that started the
script) no longer exists; its group is then killed. A client of a live PX4 is never touched.
Linux only (/proc); elsewhere nothing is found.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

PROC = Path("/proc")


def _client_instance(argv: list[str]) -> int | None:
    """The instance number of a PX4 client's command line (`px4-<module> --instance N ...`),
    None for any other process."""
    if not argv or not os.path.basename(argv[0]).startswith("px4-"):
        return None
    for flag, value in zip(argv, argv[1:], strict=False):
        if flag == "--instance":
            try:
                return int(value)
            except ValueError:
                return None
    return None


def _process_group(pid: str) -> int | None:
    """The process group of `pid` from /proc/<pid>/stat (field 5), None if it is gone."""
    try:
        stat = (PROC / pid / "stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
    return int(fields[2])


def leftover_groups(instances: range | list[int]) -> set[int]:
    """Process groups holding a client of one of `instances` whose PX4 (the group's leader)
    has exited."""
    wanted = set(instances)
    groups: set[int] = set()
    if not PROC.is_dir():
        return groups
    for entry in PROC.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            raw = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if _client_instance(raw.decode(errors="replace").split("\0")) not in wanted:
            continue
        pgid = _process_group(entry.name)
        if pgid is not None and pgid != int(entry.name) and not (PROC / str(pgid)).exists():
            groups.add(pgid)
    return groups


def kill_leftovers(instances: range | list[int]) -> list[int]:
    """SIGKILL every leftover group of `instances` (see `leftover_groups`); the groups killed."""
    killed = []
    for pgid in sorted(leftover_groups(instances)):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            continue
        killed.append(pgid)
    return killed
