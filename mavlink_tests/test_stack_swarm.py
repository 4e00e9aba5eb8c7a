"""`octo-sitl stack --vehicles N` (issue 15): one swarm plant, N of our autopilots and N
companions as real processes on loopback, each companion flying its formation slot, in
deterministic lockstep (the world steps only when every vehicle's chain has answered).

Every port is a free ephemeral one the stack picks; waits are on the processes' exits with
generous wall bounds (lockstep: sim time does not depend on the load).
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

from octo_sitl.cli import main
from octo_sitl.log import FlightLog

CLI = [sys.executable, "-m", "octo_sitl.cli"]
WALL_LIMIT = 300.0  # s: one 3-vehicle stack (7 processes) on a loaded 2-core machine

SWAP = """\
name: swap
slots:                       # two vehicles trade places at t = 2 s: through each other
  - {north_m: 0.0, east_m: -1.0, changes: [{t_s: 2.0, east_m: 1.0}]}
  - {north_m: 0.0, east_m: 1.0, changes: [{t_s: 2.0, east_m: -1.0}]}
"""


def _stack(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "stack", "--out", str(out), "--no-figures", *args],
                          capture_output=True, text=True, timeout=WALL_LIMIT)


def _ports_free(first: int, last: int) -> bool:
    """No socket listens on TCP first..last (SO_REUSEADDR: the closed connections' TIME_WAIT
    does not count, as for the plant's own listening socket)."""
    for p in range(first, last + 1):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                return False
    return True


def test_three_vehicles_fly_their_slots_identically_twice(tmp_path):
    """Three vehicles in the room on motion capture, the built-in circle formation, seed 4:
    each within 2 cm truth RMSE (3-D, over the whole flight) of its slot, the minimum
    separation over the flight at or above the formation's limit, no contact or collision,
    all armed at the same sim time, landed and disarmed; a second run with the same seed logs
    bitwise the same truth for every vehicle (its merged log, its companion's log and the
    plant's own truth log); every plant port free afterwards."""
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        res = _stack(out, "--vehicles", "3", "--world", "room", "--seed", "4",
                     "--duration", "4")
        assert res.returncode == 0, res.stdout + res.stderr
        runs.append(out)
        m = re.search(r"plant tcp:(\d+)\.\.(\d+)", res.stdout)
        assert m and _ports_free(int(m.group(1)), int(m.group(2))), res.stdout
    sw = json.loads((runs[0] / "swarm.json").read_text())
    assert sw["vehicles"] == 3
    for v in sw["per_vehicle"]:
        assert v["slot_rmse_m"]["3d"] <= 0.02, v
        assert not v["crashed"], v
    assert sw["min_separation"]["distance_m"] >= sw["min_separation_limit_m"], sw
    assert sw["below_limit"] is None and sw["collisions"] == [] and sw["contacts"] == 0
    assert len(set(sw["run"]["arming_times_s"])) == 1, sw["run"]["arming_times_s"]
    for i in range(3):
        comp = json.loads((runs[0] / f"vehicle-{i}" / "companion" / "metrics.json")
                          .read_text())["run"]
        assert comp["landed"] and not comp["failure"], comp
        assert comp["slot"] == i
        for name in ("log.csv", "companion/log.csv"):  # the merged truth, the companion's
            a, b = (r / f"vehicle-{i}" / name for r in runs)
            assert a.read_bytes() == b.read_bytes(), f"vehicle {i}: {name} differ"
        # the plant's own truth log up to the landing (after it the companion is gone and
        # the world runs on for as long as the stack takes to stop it)
        a, b = (FlightLog.read_csv(r / f"vehicle-{i}" / "plant" / "log.csv") for r in runs)
        n = min(len(a), len(b))
        assert n >= 9 * 250, n  # 5 s to the common start, the 4 s flight
        np.testing.assert_array_equal(a.data[:n], b.data[:n])
        assert "disarmed" in comp["events"]


def test_planner_refuses_a_formation_through_itself_before_anything_starts(tmp_path, capsys):
    """A formation whose two slots swap places through each other: one line naming the
    slots and the time, exit 2, no run folder, no process started."""
    f = tmp_path / "swap.yaml"
    f.write_text(SWAP)
    out = tmp_path / "run"
    assert main(["stack", "--vehicles", "2", "--formation", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "slots 0 and 1" in err[0], err
    assert not out.exists()
    # options the swarm does not take, and the swarm's options without --vehicles
    assert main(["stack", "--vehicles", "2", "--api-port", "1234", "--out", str(out)]) == 2
    assert main(["stack", "--downwash", "--out", str(out)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 2
    assert not out.exists()
