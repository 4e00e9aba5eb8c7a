"""Our autopilot on optical flow + range (issue 14; octo_sitl/autopilot/flow_fusion.py,
docs/positioning.md "Our autopilot on flow"), as PX4 v1.15's EKF2 fuses them:
src/modules/ekf2/EKF/aid_sources/optical_flow/optical_flow_control.cpp (quality, magnitude,
tilt and distance checks, the gyro compensation calcOptFlowBodyRateComp, start / stop /
timeout), src/modules/ekf2/EKF2.cpp UpdateFlowSample (the sign reversal, the midpoint stamp),
src/modules/ekf2/EKF/aid_sources/range_finder/range_height_control.cpp (the range as height),
src/modules/ekf2/EKF/ekf_helper.cpp updateHorizontalDeadReckoningstatus (EKF2_NOAID_TOUT).
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from real_px4 import OurSitl, px4_instance
from room_vehicle import RoomVehicle
from test_real_px4_flight import read_log

from octo_sitl.autopilot.estimator import Estimator
from octo_sitl.autopilot.flow_fusion import FlowSettings, flow_noise
from octo_sitl.autopilot.ins import X_CA
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.physics.optical_flow import FlowSample
from octo_sitl.physics.rangefinder import RangeConfig, RangeSample
from octo_sitl.physics.sensors import SensorSample
from octo_sitl.px4.airframe_files import ours_flow_params

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

STEP_US = 4000
FLOW_US = 20000


def _imu(t: int, gx: float = 0.0, ay: float = 0.0) -> SensorSample:
    return SensorSample(t, (0.0, ay, -9.80665), (gx, 0.0, 0.0), (2.1e-5, 0.0, 4.3e-5),
                        95460.0, 488.0, 288.15, True, t % 20000 == 0)


def _hover(est: Estimator, t0: int, seconds: float, quality: int = 255, *, vy: float = 0.0,
           p: float = 0.0, sensor_gyro: bool = True, d: float = 0.5, gx: float = 0.0,
           ay: float = 0.0) -> int:
    """Feed `seconds` of IMU at rest (250 Hz), flow at 50 Hz and the downward range at 20 Hz:
    the camera sees a body velocity vy (m/s) at d m and a roll rate p (rad/s) the IMU does
    not show (the sensor's own gyro does, unless `sensor_gyro` is False: NaN); the IMU's
    gyro reads gx (rad/s, a bias) and its accelerometer ay (m/s^2, a bias)."""
    t = t0
    for _ in range(round(seconds * 1e6 / STEP_US)):
        t += STEP_US
        flow = rng = None
        if t % FLOW_US == 0:
            T = FLOW_US * 1e-6
            g = (p * T, 0.0, 0.0) if sensor_gyro else (math.nan, math.nan, math.nan)
            flow = FlowSample(t, FLOW_US, ((p - vy / d) * T, 0.0), g, d, quality)
        if t % 50000 == 0:
            rng = RangeSample(t, 0, 25, d, RangeConfig())
        if flow or rng:
            est.queue_flow(flow, rng)
        est.update(_imu(t, gx, ay), None)
    return t


def _estimator(**kw) -> Estimator:
    est = Estimator()
    est.flow.settings = FlowSettings(of_ctrl=1, **kw)
    est.flow.in_air = True
    return est


def test_flow_starts_reports_a_position_and_is_lost_after_noaid_tout():
    """EKF2_OF_CTRL 1, good flow and a range: the fusion starts after 10 samples (no other
    horizontal aiding: the velocity is reset to the flow's) and the local position is valid
    without GPS or vision. Flow at quality 0 in the air (below EKF2_OF_QMIN 1; a texture-less
    stretch) is not fused; the position stays valid for EKF2_NOAID_TOUT (5 s of inertial dead
    reckoning) and is then invalid, and the fusion stops (optical_flow_control.cpp: not
    is_quality_good, timed out -> stopFlowFusion; PX4's commander then fails over as for a lost
    vision, `failsafe.position_loss`: "No position estimate (flow lost)"). Good flow again
    restarts it, 2 s after the last fusion at the earliest. EKF2_OF_CTRL 0: never fused."""
    est = _estimator()
    t = _hover(est, 0, 0.1)
    assert not est.position_valid and not est.flow.active  # 5 samples: not yet
    t = _hover(est, t, 0.5)
    assert est.flow.active and est.flow.starts == 1 and est.position_valid
    fused = est.flow.fused
    t = _hover(est, t, 4.9, quality=0)
    assert est.flow.fused == fused and est.flow.rejected >= 240
    assert est.position_valid  # dead reckoning, within EKF2_NOAID_TOUT
    t = _hover(est, t, 0.3, quality=0)
    assert not est.position_valid and not est.flow.active
    t = _hover(est, t, 1.0)
    assert est.flow.active and est.flow.starts == 2 and est.position_valid
    assert est.flow.innovation < 0.05
    off = Estimator()
    _hover(off, 0, 1.0)
    assert not off.flow.active and not off.position_valid


def test_flow_quality_minimum_in_the_air_and_on_the_ground():
    """EKF2_OF_QMIN applies in the air, EKF2_OF_QMIN_GND on the ground: quality 50 starts
    the fusion on the ground (QMIN_GND 0) but not in the air with EKF2_OF_QMIN 100. The
    noise (EKF2_OF_N_MIN at 255, EKF2_OF_N_MAX at QMIN, calcOptFlowMeasVar) sets the gain."""
    air = _estimator(qmin=100)
    _hover(air, 0, 1.0, quality=50)
    assert not air.flow.active
    ground = _estimator(qmin=100)
    ground.flow.in_air = False
    _hover(ground, 0, 1.0, quality=50)
    assert ground.flow.active and ground.position_valid
    s = FlowSettings()
    assert flow_noise(s, 255) == pytest.approx(0.15)
    assert flow_noise(s, 1) == pytest.approx(0.5)
    assert 0.15 < flow_noise(s, 128) < 0.5


def test_flow_gyro_compensation_and_velocity_sign():
    """The camera rolls at 0.5 rad/s that the IMU does not see (its rate is the estimate's):
    with the sensor's gyro integrals (EKF2_OF_GYR_SRC 0, auto) the rotation is removed and the
    velocity stays 0; without them (NaN: the IMU's rate is used) the uncompensated rotation
    reads as a velocity, 0.5 rad/s x 0.5 m = 0.25 m/s to the west (EKF2's flow sign: a
    positive LOS rate about x is a motion along -y). A real eastward motion of 0.2 m/s is
    estimated as such (the body's y is east at heading 0)."""
    est = _estimator()
    _hover(est, 0, 1.0, p=0.5)
    assert abs(est.velocity[1]) < 0.02, est.velocity
    imu = _estimator()
    _hover(imu, 0, 1.0, p=0.5, sensor_gyro=False)
    assert imu.velocity[1] == pytest.approx(-0.25, abs=0.03), imu.velocity
    east = _estimator()
    _hover(east, 0, 1.0, vy=0.2)
    psi = east.euler[2]
    assert east.velocity[1] * math.cos(psi) == pytest.approx(0.2, abs=0.03), east.velocity


def test_flow_learns_an_acceleration_correction_and_the_gyro_bias_at_rest():
    """EKF2 estimates the accelerometer's delta-velocity bias from every velocity aiding
    source, flow included (src/modules/ekf2/EKF/covariance.cpp predicts the bias states,
    optical_flow_fusion.cpp's gain reaches them through the covariances): a constant 0.08
    m/s^2 along y that the tilt does not explain (the attitude filter's gyro bias error
    tilts the estimate away from the specific force) ends in the acceleration correction,
    and the velocity follows the flow with no steady error (without the correction: 22 mm/s
    that the position integrates). The zero-gyro update
    (zero_gyro_update.cpp: at rest, the gyro averaged over 0.2 s observes its bias) learns a
    2 mrad/s gyro bias in 2 s on the ground, and only where the land detector says landed
    (`flow.in_air` False; None, never told, or True: the slow attitude-filter learning only)."""
    est = _estimator()
    _hover(est, 0, 8.0, gx=2e-3)  # in the air: the attitude filter tilts the estimate
    tilt = est.euler[0]
    assert abs(tilt) > 1e-3  # 2 mrad/s / EST_ACC_GAIN 0.4: ~0.3 deg of roll
    assert abs(est.velocity[1]) < 0.005, est.velocity
    assert est.x[X_CA + 1] == pytest.approx(-9.80665 * math.sin(tilt), abs=0.01)
    plain = _estimator()
    plain.flow.accel_gain = 0.0  # without it: 22 mm/s
    _hover(plain, 0, 8.0, gx=2e-3)
    assert abs(plain.velocity[1]) > 0.01, plain.velocity
    # a true accelerometer bias at rest is the tilt's (the attitude filter aligns with the
    # specific force), not the correction's
    biased = _estimator()
    _hover(biased, 0, 8.0, ay=0.08)
    assert biased.euler[0] == pytest.approx(-0.08 / 9.80665, abs=2e-4)
    assert abs(biased.x[X_CA + 1]) < 0.005 and abs(biased.velocity[1]) < 0.005
    ground = _estimator()
    ground.flow.in_air = False
    _hover(ground, 0, 2.0, gx=2e-3)
    assert ground.gyro_bias[0] == pytest.approx(2e-3, abs=1e-4)
    assert ground.zero_gyro.windows >= 4  # the windows of the last 1 s wait
    for told in (None, True):
        other = _estimator()
        other.flow.in_air = told
        _hover(other, 0, 2.0, gx=2e-3)
        assert other.zero_gyro.windows == 0 and other.gyro_bias[0] < 1e-3


def test_range_is_the_height_where_hgt_ref_is_range():
    """EKF2_HGT_REF 2: the range finder is the height reference (the barometer only keeps its
    reference): 1.2 m of range gives z -1.2 m although the barometer reads the ground."""
    est = _estimator(hgt_ref=2)
    _hover(est, 0, 6.0, d=1.2)
    assert est.position[2] == pytest.approx(-1.2, abs=0.05), est.position
    baro = _estimator(hgt_ref=0, rng_ctrl=0)
    _hover(baro, 0, 6.0, d=1.2)
    assert abs(baro.position[2]) < 0.1, baro.position


ALT = 0.5  # m, the pipe's axis
RUN_M = 3.0


def test_our_autopilot_flies_the_pipe_on_flow(tmp_path):
    """`plant --world pipe --speed 0` (HIL_OPTICAL_FLOW, DISTANCE_SENSOR, no GPS) with our
    autopilot on PX4's flow settings (`ours_flow_params`: EKF2_OF_CTRL 1, EKF2_RNG_CTRL 1,
    EKF2_HGT_REF 0, EKF2_GPS_CTRL 0, SYS_HAS_GPS 0; MPC_XY_VEL_MAX 1 m/s for the issue's
    speed: ours does not honour DO_REPOSITION's ground speed), flown as tools/px4_pipe_flow.py
    flies PX4, shorter: LOCAL_POSITION_NED before the origin (a flow position), no GPS fix,
    origin, arm, take off to 0.5 m, Hold, DO_REPOSITION 3 m along the axis and back, land,
    disarm; no crash. Issue 14: the truth's lateral error over the two legs <= 15 cm RMS and
    no contact with the pipe (measured 5.2-5.8 cm: docs/positioning.md; PX4 on the 10 m
    flight, test_real_px4_pipe.py, 3.9-17.6 cm). It was 30 cm before the zero-gyro update
    on the ground (src/modules/ekf2/EKF/zero_gyro_update.cpp) and the acceleration
    correction from the flow's velocity innovations (EKF2's delta-velocity bias)."""
    run = tmp_path / "run"
    run.mkdir()
    params = {**ours_flow_params(load_airframe()), "MPC_XY_VEL_MAX": 1.0}
    (run / "params.json").write_text(json.dumps(params))
    with px4_instance() as n, OurSitl(run, n, plant_args=["--world", "pipe",
                                                          "--speed", "0"]) as sitl:
        v = RoomVehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=300) is not None, sitl.tail()
            v.wait(lambda: v.local_count > 10, "LOCAL_POSITION_NED")
            assert v.global_count == 0
            v.conn.mav.param_set_send(v.conn.target_system, 1, b"MIS_TAKEOFF_ALT", ALT,
                                      mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            v.take_off_to_hold(ALT)
            t0 = v.t
            v.wait(lambda: v.t > t0 + 1.0, "1 s of Hold")
            marks = v.legs_along_x((RUN_M, 0.0), ALT, tol=0.2)
            v.command(mavutil.mavlink.MAV_CMD_NAV_LAND)
            v.wait(lambda: not v.armed, "landing and disarming", 300.0)
        finally:
            v.close()
        codes = sitl.stop()
    assert codes == [0, 0], sitl.tail()
    assert all(f <= 1 for f in v.gps_fix), set(v.gps_fix)
    texts = [s for _, s in v.texts]
    assert not any("No position estimate" in s for s in texts), texts
    log = read_log(run / "plant" / "log.csv")
    t = log["time_usec"] * 1e-6
    w = (t >= marks[f"go {RUN_M:g}"]) & (t <= marks["at 0"])
    y, z, x = log["y"][w], log["z"][w], log["x"][w]
    rms = float(np.sqrt(np.mean(y * y)))
    events = (run / "plant" / "events.log").read_text()
    contacts = [ln for ln in events.splitlines() if " contact: " in ln]
    print(f"\nours in the pipe on flow + range: {RUN_M:g} m out in "
          f"{marks[f'at {RUN_M:g}'] - marks[f'go {RUN_M:g}']:.1f} s, back in "
          f"{marks['at 0'] - marks['go 0']:.1f} s; truth lateral RMS {rms * 100:.1f} cm, max "
          f"{np.abs(y).max() * 100:.1f} cm; height mean {-z.mean():.3f} m; north max "
          f"{x.max():.2f} m; contacts {len(contacts)}")
    assert " crash: " not in events
    assert x.max() > RUN_M - 0.6
    assert abs(-z.mean() - ALT) < 0.1
    assert rms <= 0.15, f"truth lateral RMS {rms * 100:.1f} cm (issue 14: <= 15 cm)"
    assert contacts == []


def test_link_takes_flow_and_the_downward_range_and_counts_bad_ones():
    """The autopilot's simulator link against a bare simulator socket: HIL_OPTICAL_FLOW and
    the downward DISTANCE_SENSOR ride with the next HIL_SENSOR, stamped with the previous
    HIL_SENSOR's time (PX4's simulator_mavlink stamps them on receipt,
    SimulatorMavlink.cpp handle_message_optical_flow / handle_message_distance_sensor);
    the other orientations are counted, not taken (EKF2 fuses a downward range only);
    "no object" (max + 1 cm, signal quality 1) is a reading without a distance; a negative
    integration time or crossed range limits are bad frames, never a crash."""
    from octo_sitl.mavlink.autopilot_link import AutopilotLink
    from octo_sitl.mavlink.simulator_link import (
        SimulatorServer,
        distance_sensor_values,
        hil_optical_flow_values,
        hil_sensor_message,
    )

    def dist(r: RangeSample) -> mavutil.mavlink.MAVLink_distance_sensor_message:
        v = distance_sensor_values(r)
        return mavutil.mavlink.MAVLink_distance_sensor_message(*v[:10], list(v[10]), v[11])

    flow = FlowSample(0, 20000, (0.01, -0.02), (0.001, 0.002, 0.003), 0.5, 200)
    bad_flow = mavutil.mavlink.MAVLink_hil_optical_flow_message(
        *hil_optical_flow_values(flow))
    bad_flow.integration_time_us = 0  # fine: a zero interval is dropped by the fusion
    down = RangeSample(0, 0, 25, 0.52, RangeConfig())
    up = RangeSample(0, 1, 24, 0.98, RangeConfig())
    none = RangeSample(0, 0, 25, None, RangeConfig())
    crossed = dist(down)
    crossed.min_distance, crossed.max_distance = 800, 5
    server = SimulatorServer("127.0.0.1", 0)
    link = AutopilotLink("127.0.0.1", server.port)
    try:
        assert link.connect(10.0)
        conn = server.accept(10.0)
        assert conn is not None
        pack = conn.pack
        data = (pack(mavutil.mavlink.MAVLink_hil_optical_flow_message(
                    *hil_optical_flow_values(flow)))  # before any HIL_SENSOR: no stamp
                + pack(hil_sensor_message(_imu(4000)))
                + pack(mavutil.mavlink.MAVLink_hil_optical_flow_message(
                    *hil_optical_flow_values(flow)))
                + pack(dist(up)) + pack(dist(down))
                + pack(hil_sensor_message(_imu(8000)))
                + pack(dist(none)) + pack(crossed) + pack(bad_flow)
                + pack(hil_sensor_message(_imu(12000))))
        conn.send(data)
        steps = [link.next_step(10.0) for _ in range(3)]
        assert [s.sensor.time_usec for s in steps] == [4000, 8000, 12000]
        assert steps[0].flow is None and steps[0].range_down is None
        f, r = steps[1].flow, steps[1].range_down
        assert f is not None and f.time_usec == 4000 and f.quality == 200
        assert f.flow == pytest.approx((0.01, -0.02)) and f.integration_us == 20000
        assert f.gyro == pytest.approx((0.001, 0.002, 0.003)) and f.distance == 0.5
        assert r is not None and r.time_usec == 4000 and r.distance == pytest.approx(0.52)
        assert steps[2].range_down is not None and steps[2].range_down.distance is None
        assert steps[2].flow is not None and steps[2].flow.integration_us == 0
        assert link.stats.flow == 2 and link.stats.ranges == 2
        assert link.stats.other["DISTANCE_SENSOR"] == 1 and link.stats.bad_frames == 1
    finally:
        link.close()
        server.close()
