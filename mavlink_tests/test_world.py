"""Worlds (docs/worlds.md): the built-in worlds load, bad world files are one-line errors with
exit 2, the default world changes nothing, and the hull meets walls and pipes: a 3 m/s wall
hit is a reported crash and a 0.3 m/s one a reported contact, in process (`fly`) and through
the plant process over its simulator link (TCP, lockstep, a PX4-like client)."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from px4_helpers import ARMED, TIMEOUT, FakePX4

from octo_sitl.actuators import ActuatorMap
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.errors import ConfigError
from octo_sitl.log import FlightLog
from octo_sitl.physics.world import builtin_worlds, load_world, parse_world
from octo_sitl.scenario import Disturbance, ReferenceChange, Scenario
from octo_sitl.sim.loop import FlightConfig, fly

REPO = Path(__file__).resolve().parents[1]
AF = load_airframe()
HULL = AF.hull_radius


def cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "octo_sitl.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def wall_world(face_x: float, name: str = "target") -> dict:
    """A world with one 0.2 m wall whose south face is at x = face_x (m, NED), 4 m tall."""
    return {"name": "wall", "positioning": "gps", "floor": {"height_m": 0.0},
            "walls": [{"name": name, "centre_m": [face_x + 0.1, 0.0, -2.0],
                       "size_m": [0.2, 6.0, 4.0]}]}


def scenario(changes: list[tuple[float, str, float]], duration: float) -> Scenario:
    s = Scenario(name="wall", duration=duration, initial={"x": 0.0, "y": 0.0, "z": 0.0,
                                                          "psi": 0.0},
                 changes=tuple(ReferenceChange(t, a, v) for t, a, v in changes),
                 transition_time=2.0, disturbance=Disturbance(placement="off"))
    s.validate("test")
    return s


# ---------------------------------------------------------------------------- the files


def test_builtin_worlds_load():
    assert builtin_worlds() == ["outdoor", "pipe", "room"]
    outdoor, room, pipe = load_world("outdoor"), load_world("room"), load_world("pipe")
    assert outdoor.positioning == ("gps",) and not outdoor.has_geometry
    assert outdoor.array().shape == (0, 12)
    assert load_world(None).name == "outdoor"  # the default
    assert room.positioning == ("mocap",) and not room.has_gps
    assert room.ceiling == 3.0 and len(room.walls) == 4
    # 8 x 8 m inside: the inner faces at +-4 m
    faces = sorted(abs(w.centre[0]) - w.size[0] / 2 for w in room.walls if w.size[0] < 1)
    assert faces == [pytest.approx(4.0)] * 2
    assert set(pipe.positioning) == {"flow", "range"} and not pipe.has_gps
    (p,) = pipe.pipes
    assert 2 * p.radius == 1.5 and p.length == 30.0 and p.axis == (1.0, 0.0, 0.0)
    for w in (outdoor, room, pipe):
        w.check_start((0.0, 0.0, 0.0), HULL)  # every built-in start pose is clear
    assert AF.hull_radius == pytest.approx(0.115 + 0.0635)  # arm + propeller radius


BAD_WORLDS = [
    ("broken YAML", "positioning: [gps\nfloor: {", "not valid YAML"),
    ("not a mapping", "- 1\n- 2\n", "mapping at the top level"),
    ("no floor", "positioning: gps\n", "missing key floor"),
    ("no positioning", "floor: {height_m: 0}\n", "missing key positioning"),
    ("unknown key", "positioning: gps\nfloor: {height_m: 0}\ngravity: 3\n", "unknown key gravity"),
    ("unknown wall key", "positioning: gps\nfloor: {height_m: 0}\nwalls:\n"
     "  - {centre_m: [3, 0, -1], size_m: [1, 1, 1], colour: red}\n", "walls[0].colour"),
    ("unknown source", "positioning: [gps, lidar]\nfloor: {height_m: 0}\n", "'lidar'"),
    ("negative size", "positioning: gps\nfloor: {height_m: 0}\nwalls:\n"
     "  - {centre_m: [3, 0, -1], size_m: [1, -1, 1]}\n", "walls[0].size_m"),
    ("zero axis", "positioning: gps\nfloor: {height_m: 0}\npipes:\n  - {centre_m: [0, 0, -1], "
     "axis: [0, 0, 0], radius_m: 1, length_m: 3}\n", "axis must not be zero"),
    ("start inside a wall", "positioning: gps\nfloor: {height_m: 0}\nwalls:\n"
     "  - {name: pillar, centre_m: [0.1, 0, -1], size_m: [0.2, 0.2, 2]}\n",
     "inside wall 'pillar'"),
    ("start inside a pipe wall", "positioning: gps\nfloor: {height_m: 0}\npipes:\n"
     "  - {name: duct, centre_m: [0, 0, -0.2], axis: [1, 0, 0], radius_m: 0.3, "
     "length_m: 4}\n", "inside pipe 'duct'"),
]


@pytest.mark.parametrize("text,msg", [(t, m) for _, t, m in BAD_WORLDS],
                         ids=[n for n, _, _ in BAD_WORLDS])
def test_bad_world_is_a_config_error(tmp_path, text, msg):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=None) as e:
        load_world(str(f)).check_start((0.0, 0.0, 0.0), HULL)
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_bad_world_files_exit_2_with_one_line_before_anything_flies(tmp_path):
    """Every command that takes --world: one error line, exit 2, no run folder, no port."""
    files = {}
    for name, text, msg in BAD_WORLDS[::2] + [BAD_WORLDS[-2]]:
        f = tmp_path / f"{name.replace(' ', '_')}.yaml"
        f.write_text(text)
        files[f] = msg
    files[tmp_path / "missing.yaml"] = "no such file and not a built-in world"
    for f, msg in files.items():
        out = tmp_path / f"run_{f.stem}"
        r = cli("fly", "--world", str(f), "--out", str(out), "--duration", "1")
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert lines[0].startswith("octo-sitl fly: error: ") and msg in lines[0]
        assert not out.exists()
    bad, msg = next((f, m) for f, m in files.items() if "inside wall" in m)
    for cmd in (["plant", "--port", "0", "--log-dir", str(tmp_path / "plant")],
                ["px4", "--px4-build", str(tmp_path / "no-build"), "--run-dir",
                 str(tmp_path / "px4")],
                ["stack", "--out", str(tmp_path / "stack")]):
        r = cli(*cmd, "--world", str(bad))
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert lines[0].startswith(f"octo-sitl {cmd[0]}: error: ") and msg in lines[0]
    assert not (tmp_path / "stack").exists() and not (tmp_path / "px4").exists()


# ---------------------------------------------------------------------------- in process


def test_default_world_changes_nothing(tmp_path):
    """No --world, --world outdoor and --world room (the paper's flight stays 3 m from its
    walls) give byte-identical logs; the room run also draws world.png."""
    logs = {}
    for w in (None, "outdoor", "room"):
        out = tmp_path / str(w)
        r = cli("fly", "--duration", "8", "--out", str(out),
                *(["--no-figures"] if w != "room" else []), *(["--world", w] if w else []))
        assert r.returncode == 0, r.stderr
        logs[w] = (out / "log.csv").read_bytes()
    assert logs[None] == logs["outdoor"] == logs["room"]
    assert (tmp_path / "room" / "world.png").stat().st_size > 10_000
    run = json.loads((tmp_path / "room" / "metrics.json").read_text())["run"]
    assert run["world"] == "room" and run["world_contacts"] == 0
    assert run["positioning"] == ["mocap"]
    assert "world" not in json.loads((tmp_path / "None" / "metrics.json").read_text())["run"]


def test_wall_hit_at_3_m_s_is_a_crash(tmp_path):
    """Take off to 1 m, then x 0 -> 3.2 m in a 2 s quintic: its peak speed, 1.875 x 3.2 / 2 =
    3.0 m/s, falls at x = 1.6 m, where the hull meets the wall (face at 1.6 + hull radius)."""
    wf = tmp_path / "wall.yaml"
    wf.write_text(yaml.safe_dump(wall_world(1.6 + HULL)))
    sf = tmp_path / "scenario.yaml"
    sf.write_text(yaml.safe_dump({
        "name": "into the wall", "duration_s": 7.0,
        "initial": {"x": 0.0, "y": 0.0, "z": 0.0, "psi": 0.0}, "profile": "smooth",
        "transition_s": 2.0, "changes": [{"t_s": 0.0, "z": -1.0}, {"t_s": 3.0, "x": 3.2}],
        "disturbance": {"amplitude_N_m": 4.0, "peak_time_s": 9.0, "width_s": 1.0,
                        "placement": "off"}}))
    out = tmp_path / "run"
    r = cli("fly", "--world", str(wf), "--scenario", str(sf), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "CRASHED at t =" in r.stdout and "the hull hit wall 'target'" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"]["crashed"] is True
    assert 3.5 < m["outcome"]["crash_time"] < 4.8
    assert "wall 'target'" in m["outcome"]["crash_reason"]
    run = m["run"]
    assert run["world_contacts"] == 1 and run["last_contact"] == "wall 'target'"
    assert 2.5 < run["max_contact_speed_m_s"] < 3.5  # above the crash speed, 2 m/s
    log = FlightLog.read_csv(out / "log.csv")
    assert log["x"].max() <= 1.6 + 1e-3  # the hull never went through the wall
    assert log["t"][-1] == pytest.approx(m["outcome"]["crash_time"], abs=2e-3)
    assert (out / "world.png").is_file()


def test_wall_touch_at_0_3_m_s_is_a_contact_and_slides():
    """x 0 -> 0.32 m in 2 s (peak 0.3 m/s at x = 0.16 m, where the wall stops the hull), then
    y 0 -> 1 m along the wall: a contact, not a crash; the vehicle stays at the wall and
    slides along it."""
    world = parse_world(wall_world(0.16 + HULL), "test")
    sc = scenario([(0.0, "z", -1.0), (3.0, "x", 0.32), (6.0, "y", 1.0)], 10.0)
    res = fly(AF, sc, FlightConfig(world=world))
    assert res.crash_time is None
    assert res.contacts >= 1 and res.last_contact == "wall 'target'"
    assert 3.5 < res.first_contact_time < 5.0
    assert 0.15 < res.max_contact_speed < 0.45
    log = res.log
    assert log["x"].max() <= 0.16 + 1e-3
    late = log["t"] > 8.5
    assert np.all(log["x"][late] > 0.15)  # pressed against it (the reference is behind it)
    assert log["y"][-1] == pytest.approx(1.0, abs=0.05)  # and slid along it


def test_pipe_inner_wall_is_hit_flying_sideways():
    """In the built-in pipe (axis 0.5 m above the floor, radius 0.75 m): climb to the axis,
    then fly east 1 m: the hull meets the inner wall at 0.75 - hull radius from the axis."""
    pipe = load_world("pipe")
    sc = scenario([(0.0, "z", -0.5), (3.0, "y", 1.0)], 7.0)
    res = fly(AF, sc, FlightConfig(world=pipe))
    assert res.contacts >= 1 and res.last_contact == "pipe 'main'"
    assert 3.5 < res.first_contact_time < 5.5
    rho = np.hypot(res.log["y"], res.log["z"] + 0.5)
    assert rho.max() <= 0.75 - HULL + 1e-3
    assert rho.max() > 0.75 - HULL - 0.01  # it did reach the wall


def test_ceiling_and_yawed_wall():
    """The room's ceiling (3 m) stops a climb to 3.5 m at 3 m minus the hull radius; a wall
    yawed 45 deg (its face normal pointing south-west) stops a flight north and the vehicle,
    still pushed north by its reference, slides along the face."""
    res = fly(AF, scenario([(0.0, "z", -3.5)], 5.0), FlightConfig(world=load_world("room")))
    assert res.contacts >= 1 and res.last_contact == "the ceiling"
    assert -res.log["z"].max() < 0.1 and res.log["z"].min() >= -(3.0 - HULL) - 1e-3
    assert res.log["z"][-1] < -(3.0 - HULL) + 0.01  # held against it
    c = math.cos(math.radians(45.0))
    world = parse_world({"positioning": "gps", "floor": {"height_m": 0.0}, "walls": [
        {"name": "slant", "centre_m": [1.0, 0.0, -2.0], "size_m": [0.2, 6.0, 4.0],
         "yaw_deg": 45.0}]}, "test")
    res = fly(AF, scenario([(0.0, "z", -1.0), (3.0, "x", 1.5)], 9.0), FlightConfig(world=world))
    assert res.contacts >= 1 and res.last_contact == "wall 'slant'"
    log = res.log
    gap = -((log["x"] - 1.0) * c + log["y"] * c) - 0.1  # hull centre to the face, m
    assert gap.min() >= HULL - 1e-3
    # one contact, never left: the hull slid north-west along the face and back (the
    # reference pulls both ways; at the end the x and y tilts both saturate and hold it)
    assert res.contacts == 1 and gap[-1] < HULL + 2e-3
    assert log["y"].min() < -0.3 and log["x"].max() > 1.0


def test_accelerometer_feels_the_wall_it_is_pressed_against():
    """Tilted 10 deg toward a wall it touches, on hover thrust: the wall stops it, so the
    truth acceleration is zero and the accelerometer (specific force) reads -g straight up in
    the world, as at rest on the ground; the thrust's pull into the wall, g tan 10 deg =
    1.73 m/s^2, is cancelled by the wall's reaction (physics/collision.py P_CONTACT_NORMAL).
    Before, the accelerometer read that phantom 1.73 m/s^2, and an estimator on optical flow
    integrated it into metres of position error while the hull stood at a pipe's wall."""
    from octo_sitl.physics import dynamics as dyn
    from octo_sitl.physics.plant import PhysicsModel, Plant, initial_state

    face = 0.5
    world = parse_world(wall_world(face), "test")
    tilt = math.radians(10.0)
    s = initial_state((face - HULL, 0.0, -1.0))
    dyn.quat_from_euler(0.0, -tilt, 0.0, s[dyn.QUAT:dyn.QUAT + 4])  # nose down: thrust north
    w = math.sqrt(AF.mass * AF.gravity / math.cos(tilt) / (8 * AF.thrust_coefficient))
    s[dyn.ROTOR:dyn.ROTOR + 8] = w
    plant = Plant(AF, PhysicsModel.build(AF, world=world), physics_rate=1000.0, state=s)
    plant.step(np.full(8, w), 0.5)
    st = plant.snapshot()
    assert plant.contacts == 1 and not plant.crashed
    assert st.position[0] == pytest.approx(face - HULL, abs=1e-3)  # held at the wall
    assert abs(st.velocity[0]) < 1e-9 and abs(st.velocity[2]) < 0.05
    qw, qx, qy, qz = st.quaternion  # body FRD -> world NED
    rot = np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
        [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
        [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])
    f_world = rot @ st.specific_force
    assert abs(f_world[0]) < 0.01, f_world  # no pull into the wall (was 1.73 m/s^2)
    assert f_world[2] == pytest.approx(-AF.gravity, abs=0.05)
    # Away from the wall the same attitude accelerates north at g tan 10 deg, and the
    # accelerometer says so.
    s[dyn.POS] = face - HULL - 1.0
    free = Plant(AF, PhysicsModel.build(AF, world=world), physics_rate=1000.0, state=s)
    free.step(np.full(8, w), 0.05)
    fs = free.snapshot()
    assert free.contacts == 0
    assert (rot @ fs.specific_force)[0] == pytest.approx(AF.gravity * math.tan(tilt), rel=0.02)


# ---------------------------------------------------------------------------- the plant


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _connect(port: int, proc: subprocess.Popen) -> FakePX4:
    deadline = time.monotonic() + 120
    while True:
        try:
            return FakePX4(port)
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.05)  # like PX4: retry until the simulator listens


@pytest.mark.parametrize("speed,kind", [(3.0, "crash"), (0.3, "contact")])
def test_plant_process_reports_wall_crash_and_contact(tmp_path, speed, kind):
    """`octo-sitl plant --world FILE` over TCP, answered by a PX4-like lockstep client with a
    constant 1 % above-hover command: the vehicle lifts off slowly and a constant force
    (--wind, N) pushes it north into a wall `gap` m ahead, where it arrives at
    sqrt(2 F/m gap) = `speed` m/s. The plant reports a crash or a contact, simulates on to the
    end of its --duration, exits 0 and frees its port."""
    gap = 2.0 if speed > 1 else 0.5
    force = AF.mass * speed**2 / (2.0 * gap)
    wf = tmp_path / "wall.yaml"
    wf.write_text(yaml.safe_dump(wall_world(gap + HULL)))
    port = _free_port()
    duration = math.sqrt(2.0 * gap * AF.mass / force) + 1.5  # s of sim time
    cmd = [sys.executable, "-m", "octo_sitl.cli", "plant", "--port", str(port), "--once",
           "--duration", f"{duration:.3f}", "--log-dir", str(tmp_path), "--no-noise",
           "--boot-wait", "10", "--speed", "0", "--world", str(wf),
           "--wind", f"{force:.6f}", "0", "0"]
    proc = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True)
    amap = ActuatorMap.from_airframe(AF)
    controls = [amap.control(AF.hover_rotor_speed * 1.01)] * 8
    try:
        c = _connect(port, proc)
        c.handshake()
        n = 0
        with pytest.raises((ConnectionError, TimeoutError)):
            while True:  # until the plant closes the link at --duration
                c.answer(c.next_step(timeout=TIMEOUT), controls, ARMED)
                n += 1
        c.close()
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert n >= duration / 0.004 - 2  # it kept simulating after the hit
    events = (tmp_path / "events.log").read_text()
    assert "world 'wall'" in events
    log = FlightLog.read_csv(tmp_path / "log.csv")
    assert log["x"].max() <= gap + 2e-3  # stopped at the wall
    assert log["x"][-1] > gap - 0.01  # and stays against it
    lines = [ln for ln in events.splitlines() if " crash: " in ln or " contact: " in ln]
    assert len(lines) == 1, events
    if kind == "crash":
        assert "crash: crash 1: the hull hit wall 'target' at" in lines[0]
        hit = float(lines[0].split(" at ")[1].split(" m/s")[0])
    else:
        assert "contact: contact 1: the hull touched wall 'target' at" in lines[0]
        assert "slides" in lines[0]
        hit = float(lines[0].split(" at ")[1].split(" m/s")[0])
    assert hit == pytest.approx(speed, rel=0.15)
    with socket.socket() as s:  # nothing listens on the port any more (TIME_WAIT may stay:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # Linux refuses this bind
        s.bind(("127.0.0.1", port))  # while any socket listens there)
        s.listen(1)
