"""`octo-sitl fly --vehicles N`: the in-process swarm (sim/swarm_loop.py), formations and the
planner check (sim/formation.py), swarm metrics and figures (report/swarm_report.py).

Flown at 250 Hz control with 20 ms motor lag (the airframe's px4_250hz gain set, chosen by
itself), physics at 1 kHz: the paper's 10 kHz is not needed to prove the swarm's behaviour and
would cost 40x the steps.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.gain_sets import select_gain_set
from octo_sitl.errors import ConfigError
from octo_sitl.log import FlightLog
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.formation import (
    check_separation,
    circle,
    default_circle_radius,
    default_min_separation,
    load_formation,
)
from octo_sitl.sim.loop import FlightConfig, fly
from octo_sitl.sim.swarm_loop import fly_swarm

REPO = Path(__file__).resolve().parents[1]
RATE = ["--control-rate", "250", "--motor-lag", "0.02"]
SWAP = """\
name: swap
slots:                       # two vehicles trade places at t = 8 s: through each other
  - {north_m: 0.0, east_m: -1.0, changes: [{t_s: 8.0, east_m: 1.0}]}
  - {north_m: 0.0, east_m: 1.0, changes: [{t_s: 8.0, east_m: -1.0}]}
"""


def cli(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "octo_sitl.cli", "fly", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_circle_of_four_tracks_its_slots_without_contact(tmp_path):
    """4 vehicles on the built-in circle (r 1 m) fly 15 s of the paper's path (take-off, +x,
    +y): each within 2.5 cm 3-D truth RMSE of its slot (measured 1.57 cm: x 1.07, y 0.83, z
    0.80 cm, the same for all four: identical manoeuvres at other offsets), separation never
    below the limit, no contact; per-vehicle run folders and swarm.json."""
    out = tmp_path / "run"
    r = cli("--vehicles", "4", *RATE, "--duration", "15", "--out", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "swarm.json").read_text())
    assert m["vehicles"] == 4 and m["contacts"] == 0 and m["collisions"] == []
    assert m["crashed_vehicles"] == 0
    rmse = [v["slot_rmse_m"]["3d"] for v in m["per_vehicle"]]
    assert max(rmse) < 0.025 and max(rmse) - min(rmse) < 1e-3, rmse
    limit = m["min_separation_limit_m"]
    assert limit == pytest.approx(default_min_separation(load_airframe().hull_radius))
    # On a circle of 1 m the neighbours stay sqrt(2) m apart (the slots do not move relative
    # to each other); the closest the vehicles come is within tracking error of that.
    assert limit < m["min_separation"]["distance_m"] == pytest.approx(2**0.5, abs=0.03)
    for i in range(4):
        log = FlightLog.read_csv(out / f"vehicle-{i}" / "log.csv")
        assert log["t"][-1] == pytest.approx(15.0 - 1 / 250)
        # Slot i sits at angle 2 pi i / 4 around the reference point (1 m north, 1 m east
        # of it at the end).
        ang = 2 * np.pi * i / 4
        assert log["x_ref"][-1] == pytest.approx(1.0 + np.cos(ang), abs=1e-9)
        assert log["y_ref"][-1] == pytest.approx(1.0 + np.sin(ang), abs=1e-9)
        assert (out / f"vehicle-{i}" / "log.ulg").stat().st_size > 0
        assert json.loads((out / f"vehicle-{i}" / "metrics.json").read_text())["run"][
            "vehicle"] == i


def test_swarm_figures(tmp_path):
    """swarm.png (top view of all trajectories) and swarm.gif (10 frames per second of sim
    time: 30 frames for 3 s), small."""
    out = tmp_path / "run"
    r = cli("--vehicles", "3", *RATE, "--duration", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert (out / "swarm.png").read_bytes()[:4] == b"\x89PNG"
    gif = (out / "swarm.gif").read_bytes()
    assert gif[:6] == b"GIF89a" and 5_000 < len(gif) < 500_000
    from PIL import Image

    with Image.open(out / "swarm.gif") as im:
        assert im.n_frames == 30


def test_same_seed_gives_identical_logs_and_each_vehicle_its_own_gusts(tmp_path):
    """Dryden gusts seeded per vehicle (seed + i): two runs with one seed write identical
    logs, and the two vehicles of a run fly different gusts."""
    opts = ["--vehicles", "2", *RATE, "--duration", "4", "--no-figures", "--wind-model",
            "dryden", "--gust-intensity", "moderate", "--seed", "7"]
    for name in ("a", "b"):
        r = cli(*opts, "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr

    def log(name: str, i: int) -> bytes:
        return (tmp_path / name / f"vehicle-{i}" / "log.csv").read_bytes()

    assert log("a", 0) == log("b", 0) and log("a", 1) == log("b", 1)
    v0, v1 = (FlightLog.read_csv(tmp_path / "a" / f"vehicle-{i}" / "log.csv") for i in (0, 1))
    # The same manoeuvre from other slots: without gusts the errors would be the same.
    e0, e1 = v0["x"] - v0["x_ref"], v1["x"] - v1["x_ref"]
    assert np.max(np.abs(e0 - e1)) > 1e-3
    m = json.loads((tmp_path / "a" / "vehicle-1" / "metrics.json").read_text())
    assert m["run"]["seed"] == 8


def test_formation_through_itself_is_refused_or_crashes_both(tmp_path):
    """A formation that swaps two vehicles' places: the planner refuses it before flight
    (exit 2, one line naming the slots and the time, no run folder); with the check off the
    hulls meet at about 3.7 m/s closing speed: a reported crash of both, never a silent
    overlap."""
    f = tmp_path / "swap.yaml"
    f.write_text(SWAP)
    out = tmp_path / "refused"
    r = cli("--vehicles", "2", "--formation", str(f), *RATE, "--duration", "10", "--out",
            str(out), "--no-figures")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "slots 0 and 1" in lines[0] and "t = 8." in lines[0], r.stderr
    assert "--no-separation-check" in lines[0]
    assert not out.exists()

    out = tmp_path / "flown"
    r = cli("--vehicles", "2", "--formation", str(f), *RATE, "--duration", "10", "--out",
            str(out), "--no-figures", "--no-separation-check")
    assert r.returncode == 0, r.stderr
    assert "COLLISION: vehicles 0 and 1" in r.stdout
    m = json.loads((out / "swarm.json").read_text())
    assert len(m["collisions"]) == 1 and m["collisions"][0]["pair"] == [0, 1]
    c = m["collisions"][0]
    assert 8.0 < c["t_s"] < 10.0 and c["speed_m_s"] > 2.0
    assert m["crashed_vehicles"] == 2
    for i, v in enumerate(m["per_vehicle"]):
        assert v["crash_time_s"] == pytest.approx(c["t_s"])
        assert f"collided with vehicle {1 - i}" in v["crash_reason"]
    # The hulls never stayed inside each other: at their closest they just touch.
    hull = load_airframe().hull_radius
    assert m["min_separation"]["distance_m"] > 2 * hull - 0.01


@pytest.mark.parametrize("text, msg", [
    ("slots: [", "not valid YAML"),
    ("slots: [{north_m: 1}]\nspeed: 3", "unknown key 'speed'"),
    ("slots: [{north_m: 1, up_m: 2}, {}]", "unknown key 'up_m'"),
    ("slots: [{north_m: 1}]", "1 slots for 2 vehicles"),
    ("slots: [{north_m: .nan}, {}]", "north_m must be a finite number"),
    ("circle_radius_m: -1", "circle_radius_m must be > 0"),
    ("slots: [{}, {changes: [{t_s: 1}]}]", "moves nothing"),
])
def test_broken_formation_files_are_one_line_errors(tmp_path, text, msg):
    f = tmp_path / "f.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=msg):
        load_formation(f, 2, 0.18)


def test_broken_formation_on_the_command_line_exits_2_with_one_line(tmp_path):
    f = tmp_path / "f.yaml"
    f.write_text("slots: [{north_m: 1}]\nspeed: 3\n")
    for args in (["--vehicles", "2", "--formation", str(f)], ["--vehicles", "0"],
                 ["--vehicles", "65"], ["--vehicles", "two"]):
        r = cli(*args, "--out", str(tmp_path / "x"), "--no-figures")
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
    assert not (tmp_path / "x").exists()


def test_one_vehicle_swarm_is_bitwise_fly():
    """The swarm kernel with one vehicle logs exactly what `fly` logs (the same kernels in the
    same order), here with Dryden gusts, gyro noise, a transport delay and a rotor loss so
    every per-vehicle path runs."""
    from octo_sitl.physics.faults import RotorFault

    airframe = load_airframe()
    _, airframe, _ = select_gain_set(airframe, 250.0, 0.02, None)
    scenario = load_scenario().with_options(duration=8.0)
    config = FlightConfig.at_rate(
        250.0, motor_time_constant=0.02, wind_model="dryden", gust_intensity="light",
        seed=3, gyro_noise_density=1e-4, noise_seed=5, extra_delay_steps=1,
        rotor_faults=(RotorFault(rotor=2, time=7.0),))
    single = fly(airframe, scenario, config)
    sep = default_min_separation(airframe.hull_radius)
    swarm = fly_swarm(airframe, scenario, circle(1, 0.0, sep), config)
    one = swarm.vehicles[0]
    assert one.log.columns == single.log.columns
    assert np.array_equal(one.log.data, single.log.data, equal_nan=True)
    assert one.detections == single.detections and one.detections
    assert one.control_steps == single.control_steps


def test_built_in_circle_keeps_its_separation_at_any_size():
    """The built-in circle's radius grows with N so neighbours stay 1.5 minimum separations
    apart (the planner passes it for N = 2..64)."""
    scenario = load_scenario()
    sep = default_min_separation(load_airframe().hull_radius)
    for n in (2, 8, 64):
        f = circle(n, default_circle_radius(n, sep), sep)
        assert check_separation(f, scenario).distance >= 1.5 * sep - 1e-9


def test_downwash_pushes_the_lower_vehicle_down(tmp_path):
    """Two slots 0.45 m apart sideways at 2 m and 1 m cruise altitude: with `downwash` the
    upper vehicle's wake (physics/swarm.py) pushes the lower one below its slot while the
    upper one flies bitwise as without (no wake reaches it from below). Measured: the lower
    one sinks at most 4.6 mm below its slot in the hover from 3 s (0.003 mm without)."""
    f = tmp_path / "stack.yaml"
    f.write_text("min_separation_m: 0.4\nslots:\n  - {east_m: 0.0, altitude_m: 2.0}\n"
                 "  - {east_m: 0.45, altitude_m: 1.0}\n")
    airframe = load_airframe()
    _, airframe, _ = select_gain_set(airframe, 250.0, 0.02, None)
    scenario = load_scenario().with_options(duration=5.0)
    formation = load_formation(f, 2, airframe.hull_radius)
    check_separation(formation, scenario)
    config = FlightConfig.at_rate(250.0, motor_time_constant=0.02)
    off, on = (fly_swarm(airframe, scenario, formation, config, downwash=d) for d in (False, True))
    assert np.array_equal(off.vehicles[0].log.data, on.vehicles[0].log.data, equal_nan=True)
    lo_off, lo_on = off.vehicles[1].log, on.vehicles[1].log
    hover = lo_on["t"] >= 3.0
    assert np.all(lo_off["z_ref"][hover] == pytest.approx(-1.0))
    dip_on = np.max(lo_on["z"][hover] - lo_on["z_ref"][hover])
    dip_off = np.max(lo_off["z"][hover] - lo_off["z_ref"][hover])
    assert dip_on > dip_off + 0.002, (dip_on, dip_off)
    assert on.contacts == () and not on.collisions
