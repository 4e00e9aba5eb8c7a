"""The loopback stack: plant + autopilot + companion as real processes on 127.0.0.1.

Every test starts real processes and real sockets, waits on their output or on sim time
reported over MAVLink (bounded wall timeouts, no fixed sleeps), and stops them all.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from octo_sitl.control.gain_sets import select_gain_set
from octo_sitl.log import FlightLog
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.loop import FlightConfig, fly

CLI = [sys.executable, "-m", "octo_sitl.cli"]
AUTO_LAND = 100925440
OFFBOARD = 393216
WALL_LIMIT = 240.0  # s, generous bound for one stack run on a loaded 2-core machine


_HANDED_OUT: set[int] = set()  # ports given to a test in this process: never twice


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free port, never one this test process handed out before (a port closed after the
    check is free again, so two calls in a row could otherwise return the same one)."""
    while True:
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in _HANDED_OUT:
            _HANDED_OUT.add(port)
            return port


def run_stack(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "stack", "--out", str(out), "--no-figures", *args],
                          capture_output=True, text=True, timeout=WALL_LIMIT)


def group_alive(pid: int) -> bool:
    try:
        os.killpg(pid, 0)
    except ProcessLookupError:
        return False
    return True


@contextmanager
def processes():
    """Start children in their own process groups; kill whatever is left at the end."""
    procs: list[subprocess.Popen] = []

    def start(*argv: str, **kw) -> subprocess.Popen:
        p = subprocess.Popen([*CLI, *argv], stdin=subprocess.DEVNULL,
                             start_new_session=True, **kw)
        procs.append(p)
        return p

    try:
        yield start
    finally:
        for p in procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            p.wait(timeout=30)


class Gcs:
    """A pymavlink ground station listening on the autopilot's GCS port."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.5)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.time_ms = 0  # latest autopilot (sim) time seen
        self.custom_mode = None
        self.landed_state = None
        self.altitude = 0.0
        self.texts: list[tuple[int, str]] = []
        self.mode_changes: list[tuple[int, int]] = []  # (time_ms, custom_mode)

    def poll(self, deadline: float) -> None:
        """Read what arrived (up to `deadline`, wall)."""
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return
            for m in self.mav.parse_buffer(data) or []:
                kind = m.get_type()
                if hasattr(m, "time_boot_ms"):
                    self.time_ms = max(self.time_ms, m.time_boot_ms)
                if kind == "HEARTBEAT" and m.get_srcSystem() == 1:
                    if m.custom_mode != self.custom_mode:
                        self.mode_changes.append((self.time_ms, m.custom_mode))
                    self.custom_mode = m.custom_mode
                elif kind == "EXTENDED_SYS_STATE":
                    self.landed_state = m.landed_state
                elif kind == "LOCAL_POSITION_NED":
                    self.altitude = -m.z
                elif kind == "STATUSTEXT":
                    self.texts.append((self.time_ms, m.text))
            return

    def wait(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}")
            self.poll(deadline)

    def close(self) -> None:
        self.sock.close()


# -- the paper's flight over the stack -------------------------------------------------------


def test_stack_flies_the_paper_scenario_like_fly(tmp_path, airframe):
    """The actuator level (SET_ACTUATOR_CONTROL_TARGET: the whole cascade in the companion)
    flies the same trajectory as `octo-sitl fly` at the same rates and gains."""
    out = tmp_path / "stack"
    res = run_stack(out, "--no-noise", "--output", "actuators")
    assert res.returncode == 0, res.stdout + res.stderr
    stack = FlightLog.read_csv(out / "log.csv")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["gain_set"] == "px4_250hz"
    assert metrics["run"]["output"] == "actuators"
    assert stack["t"][-1] > 29.9

    # The same scenario, rates and gains in process.
    _, af, _ = select_gain_set(airframe, 250.0, 0.02, None)
    ref = fly(af, load_scenario(), FlightConfig(control_rate=250.0, physics_rate=1000.0,
                                                  log_rate=250.0, schedule_rate=250.0,
                                                  motor_time_constant=0.02)).log
    t = np.arange(0.1, 29.9, 0.004)
    for axis in "xyz":
        a = np.interp(t, stack["t"], stack[axis])
        b = np.interp(t, ref["t"], ref[axis])
        rms = float(np.sqrt(np.mean((a - b) ** 2)))
        assert rms <= 0.02, f"{axis}: stack vs fly {rms * 100:.2f} cm RMS"
    # And it tracks the references itself.
    for axis in "xyz":
        assert metrics["rmse_m"][axis] <= 0.05
    # The landing after the scenario (AUTO.LAND: the companion only watches) runs without
    # the autopilot waiting for companion setpoints (it used to wait 5 s wall for one).
    ap_events = (out / "autopilot" / "events.log").read_text()
    assert "Landing detected" in ap_events
    assert "deterministic mode: no setpoint" not in ap_events, ap_events


def test_attitude_level_stack_tracks_the_paper_scenario(tmp_path):
    """The attitude level (SET_ATTITUDE_TARGET: the companion's navigation and altitude layers
    with gain set px4_attitude and acceleration feedforward; the autopilot runs PX4's attitude
    and rate law, compared with real PX4 in test_px4_attitude_law.py, and allocation): the
    scenario tracked within 5 cm per axis (truth), no rotor saturated."""
    out = tmp_path / "stack"
    res = run_stack(out, "--no-noise", "--output", "attitude")
    assert res.returncode == 0, res.stdout + res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["gain_set"] == "px4_attitude"
    assert metrics["run"]["output"] == "attitude"
    for axis in "xyz":
        assert metrics["rmse_m"][axis] <= 0.05, metrics["rmse_m"]
    assert metrics["rotor_saturated_fraction"] < 0.01


def test_attitude_companion_at_its_own_setpoint_rate(tmp_path):
    """--setpoint-rate 50: the companion asks for ATTITUDE + LOCAL_POSITION_NED every 20 ms
    and answers each; the deterministic autopilot waits only on the steps that sent one
    (no sync timeout), runs repeat exactly, and the flight still tracks."""
    merged = []
    for name in ("a", "b"):
        out = tmp_path / name
        res = run_stack(out, "--no-noise", "--output", "attitude", "--setpoint-rate", "50",
                        "--duration", "8")
        assert res.returncode == 0, res.stdout + res.stderr
        ap_events = (out / "autopilot" / "events.log").read_text()
        assert "deterministic mode: no setpoint" not in ap_events, ap_events
        comp = FlightLog.read_csv(out / "companion" / "log.csv")
        dt = np.diff(comp["t"])
        np.testing.assert_allclose(dt, 0.02, atol=1e-6)  # one setpoint per 20 ms sample
        metrics = json.loads((out / "metrics.json").read_text())
        for axis in "xyz":
            assert metrics["rmse_m"][axis] <= 0.05, metrics["rmse_m"]
        merged.append((out / "log.csv").read_bytes())
    assert merged[0] == merged[1]


@pytest.mark.parametrize("args, why", [
    (("--setpoint-rate", "50"), "the actuator level runs the paper's attitude loop"),
    (("--output", "attitude", "--setpoint-rate", "1"), "must be in [2, 250] Hz"),
    (("--output", "attitude", "--setpoint-rate", "nan"), "must be in [2, 250] Hz"),
    (("--autopilot", "px4", "--px4-build", ".", "--setpoint-rate", "50"),
     "--setpoint-rate below 250 Hz is not for --autopilot px4"),
])
def test_bad_setpoint_rate_is_a_one_line_error(tmp_path, args, why):
    res = run_stack(tmp_path / "out", *args)
    assert res.returncode == 2, res.stdout + res.stderr
    assert why in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_broken_airframe_is_one_line_error_before_any_process(tmp_path):
    """A broken airframe YAML stops `stack` itself with one line (exit 2), before a run
    folder or a process exists; the children would each have stopped on it, unseen."""
    broken = tmp_path / "broken.yaml"
    broken.write_text("mass: [1,\n")
    res = run_stack(tmp_path / "out", "--airframe", str(broken))
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.startswith("octo-sitl stack: error: ") and "not valid YAML" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "out").exists()


def test_a_childs_own_error_reaches_the_stacks_stderr(tmp_path):
    """An option only the companion refuses (it cannot put a torque into the plant's body):
    the stack exits with the companion's code and repeats its one-line reason, which would
    otherwise sit in companion.out only."""
    res = run_stack(tmp_path / "out", "--disturbance", "body", "--duration", "2")
    assert res.returncode == 2, res.stdout + res.stderr
    assert "octo-sitl companion: error: --disturbance body" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr + res.stdout


def test_deterministic_stack_runs_are_identical(tmp_path):
    """Same seed (sensor noise on), two runs: identical logs, however the processes are
    scheduled; another seed gives another flight."""
    logs = []
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        out = tmp_path / name
        res = run_stack(out, "--seed", seed, "--duration", "6")
        assert res.returncode == 0, res.stdout + res.stderr
        logs.append(((out / "log.csv").read_bytes(), (out / "companion" / "log.csv").read_bytes(),
                     FlightLog.read_csv(out / "plant" / "log.csv")))
    (merged_a, comp_a, plant_a), (merged_b, comp_b, plant_b), (merged_c, _, _) = logs
    assert merged_a == merged_b and comp_a == comp_b
    assert merged_a != merged_c
    # The plant's own log too, up to the end of the flight (after it the companion is gone
    # and the autopilot runs on for as long as the stack takes to stop it).
    n = min(len(plant_a), len(plant_b), 6 * 250)
    assert n >= 6 * 250
    np.testing.assert_array_equal(plant_a.data[:n], plant_b.data[:n])


def test_forked_children_fly_as_new_interpreters_do(tmp_path):
    """`stack` forks its children from itself after importing their modules once
    (octo_sitl/cli/children.py); with a profile asked for (tools/bench_stack.py --profile)
    each child is a new interpreter under cProfile. Same seed: the same flight, byte for byte,
    and each profiled child leaves its profile."""
    forked, spawned, prof = tmp_path / "forked", tmp_path / "spawned", tmp_path / "prof"
    res = run_stack(forked, "--seed", "3", "--duration", "4")
    assert res.returncode == 0, res.stdout + res.stderr
    prof.mkdir()
    res = subprocess.run([*CLI, "stack", "--out", str(spawned), "--no-figures", "--seed", "3",
                          "--duration", "4"], capture_output=True, text=True,
                         timeout=WALL_LIMIT, env=dict(os.environ, OCTO_SITL_PROFILE_DIR=str(prof)))
    assert res.returncode == 0, res.stdout + res.stderr
    for name in ("log.csv", "companion/log.csv"):
        assert (forked / name).read_bytes() == (spawned / name).read_bytes(), name
    assert sorted(p.name for p in prof.iterdir()) == ["autopilot.prof", "companion.prof",
                                                       "plant.prof"]


# -- offboard loss: the companion is killed mid-flight ---------------------------------------


def test_killed_companion_triggers_the_loss_action_and_lands(tmp_path):
    """COM_OBL_RC_ACT 4 (Land) in the autopilot's parameter file, as a user sets it on PX4
    (whose default 0, Position, holds without RC: test_autopilot_core)."""
    plant_port = free_port(socket.SOCK_STREAM)
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"COM_OBL_RC_ACT": 4}))
    gcs, api = free_port(), free_port()
    gcs_station = Gcs(gcs)
    with processes() as start:
        start("plant", "--port", str(plant_port), "--log-dir", str(tmp_path / "plant"),
              "--once", "--no-noise", "--quiet", stdout=subprocess.DEVNULL,
              stderr=subprocess.DEVNULL)
        start("autopilot", "--plant-port", str(plant_port), "--gcs-port", str(gcs),
              "--api-port", str(api), "--gcs-local-port", str(free_port()),
              "--api-local-port", str(free_port()), "--log-dir", str(tmp_path / "ap"),
              "--params", str(params), "--deterministic", "--quiet",
              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        comp = start("companion", "--connect", f"udpin:127.0.0.1:{api}", "--out",
                     str(tmp_path / "comp"), "--no-figures", stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL)
        try:
            gcs_station.wait(lambda: gcs_station.custom_mode == OFFBOARD
                             and gcs_station.altitude > 0.8, WALL_LIMIT, "offboard at 1 m")
            os.killpg(comp.pid, signal.SIGKILL)
            comp.wait(timeout=30)
            t_kill = gcs_station.time_ms / 1000.0
            gcs_station.wait(lambda: gcs_station.custom_mode == AUTO_LAND, WALL_LIMIT,
                             "the COM_OBL_RC_ACT action (Land)")
            gcs_station.wait(lambda: gcs_station.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                             WALL_LIMIT, "touchdown")
        finally:
            gcs_station.close()
    # COM_OF_LOSS_T = 1 s: the autopilot's own log has the switch, in sim time, with the time
    # since the last setpoint; it must come within COM_OF_LOSS_T + 0.5 s.
    line = next(ln for ln in (tmp_path / "ap" / "events.log").read_text().splitlines()
                if "Offboard setpoints lost" in ln)
    t_switch = float(line.split("sim=")[1].split("s", 1)[0])
    lost = float(line.split("Offboard setpoints lost (")[1].split(" s", 1)[0])
    assert 1.0 <= lost <= 1.5, line
    assert 0.9 <= t_switch - t_kill <= 1.6, (t_kill, line)
    assert "Land" in line
    plant_log = FlightLog.read_csv(tmp_path / "plant" / "log.csv")
    events = (tmp_path / "plant" / "events.log").read_text()
    assert "crash" not in events.lower()
    near_ground = -plant_log["z"] < 0.3
    assert np.all(plant_log["vz"][near_ground] < 1.0)  # a gentle touchdown


# -- garbage and floods on every port during a flight ----------------------------------------


def _frames(rng: random.Random) -> list[bytes]:
    """Random bytes, a frame with a bad CRC, commands for another system, unknown ids."""
    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    good = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    wrong_target = mav.command_long_encode(42, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav)
    unknown = bytes([0xFD, 4, 0, 0, 7, 200, 1, 0x39, 0x30, 0]) + b"\x01\x02\x03\x04\x00\x00"
    return [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280))), bad_crc,
            wrong_target, unknown]


def test_garbage_and_floods_do_not_stop_the_flight(tmp_path):
    rng = random.Random(5)
    out = tmp_path / "stack"
    gcs, api = free_port(), free_port()
    proc = subprocess.Popen([*CLI, "stack", "--out", str(out), "--no-figures", "--no-noise",
                             "--duration", "12", "--gcs-port", str(gcs), "--api-port", str(api)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        first = proc.stdout.readline()
        plant_port = int(first.split("plant tcp:")[1].split(",")[0])
        station = Gcs(gcs)
        try:
            station.wait(lambda: station.custom_mode == OFFBOARD, WALL_LIMIT, "offboard")
        finally:
            station.close()
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tcp = socket.create_connection(("127.0.0.1", plant_port), timeout=5)
        frames = _frames(rng)
        sent = 0
        start = time.monotonic()
        # 10,000 messages per second for one second on each UDP port, garbage on the plant.
        while time.monotonic() - start < 3.0 and proc.poll() is None:
            for port in (gcs, api):
                for _ in range(50):
                    udp.sendto(rng.choice(frames), ("127.0.0.1", port))
                    sent += 1
            try:
                tcp.send(rng.choice(frames))
            except OSError:
                pass
            if sent >= 30_000:
                break
        udp.close()
        tcp.close()
        rest, _ = proc.communicate(timeout=WALL_LIMIT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    assert sent >= 10_000
    assert proc.returncode == 0, rest
    metrics = json.loads((out / "metrics.json").read_text())
    assert all(metrics["rmse_m"][a] <= 0.05 for a in "xyz"), metrics["rmse_m"]


# -- stopping ----------------------------------------------------------------------------------


def _children(out: Path) -> list[int]:
    """PIDs of processes whose command line names the run folder."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if str(out) in cmd and "stack" not in cmd.split("octo_sitl.cli", 1)[-1][:7]:
            found.append(int(pid))
    return found


@pytest.mark.parametrize("how", ["ctrl-c", "autopilot-dies"])
def test_stack_stops_everything(tmp_path, how):
    out = tmp_path / "stack"
    proc = subprocess.Popen([*CLI, "stack", "--out", str(out), "--no-figures"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        first = proc.stdout.readline()
        assert "plant tcp:" in first, first
        plant_port = int(first.split("plant tcp:")[1].split(",")[0])
        deadline = time.monotonic() + WALL_LIMIT
        while len(_children(out)) < 3:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        # Wait until the companion has the vehicle in the air (its log folder exists early;
        # the autopilot's estimate log grows as sim time passes).
        est = out / "autopilot" / "estimate.csv"
        while not (est.exists() and est.stat().st_size > 20_000):
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            victim = next(p for p in _children(out)
                          if "autopilot" in Path(f"/proc/{p}/cmdline").read_bytes().decode())
            os.kill(victim, signal.SIGKILL)
        rest, _ = proc.communicate(timeout=WALL_LIMIT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    if how == "ctrl-c":
        assert proc.returncode == 130, rest
    else:
        assert proc.returncode != 0 and "autopilot exited" in rest, rest
    assert _children(out) == []
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", plant_port))  # nothing left listening on the plant's port
