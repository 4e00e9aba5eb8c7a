"""Positioning without GPS on the simulator link (docs/positioning.md): the plant in a world
with motion capture sends ODOMETRY and no HIL_GPS; `airframe px4 --positioning` writes the
EKF2 settings for it.

PX4 v1.15's simulator_mavlink (src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp,
handle_message_odometry) reads ODOMETRY's position when finite in frame_id MAV_FRAME_LOCAL_NED
/ LOCAL_FRD (copied) or LOCAL_ENU / LOCAL_FLU (rotated), the quaternion when finite, the
velocity in child_frame_id BODY_FRD (or a local frame), the variances from the covariance
diagonals (pose 0, 6, 11, 15, 18, 20; velocity 0, 6, 11) unless the estimator is NAIVE, stamps
it with hrt_absolute_time() on receipt, and publishes estimator types UNKNOWN, NAIVE, VISION and
VIO to vehicle_visual_odometry and MOCAP to vehicle_mocap_odometry; EKF2 v1.15 subscribes to
vehicle_visual_odometry only (src/modules/ekf2/EKF2.hpp, _ev_odom_sub), hence the plant's
default estimator type VISION.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from px4_helpers import running_plant

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.physics.mocap import MocapConfig
from octo_sitl.physics.world import load_world
from octo_sitl.px4.airframe_files import airframe_files, parse_params, positioning_for_world
from octo_sitl.sim.plant_runner import PlantConfig

REPO = Path(__file__).resolve().parents[1]
AF = load_airframe()


def _fly(config: PlantConfig, n: int):
    """n lockstep steps of a client answering with zero controls; (steps, events)."""
    with running_plant(config) as plant:
        c = plant.connect()
        c.handshake()
        steps = c.run(n)
        c.close()
        assert plant.events.wait_for("session", 30.0)  # the session's end (mocap summary)
    return steps, list(plant.events.records)


def _odometry(steps):
    """(HIL_SENSOR time of the step it came with, ODOMETRY) pairs."""
    return [(s.sensor.time_usec, m) for s in steps for m in s.other
            if m.get_type() == "ODOMETRY"]


def test_room_sends_odometry_and_no_gps():
    """The room (mocap, no GPS): ODOMETRY at 100 Hz (4 s: 400 +- 1), frame_id LOCAL_FRD,
    child_frame_id BODY_FRD, estimator VISION, the covariance diagonals of the noise model
    (1 mm, 0.5 deg, 0.01 m/s), position within 5 sigma of the truth (the vehicle rests at the
    origin), a unit quaternion within 3 deg of level; no HIL_GPS at all. Each pose arrives
    with the HIL_SENSOR one step after its 12 ms delivered latency (10 ms rounded up to the
    4 ms grid), so that PX4, which stamps it on receipt with the previous step's clock, sees
    it 12 ms old."""
    steps, events = _fly(PlantConfig(world=load_world("room")), 1000)
    assert not any(s.gps for s in steps)
    odo = _odometry(steps)
    assert 399 <= len(odo) <= 401
    for sent, m in odo:
        assert m.frame_id == 20 and m.child_frame_id == 12  # MAV_FRAME_LOCAL_FRD, BODY_FRD
        assert m.estimator_type == 2  # MAV_ESTIMATOR_TYPE_VISION
        assert sent - m.time_usec == 16000  # 12 ms + the step PX4's clock lags
        assert m.pose_covariance[0] == pytest.approx(1e-6)
        assert m.pose_covariance[11] == pytest.approx(1e-6)
        assert m.pose_covariance[20] == pytest.approx(math.radians(0.5) ** 2, rel=1e-5)
        assert m.velocity_covariance[6] == pytest.approx(1e-4)
        assert abs(m.x) < 0.005 and abs(m.y) < 0.005 and abs(m.z) < 0.005
        assert math.isnan(m.rollspeed)
        q = np.array(m.q)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-5
        assert 2 * math.degrees(math.acos(min(1.0, abs(q[0])))) < 3.0
    xs = np.array([m.x for _, m in odo])
    assert 0.0005 < xs.std() < 0.0015  # the 1 mm noise
    world = [t for k, t, _ in events if k == "world"][0]
    assert "mocap: ODOMETRY (estimator vision) at 100 Hz" in world
    assert "no GPS: HIL_GPS not sent" in world
    summary = [t for k, t, _ in events if k == "mocap"][-1]
    assert summary.startswith("400 poses measured, 400 sent as ODOMETRY, 0 lost") or \
        summary.startswith("401 poses measured"), summary


def test_mocap_options_rate_latency_dropout_estimator():
    """--mocap-rate 50, latency 0 (sent one step after measured: PX4 stamps it on time),
    a dropout 1.0:1.5 s (no pose measured inside it; the events mark its start and end),
    estimator mocap (type 6)."""
    m = MocapConfig(rate_hz=50.0, latency_s=0.0, dropouts=((1.0, 1.5),), estimator="mocap")
    steps, events = _fly(PlantConfig(world=load_world("room"), mocap=m), 750)
    odo = _odometry(steps)
    times = np.array([m.time_usec for _, m in odo]) * 1e-6
    assert all(sent - m.time_usec == 4000 for sent, m in odo)
    assert all(m.estimator_type == 6 for _, m in odo)
    assert not np.any((times >= 1.0) & (times < 1.5))
    gaps = np.diff(times)
    assert np.max(gaps) == pytest.approx(0.52, abs=0.01)  # the dropout
    assert np.median(gaps) == pytest.approx(0.02, abs=0.0041)  # 50 Hz on the 4 ms grid
    marks = [(t, s) for k, t, s in events if k == "mocap"]
    assert marks[0][0].startswith("dropout: no motion-capture") and marks[0][1] == \
        pytest.approx(1.0, abs=0.0041)
    assert marks[1][0].startswith("dropout over") and marks[1][1] == pytest.approx(1.5,
                                                                                    abs=0.0041)


def test_outdoor_unchanged_gps_and_no_odometry():
    """No world (outdoor): HIL_GPS at 10 Hz as before, no ODOMETRY."""
    steps, _ = _fly(PlantConfig(), 500)
    assert sum(len(s.gps) for s in steps) >= 19  # 2 s at 10 Hz
    assert not _odometry(steps)


def test_airframe_positioning_files():
    """`positioning_for_world` picks gps outdoors, mocap in the room, flow in the pipe. The
    mocap .post file: no GPS (EKF2_GPS_CTRL 0, SYS_HAS_GPS 0), external vision position
    and yaw (EKF2_EV_CTRL 11, not velocity), vision height reference (EKF2_HGT_REF 3), no
    magnetometer heading (EKF2_MAG_TYPE 5), EKF2_EV_DELAY 12 ms (the delivered latency), noise
    lower bounds at PX4's minimums; the GPS file is the one committed in airframe/px4."""
    assert positioning_for_world(None) == "gps"
    assert positioning_for_world(load_world("outdoor")) == "gps"
    assert positioning_for_world(load_world("room")) == "mocap"
    assert positioning_for_world(load_world("pipe")) == "flow"
    gps = airframe_files(AF)
    for rel, text in gps.items():
        assert (REPO / "airframe" / "px4" / rel).read_text() == text, rel
    post = [k for k in gps if k.endswith(".post")][0]
    p = parse_params(airframe_files(AF, "mocap")[post])
    assert p["EKF2_GPS_CTRL"] == 0 and p["SYS_HAS_GPS"] == 0
    assert p["EKF2_EV_CTRL"] == 11 and p["EKF2_HGT_REF"] == 3 and p["EKF2_MAG_TYPE"] == 5
    assert p["EKF2_EV_DELAY"] == 12 and p["EKF2_EV_NOISE_MD"] == 0
    assert p["EKF2_EVP_NOISE"] == 0.01 and p["EKF2_EVA_NOISE"] == 0.05
    assert "EKF2_GPS_DELAY" not in p
    p = parse_params(airframe_files(AF, "mocap", MocapConfig(latency_s=0.03))[post])
    assert p["EKF2_EV_DELAY"] == 32
    f = parse_params(airframe_files(AF, "flow")[post])
    assert f["EKF2_OF_CTRL"] == 1 and f["EKF2_GPS_CTRL"] == 0 and f["EKF2_EV_CTRL"] == 0


@pytest.mark.parametrize("args,needle", [
    (["--mocap-dropout", "5"], "--mocap-dropout must be T0:T1"),
    (["--mocap-dropout", "3:2"], "--mocap-dropout must be T0:T1 with 0 <= T0 < T1"),
    (["--mocap-rate", "0"], "--mocap-rate must be in (0, 250]"),
    (["--mocap-noise", "a,b"], "--mocap-noise must be M,DEG"),
    (["--mocap-latency", "1"], "--mocap-latency must be in [0, 0.3]"),
])
def test_bad_mocap_options_one_line_exit_2(tmp_path, args, needle):
    """Bad motion-capture options: one line on stderr, exit 2, before anything listens."""
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "plant", "--world", "room",
                        "--port", "0", "--once", "--log-dir", str(tmp_path), *args],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr


def test_airframe_cli_positioning(tmp_path):
    """`octo-sitl airframe px4 --positioning mocap --out DIR` writes the mocap .post file."""
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "airframe", "px4",
                        "--positioning", "mocap", "--mocap-latency", "0.02", "--out",
                        str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    post = next(tmp_path.rglob("*.post")).read_text()
    assert "param set-default EKF2_EV_CTRL 11" in post
    assert "param set-default EKF2_EV_DELAY 20" in post


def test_companion_bad_ekf_origin_one_line_exit_2(tmp_path):
    """`companion --ekf-origin` malformed: one line naming the option, exit 2."""
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "companion", "--output",
                        "attitude", "--ekf-origin", "47.4,8.5", "--out", str(tmp_path / "c")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--ekf-origin expects LAT,LON,ALT" in lines[0], r.stderr


def test_ray_distances_against_the_room_and_the_pipe():
    """Rays cast against the built-in worlds (NED, m): in the room from 1 m above the centre,
    down 1 m to the floor, up 2 m to the 3 m ceiling, east 4 m to the inner face of the east
    wall (centre 4.1 m, 0.2 m thick), a yawed ray to the north wall at 4 / cos(30 deg); in the
    pipe (axis 0.5 m above the floor, radius 0.75 m) from the start point on the floor, up
    1.25 m to the shell, sideways sqrt(0.75^2 - 0.5^2) to it, along the axis to no surface."""
    from octo_sitl.physics.rangefinder import ray_distance

    room = load_world("room")
    assert ray_distance(room, (0, 0, -1), (0, 0, 1)) == pytest.approx(1.0)
    assert ray_distance(room, (0, 0, -1), (0, 0, -1)) == pytest.approx(2.0)
    assert ray_distance(room, (0, 0, -1), (0, 1, 0)) == pytest.approx(4.0)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    assert ray_distance(room, (0, 0, -1), (c, s, 0)) == pytest.approx(4.0 / c)
    pipe = load_world("pipe")
    assert ray_distance(pipe, (0, 0, -0.3), (0, 0, -1)) == pytest.approx(0.95)
    assert ray_distance(pipe, (0, 0, -0.5), (0, 1, 0)) == pytest.approx(0.75)
    assert ray_distance(pipe, (0, 0, 0), (0, -1, 0)) == pytest.approx(math.sqrt(0.75**2 - 0.25))
    assert ray_distance(pipe, (0, 0, -0.5), (1, 0, 0)) == math.inf


def test_pipe_sends_distance_sensors():
    """The pipe (flow + range, no GPS): DISTANCE_SENSOR from four lasers at 20 Hz (2 s: 40 per
    laser), ids 0-3 with PX4's orientations (down 25, up 24, right 2, left 6), covariance
    1 cm^2; at rest on the floor: up 1.25 m to the shell, right and left 0.56 m, down below its
    0.05 m minimum: "no object" (max + 1 cm, quality 1); HIL_OPTICAL_FLOW at 50 Hz (quality 0
    on the floor: nothing in focus); no HIL_GPS, no ODOMETRY."""
    steps, events = _fly(PlantConfig(world=load_world("pipe")), 500)
    assert not any(s.gps for s in steps) and not _odometry(steps)
    ds = [m for s in steps for m in s.other if m.get_type() == "DISTANCE_SENSOR"]
    by_id = {i: [m for m in ds if m.id == i] for i in range(4)}
    assert all(39 <= len(v) <= 41 for v in by_id.values()), {i: len(v) for i, v in by_id.items()}
    assert {i: v[0].orientation for i, v in by_id.items()} == {0: 25, 1: 24, 2: 2, 3: 6}
    side = math.sqrt(0.75**2 - 0.25) * 100
    for i, want in ((1, 125.0), (2, side), (3, side)):
        vals = np.array([m.current_distance for m in by_id[i]])
        assert abs(vals.mean() - want) < 1.5 and all(m.signal_quality == 100 for m in by_id[i])
    assert all(m.current_distance == 801 and m.signal_quality == 1 for m in by_id[0])
    assert all(m.covariance == 1 and m.min_distance == 5 and m.max_distance == 800 for m in ds)
    world = [t for k, t, _ in events if k == "world"][0]
    assert "range: DISTANCE_SENSOR down, up, right, left at 20 Hz" in world
    # optical flow, 50 Hz: on the floor the camera sees nothing in focus (below 0.08 m)
    of = [m for s in steps for m in s.other if m.get_type() == "HIL_OPTICAL_FLOW"]
    assert 98 <= len(of) <= 101, len(of)
    assert all(m.quality == 0 and m.distance == -1.0 and m.integration_time_us == 20000
               and abs(m.integrated_x) < 3e-3 and abs(m.integrated_xgyro) < 1e-3 for m in of)
    assert "flow: HIL_OPTICAL_FLOW at 50 Hz" in world and "not served yet" not in world


def test_optical_flow_model_signs_quality_and_rates():
    """physics/optical_flow.py against hand-computed integrals over one 20 ms interval, in
    the sensor's convention (MAVLink HIL_OPTICAL_FLOW: a right-handed rotation about X gives
    positive flow, a motion along +Y negative, along +X positive): level 1 m above the room's
    floor at 1 m/s north, integrated_y = v T / d = 0.02 rad; 0.5 m/s east, integrated_x =
    -0.01 rad; rolling at 0.5 rad/s at rest, flow = gyro = 0.01 rad (compensated 0). Quality
    255 looking straight down at rest, 255 (1 - 1/8) at 1 rad/s; 0 when rolled 80 deg outdoors
    (grazing view of the floor), 0 when the compensated flow exceeds 8 rad/s (0.1 m above the
    floor at 1 m/s: 10 rad/s), 0 with nothing within 10 m (the ray out of the pipe's open
    end)."""
    from octo_sitl.physics.optical_flow import OpticalFlowSensor
    from octo_sitl.physics.sensors import Truth

    room = load_world("room")

    def sample(truth: Truth, world=room):
        f = OpticalFlowSensor(world, step=0.004, noise=False)
        out = [f.step(t, truth) for t in range(0, 24000, 4000)]
        assert out[:5] == [None] * 5 and out[5] is not None
        return out[5]

    level = (1.0, 0.0, 0.0, 0.0)
    north = sample(Truth((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), level, (0.0, 0.0, 0.0),
                         (0.0, 0.0, -9.81)))
    assert north.integration_us == 20000 and north.distance == pytest.approx(1.0)
    assert north.flow == pytest.approx((0.0, 0.02))
    assert north.quality == round(255 * (1 - 1.0 / 8.0))  # 1 rad/s of the 8 rad/s blur limit
    east = sample(Truth((0.0, 0.0, -1.0), (0.0, 0.5, 0.0), level, (0.0, 0.0, 0.0),
                        (0.0, 0.0, -9.81)))
    assert east.flow == pytest.approx((-0.01, 0.0))
    roll = sample(Truth((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), level, (0.5, 0.0, 0.0),
                        (0.0, 0.0, -9.81)))
    assert roll.flow == pytest.approx((0.01, 0.0)) and roll.gyro == pytest.approx((0.01, 0, 0))
    assert roll.quality == 255  # straight down, no compensated flow
    a = math.radians(80.0)
    tilted = sample(Truth((0.0, 0.0, -1.0), (0.0, 0.0, 0.0),
                          (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0), (0.0, 0.0, 0.0),
                          (0.0, 0.0, -9.81)), load_world("outdoor"))
    assert tilted.distance == pytest.approx(1.0 / math.cos(a)) and tilted.quality == 0
    blur = sample(Truth((0.0, 0.0, -0.1), (1.0, 0.0, 0.0), level, (0.0, 0.0, 0.0),
                        (0.0, 0.0, -9.81)))
    assert blur.flow[1] == pytest.approx(0.2) and blur.quality == 0
    pitch_up = math.radians(90.0)  # the camera along north, out of the pipe's open end
    out = sample(Truth((0.0, 0.0, -0.5), (0.0, 0.0, 0.0),
                       (math.cos(pitch_up / 2), 0.0, math.sin(pitch_up / 2), 0.0),
                       (0.0, 0.0, 0.0), (0.0, 0.0, -9.81)), load_world("pipe"))
    assert out.distance == -1.0 and out.quality == 0
