"""`octo-sitl plant --vehicles N` (sim/swarm_plant.py): N vehicles in one world on PX4's
multi-instance simulator ports, stepped in lockstep together; vehicle-vehicle hull contacts
(physics/swarm.py) reported as a crash of both; downwash on a vehicle below another.

PX4 v1.15.4 ROMFS/px4fmu_common/init.d-posix/px4-rc.simulator: instance N connects to the
simulator on TCP 4560+N; rcS: MAV_SYS_ID = N+1; px4-rc.mavlink: every instance's GCS link
goes to UDP 14550 (here a free port given to both autopilots with --gcs-port), so one ground
station sees every vehicle.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from px4_helpers import FakePX4  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from real_px4 import REPO, px4_instance  # noqa: E402

from octo_sitl.actuators import ActuatorMap  # noqa: E402
from octo_sitl.cli import main  # noqa: E402
from octo_sitl.control.airframe_tables import load_airframe  # noqa: E402
from octo_sitl.physics.sensors import SensorConfig  # noqa: E402
from octo_sitl.sim.plant_runner import EventLog, PlantConfig  # noqa: E402
from octo_sitl.sim.swarm_plant import SwarmConfig, SwarmPlant  # noqa: E402

EXE = str(Path(sys.executable).parent / "octo-sitl")
WALL = 120.0  # s, bound on every wait of the flight test
AF = load_airframe()


@pytest.mark.parametrize("value", ["0", "-1", "65", "two", "1.5"])
def test_bad_vehicle_count_is_one_line_exit_2(value, capsys, tmp_path):
    assert main(["plant", "--vehicles", value, "--log-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--vehicles" in err, err


def test_spacing_inside_the_hulls_is_refused(capsys, tmp_path):
    assert main(["plant", "--vehicles", "2", "--spacing", "0.2", "--port", "0",
                 "--log-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--spacing" in err, err


# ------------------------------------------------------------- two autopilots, one plant


@contextlib.contextmanager
def two_instances():
    """Two consecutive free PX4 instance numbers (a, a + 1), locked machine-wide."""
    first = 1
    while True:
        stack = contextlib.ExitStack()
        a = stack.enter_context(px4_instance(first, 39))
        try:
            stack.enter_context(px4_instance(a + 1, a + 1))
        except RuntimeError:
            stack.close()
            first = a + 1
            continue
        with stack:
            yield a
        return


class Gcs:
    """One UDP ground-station socket both autopilots send to; commands go back to the address
    each system id's HEARTBEAT came from."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec = mavlink.MAVLink(None)
        self.addr: dict[int, tuple[str, int]] = {}
        self.last: dict[tuple[int, str], object] = {}

    def poll(self, timeout: float = 0.05) -> list:
        self.sock.settimeout(timeout)
        try:
            data, addr = self.sock.recvfrom(65536)
        except TimeoutError:
            return []
        msgs = self.dec.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() == "HEARTBEAT":
                self.addr[m.get_srcSystem()] = addr
            self.last[(m.get_srcSystem(), m.get_type())] = m
        return msgs

    def wait(self, pred, deadline: float):
        while time.monotonic() < deadline:
            for m in self.poll():
                if pred(m):
                    return m
        raise AssertionError("expected message did not arrive")

    def send(self, sysid: int, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr[sysid])

    def command(self, sysid: int, cmd: int, *p: float, deadline: float, retry: bool = False):
        """COMMAND_LONG to sysid; its COMMAND_ACK (with retry: resent until ACCEPTED)."""
        params = [float(v) for v in p] + [0.0] * (7 - len(p))
        while True:
            self.send(sysid, mavlink.MAVLink_command_long_message(sysid, 1, cmd, 0, *params))
            ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
                            and m.get_srcSystem() == sysid, deadline)
            if ack.result == mavlink.MAV_RESULT_ACCEPTED or not retry:
                return ack
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                self.poll()

    def close(self) -> None:
        self.sock.close()


def _stop(procs: list[subprocess.Popen]) -> list[int]:
    codes = []
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        codes.append(p.wait(10))
    return codes


def _events(path: Path, kind: str) -> list[str]:
    if not path.is_file():
        return []
    return [ln for ln in path.read_text().splitlines() if f" {kind}: " in ln]


def test_two_vehicles_two_autopilots_one_gcs_port_and_a_collision_crashes_both(tmp_path):
    """`plant --vehicles 2 --instance a` serves TCP 4560+a and 4561+a; two `autopilot
    --instance a/a+1` connect, and one GCS port sees both (HEARTBEAT from system ids a+1 and
    a+2). Both take off; vehicle 1 is sent (DO_REPOSITION) to vehicle 0's position: the hulls
    meet, the plant reports a crash for both (swarm events.log and each vehicle's), names the
    striker, and simulates on. Each vehicle has its own log folder and noise seed."""
    gcs = Gcs()
    run = tmp_path / "run"
    out = open(tmp_path / "out.txt", "wb")  # noqa: SIM115
    procs: list[subprocess.Popen] = []
    try:
        with two_instances() as a:
            procs.append(subprocess.Popen(
                [EXE, "plant", "--vehicles", "2", "--instance", str(a), "--spacing", "6",
                 "--speed", "0", "--no-noise", "--once", "--log-dir", str(run)],
                cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
            for n in (a, a + 1):
                procs.append(subprocess.Popen(
                    [EXE, "autopilot", "--instance", str(n), "--gcs-port", str(gcs.port),
                     "--params", str(tmp_path / f"params{n}.json"), "--log-dir",
                     str(tmp_path / f"ap{n}"), "--quiet"],
                    cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
            deadline = time.monotonic() + WALL
            ids = (a + 1, a + 2)
            while not all(i in gcs.addr for i in ids):
                assert time.monotonic() < deadline, f"heartbeats from {sorted(gcs.addr)}"
                gcs.poll()
            assert set(gcs.addr) >= set(ids)
            assert gcs.addr[ids[0]][1] == 18570 + a and gcs.addr[ids[1]][1] == 18571 + a
            for i in ids:
                gcs.command(i, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, deadline=deadline,
                            retry=True)
                ack = gcs.command(i, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                                  math.nan, math.nan, deadline=deadline)
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            # both settled at 2.5 m (MIS_TAKEOFF_ALT): the same altitude within 5 cm and no
            # climb, so that the hulls meet head-on (a vehicle still climbing when it is
            # aimed at gives a glancing touch, a contact, not a crash)
            def settled(m, i):
                return (m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == i
                        and abs(m.relative_alt - 2500) < 50 and abs(m.vz) < 5)
            p0, p1 = (gcs.wait(lambda m, i=i: settled(m, i), deadline) for i in ids)
            p0 = gcs.wait(lambda m: settled(m, ids[0]), deadline)  # vehicle 0 still there
            # vehicle 1 to the point as far beyond vehicle 0 as it is now: through vehicle 0
            # at full speed (noise off: both estimates are the truth, at the same altitude)
            gcs.send(ids[1], mavlink.MAVLink_command_int_message(
                ids[1], 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan,
                2 * p0.lat - p1.lat, 2 * p0.lon - p1.lon, p0.alt * 1e-3))
            swarm_log = run / "events.log"
            while not _events(swarm_log, "crash"):
                assert time.monotonic() < deadline, (tmp_path / "out.txt").read_text()[-3000:]
                gcs.poll()
            crash = _events(swarm_log, "crash")[0]
            assert "vehicles 0 and 1 collided" in crash and "vehicle 1 struck" in crash, crash
            for i in (0, 1):
                mine = _events(run / f"vehicle-{i}" / "events.log", "crash")
                assert mine and f"hit vehicle {1 - i}" in mine[0], mine
            assert all(p.poll() is None for p in procs)  # the plant simulates on
            codes = _stop(procs)
            assert codes[0] == 0, codes
    finally:
        _stop(procs)
        out.close()
        gcs.close()
    seed = SensorConfig.from_airframe(AF).seed
    for i in (0, 1):
        d = run / f"vehicle-{i}"
        assert (d / "log.csv").stat().st_size > 1000 and (d / "log.ulg").is_file()
        assert f"seed {seed + i}," in (d / "events.log").read_text()


# ------------------------------------------------------------- downwash, in process


def _fly_stacked(downwash: bool, steps: int = 250) -> list[tuple[float, float, float]]:
    """Vehicle 0 1 m straight above vehicle 1, both in the air with their rotors at hover
    speed and the same fixed hover controls (noise off), answered by two lockstep clients for
    `steps` steps; each vehicle's final position (m, NED)."""
    hover = AF.hover_rotor_speed
    u = [ActuatorMap.from_airframe(AF).control(hover)] * 8
    cfg = PlantConfig(port=0, speed=0.0, noise=False, write_log=False, once=True,
                      duration=steps * 0.004, initial_rotor_speed=hover, boot_wait=30.0)
    plant = SwarmPlant(AF, cfg, SwarmConfig(vehicles=2, downwash=downwash,
                                            positions=((0.0, 0.0, -4.0), (0.0, 0.0, -3.0))),
                       EventLog(None, echo=None), echo=None)
    ports = plant.open()
    th = threading.Thread(target=plant.serve, daemon=True)
    th.start()
    clients = [FakePX4(p) for p in ports]
    try:
        for _ in range(steps):
            for c in clients:
                c.answer(c.next_step(), u)
    finally:
        for c in clients:
            c.close()
        th.join(30)
        plant.stop()
    assert not th.is_alive()
    return [tuple(float(v) for v in r.plant.s[0:3]) for r in plant.runners]


def test_downwash_pushes_the_lower_vehicle_down_only_when_on():
    """The same 1 s hover of two stacked vehicles without and with --downwash: with it the
    lower one sinks (physics/swarm.py's wake, an unvalidated model), the upper one is
    unaffected; without it both hold their height."""
    off = _fly_stacked(False)
    on = _fly_stacked(True)
    assert abs(off[1][2] - (-3.0)) < 0.01 and abs(off[0][2] - (-4.0)) < 0.01, off
    assert on[0] == off[0]  # nothing acts on the upper vehicle
    assert on[1][2] - off[1][2] > 0.05, (on, off)  # the lower one dips (z down) by > 5 cm


def _swarm_run(log_dir: Path, steps: int = 100, drop_after: int | None = None):
    """Two vehicles on the ground, noise on, answered with zero controls by two lockstep
    clients for `steps` steps (vehicle 1's client closes after `drop_after`); the clients'
    received HIL_SENSOR messages per vehicle and the plant."""
    log_dir.mkdir(parents=True, exist_ok=True)
    cfg = PlantConfig(port=0, speed=0.0, once=True, duration=steps * 0.004, boot_wait=30.0,
                      log_dir=log_dir)
    plant = SwarmPlant(AF, cfg, SwarmConfig(vehicles=2), EventLog(log_dir / "events.log",
                                                                  echo=None), echo=None)
    ports = plant.open()
    th = threading.Thread(target=plant.serve, daemon=True)
    th.start()
    clients = [FakePX4(p) for p in ports]
    sensors: list[list] = [[], []]
    try:
        for k in range(steps):
            for i, c in enumerate(clients):
                if drop_after is not None and i == 1 and k >= drop_after:
                    if k == drop_after:
                        c.close()
                    continue
                step = c.next_step()
                sensors[i].append(step.sensor)
                c.answer(step)
    finally:
        for c in clients:
            c.close()
        th.join(30)
        plant.stop()
    assert not th.is_alive()
    for r in plant.runners:
        r.events.close()
    plant.events.close()
    return sensors, plant


def test_each_vehicle_its_own_noise_seed_and_two_runs_identical(tmp_path):
    """Seed + i per vehicle: two vehicles at rest get different accelerometer noise; a second
    run with the same seed gives the same bytes in every vehicle's log.csv and the same
    sensor samples."""
    s1, _ = _swarm_run(tmp_path / "a")
    s2, _ = _swarm_run(tmp_path / "b")
    acc = [[(m.xacc, m.yacc, m.zacc) for m in s1[i]] for i in (0, 1)]
    assert acc[0] != acc[1]
    for i in (0, 1):
        assert [m.get_msgbuf() for m in s1[i]] == [m.get_msgbuf() for m in s2[i]]
        a = (tmp_path / "a" / f"vehicle-{i}" / "log.csv").read_bytes()
        assert a == (tmp_path / "b" / f"vehicle-{i}" / "log.csv").read_bytes()
        assert a.count(b"\n") == 101  # header + one row per step


def test_a_dropped_vehicle_leaves_the_world_and_the_other_flies_on(tmp_path):
    """Vehicle 1's autopilot disconnects after 40 steps: it leaves the world (a `dropped`
    session, its logs written), vehicle 0 runs on in lockstep to the session's end."""
    sensors, plant = _swarm_run(tmp_path, steps=100, drop_after=40)
    assert len(sensors[0]) == 100 and len(sensors[1]) == 40
    reasons = [r.sessions[0].reason for r in plant.runners]
    assert reasons == ["duration", "dropped"], reasons
    assert plant.runners[0].sessions[0].answered == 100
    swarm_events = (tmp_path / "events.log").read_text()
    assert "vehicle 1 left the world (dropped)" in swarm_events
    assert (tmp_path / "vehicle-1" / "log.ulg").is_file()


MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))


def mavproxy_sees_vehicles(port: int, workdir: Path, systems: list[int], switch_to: int,
                           procs: list[subprocess.Popen], lines: list[str]) -> None:
    """MAVProxy as a user starts it on GCS port `port` says 'Detected vehicle <sysid>:1' for
    every one of `systems`, and `vehicle <switch_to>` switches to it ('Set vehicle ...'),
    within WALL s; its output goes to `lines`, its process to `procs` (killed here)."""
    mp = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{port}",
                           f"--state-basedir={workdir}"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          stdin=subprocess.PIPE, text=True, cwd=workdir,
                          start_new_session=True)
    procs.append(mp)
    want = {f"Detected vehicle {s}:1" for s in systems}
    deadline = time.monotonic() + WALL
    assert mp.stdout is not None and mp.stdin is not None
    while time.monotonic() < deadline and not all(
            any(w in ln for ln in lines) for w in want):
        line = mp.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
    assert all(any(w in ln for ln in lines) for w in want), "\n".join(lines[-40:])
    mp.stdin.write(f"vehicle {switch_to}\n")
    mp.stdin.flush()
    while time.monotonic() < deadline:
        line = mp.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
        if f"Set vehicle {switch_to} " in line:
            break
    assert any(f"Set vehicle {switch_to} " in ln for ln in lines), "\n".join(lines[-40:])
    mp.kill()  # nothing of MAVProxy's to keep


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy (the test extra) is not installed")
def test_mavproxy_on_the_gcs_port_detects_both_vehicles(tmp_path):
    """MAVProxy as a user starts it on the GCS port of `plant --vehicles 2` and two `autopilot
    --instance a/a+1` sees both vehicles (its 'Detected vehicle <sysid>:1' for a+1 and a+2),
    as with two PX4 instances; `vehicle a+2` then switches to the second one."""
    gcs = Gcs()
    port = gcs.port
    gcs.close()  # a free UDP port for MAVProxy
    out = open(tmp_path / "out.txt", "wb")  # noqa: SIM115
    procs: list[subprocess.Popen] = []
    lines: list[str] = []
    try:
        with two_instances() as a:
            procs.append(subprocess.Popen(
                [EXE, "plant", "--vehicles", "2", "--instance", str(a), "--speed", "1",
                 "--no-log", "--quiet", "--log-dir", str(tmp_path / "run")],
                cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
            for n in (a, a + 1):
                procs.append(subprocess.Popen(
                    [EXE, "autopilot", "--instance", str(n), "--gcs-port", str(port),
                     "--params", str(tmp_path / f"params{n}.json"), "--log-dir",
                     str(tmp_path / f"ap{n}"), "--quiet"],
                    cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
            mavproxy_sees_vehicles(port, tmp_path, [a + 1, a + 2], a + 2, procs, lines)
    finally:
        _stop(procs)
        out.close()


def test_px4_vehicles_2_starts_two_real_px4_instances_on_one_plant(px4_build, tmp_path):
    """`octo-sitl px4 --vehicles 2 --instance a`: one plant serving TCP 4560+a and 4561+a and
    two real PX4 v1.15.4 instances a and a+1 (rcS: MAV_SYS_ID = instance + 1; px4-rc.mavlink:
    the API link sends to 14540+N), each booting on its own vehicle: HEARTBEATs from system
    a+1 on 14540+a and a+2 on 14541+a, and the plant's per-vehicle logs after a clean stop;
    the world's thread real-time (or why not) and its step timing (lockstep_timing.json)."""
    from real_px4 import Px4Sitl

    with two_instances() as a:
        if a + 1 > 9:
            pytest.skip("PX4 sends every API link above instance 9 to 14549")
        socks = []
        for n in (a, a + 1):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 14540 + n))
            socks.append(s)
        run = tmp_path / "px4"
        try:
            with Px4Sitl(px4_build, run, a, args=["--vehicles", "2"]) as sitl:
                deadline = time.monotonic() + WALL
                dec = mavlink.MAVLink(None)
                for n, s in zip((a, a + 1), socks, strict=True):
                    seen = set()
                    while n + 1 not in seen:
                        assert time.monotonic() < deadline, sitl.tail()
                        s.settimeout(1.0)
                        try:
                            data, _ = s.recvfrom(65536)
                        except TimeoutError:
                            continue
                        seen |= {m.get_srcSystem() for m in dec.parse_buffer(data) or []
                                 if m.get_type() == "HEARTBEAT"}
                    assert seen == {n + 1}, seen
                code = sitl.stop()
            assert code == 0, code
        finally:
            for s in socks:
                s.close()
    assert (run / "px4-1.log").is_file() and (run / "rootfs-1").is_dir()
    events = (run / "events.log").read_text()
    # the paced world's thread: SCHED_FIFO 99 where allowed (root), else a one-line refusal
    assert "realtime: world thread" in events, events[-2000:]
    assert " timing: lockstep timing" in events, events[-2000:]
    timing = json.loads((run / "lockstep_timing.json").read_text())
    assert timing["vehicles"] == 2 and timing["steps"] > 0, timing["steps"]
    for i in (0, 1):
        d = run / f"vehicle-{i}"
        assert (d / "log.csv").stat().st_size > 1000, sorted(run.iterdir())
        assert "connected" in (d / "events.log").read_text()


# ------------------------------------------------------------- start poses from a formation

FORMATION = """\
name: tee
slots: [{north_m: 0.0, east_m: 0.0}, {north_m: 3.0, east_m: 0.0}, {north_m: 0.0, east_m: -2.0}]
"""
SWAP = """\
name: swap
slots:                       # two vehicles trade places at t = 8 s: through each other
  - {north_m: 0.0, east_m: -1.0, changes: [{t_s: 8.0, east_m: 1.0}]}
  - {north_m: 0.0, east_m: 1.0, changes: [{t_s: 8.0, east_m: -1.0}]}
"""


def test_plant_formation_starts_each_vehicle_under_its_slot(tmp_path):
    """`plant --vehicles 3 --formation FILE`: vehicle i starts at slot i's offset (not on the
    grid), as the swarm events line says and every vehicle's log.csv shows from its first
    row, after 25 lockstep steps answered by three clients."""
    from octo_sitl.log import FlightLog

    f = tmp_path / "tee.yaml"
    f.write_text(FORMATION)
    d = tmp_path / "run"
    proc = subprocess.Popen([EXE, "plant", "--vehicles", "3", "--formation", str(f),
                             "--port", "0", "--speed", "0", "--no-noise", "--once",
                             "--duration", "0.1", "--boot-wait", "30", "--log-dir", str(d),
                             "--quiet"], start_new_session=True)
    try:
        deadline = time.monotonic() + WALL
        while not (line := _events(d / "events.log", "swarm")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.returncode
            time.sleep(0.05)
        assert "start poses (0, 0, 0) (3, 0, 0) (0, -2, 0)" in line[0], line
        ports = [int(p) for p in line[0].split("TCP ports ")[1].split(";")[0].split(", ")]
        clients = [FakePX4(p) for p in ports]
        try:
            for _ in range(25):
                for c in clients:
                    c.answer(c.next_step())
        finally:
            for c in clients:
                c.close()
        assert proc.wait(WALL) == 0
    finally:
        _stop([proc])
    for i, (north, east) in enumerate([(0.0, 0.0), (3.0, 0.0), (0.0, -2.0)]):
        log = FlightLog.read_csv(d / f"vehicle-{i}" / "log.csv")
        assert len(log["t"]) == 25
        assert np.allclose(log["x"], north, atol=1e-6) and np.allclose(log["y"], east,
                                                                        atol=1e-6), i


def test_plant_refuses_a_formation_through_itself_before_opening_ports(capsys, tmp_path):
    """The planner check (sim/formation.py) runs before any port opens: a formation whose
    slots swap places is one line naming the slots, exit 2, no log folder; a formation for
    another vehicle count and --formation with --spacing are one-line errors too."""
    f = tmp_path / "swap.yaml"
    f.write_text(SWAP)
    d = tmp_path / "run"
    for args, msg in ((["--vehicles", "2", "--formation", str(f)], "slots 0 and 1"),
                      (["--vehicles", "3", "--formation", str(f)], "2 slots for 3 vehicles"),
                      (["--vehicles", "2", "--formation", str(f), "--spacing", "2"],
                       "exclude each other"),
                      (["--vehicles", "1", "--formation", str(f)], "need --vehicles N > 1")):
        assert main(["plant", *args, "--port", "0", "--log-dir", str(d)]) == 2, args
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and msg in err, (args, err)
        assert not d.exists()
    # `px4 --vehicles 2 --formation` checks it before it looks for a PX4 build.
    assert main(["px4", "--px4-build", str(tmp_path / "no-build"), "--vehicles", "2",
                 "--formation", str(f), "--run-dir", str(d)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "slots 0 and 1" in err, err
    assert not d.exists()
