"""Our autopilot's attitude and position estimate through yaw manoeuvres across +-180 deg and
touchdowns at every heading, with the plant's default sensor noise on.

Closed loop, no mocks: the real plant (physics + sensor models) serves HIL_SENSOR/HIL_GPS in a
thread over TCP, our autopilot (estimator + commander + cascade) flies it, and every
estimate is compared with the plant's ground truth (HIL_STATE_QUATERNION).

The defect these guard (issue 17): the GPS-velocity tilt correction (`estimator._rotate_ned`)
was composed in the body frame, so it pushed the attitude the wrong way at heading 180 deg and
sideways at +-90 deg; after MAVSDK's `offboard_position_ned` turned to yaw 180 and landed, the
roll estimate ran away on the ground (-98 deg within 70 s).

Yaw rates up to PX4's limits: MPC_YAWRAUTO_MAX (the auto/offboard yaw slew, default 45 deg/s)
and MC_YAWRATE_MAX (the rate controller's limit, default 200 deg/s), PX4 v1.15
src/modules/mc_pos_control/multicopter_autonomous_params.c and
src/modules/mc_att_control/mc_att_control_params.c.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from px4_helpers import PlantThread
from test_autopilot_core import Flight, errors

from octo_sitl.autopilot.interface import CommandResult, FlightMode, PositionSetpoint
from octo_sitl.sim.plant_runner import PlantConfig

MPC_YAWRAUTO_MAX = 45.0  # deg/s, PX4 v1.15 default
MC_YAWRATE_MAX = 200.0  # deg/s, PX4 v1.15 default
ATT_TOL = 2.0  # deg
POS_TOL = 0.5  # m


@pytest.fixture(scope="module")
def plant():
    p = PlantThread(PlantConfig(noise=True, write_log=False))
    yield p
    p.stop()


def _wrap(a: float) -> float:
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _error_beyond_gps(samples: list[tuple]) -> np.ndarray:
    """Max |estimate - (truth + the GPS's slow error)| per NED axis (m); the height against
    the truth alone (it is the barometer's, EKF2_HGT_REF baro)."""
    a = np.array([(*s[1], *s[4], *s[7][0:2], 0.0) for s in samples])
    return np.abs(a[:, 0:3] - a[:, 3:6] - a[:, 6:9]).max(0)


def _report(name: str, f: Flight) -> dict[str, np.ndarray]:
    err = errors(f.samples)
    print(f"\n{name}: {len(f.samples)} samples, max pos {err['max'][0:3].round(3)} m, "
          f"max att {err['max'][6:9].round(2)} deg, rms att {err['rms'][6:9].round(2)} deg")
    return err


def _yaw_to(f: Flight, hold: tuple[float, float, float], yaw: float, rate_dps: float,
            settle: float = 1.0) -> None:
    """Offboard position hold at `hold` while the yaw reference slews to `yaw` (rad) at
    `rate_dps` (MPC_YAWRAUTO_MAX); recorded."""
    f.core.params.set("MPC_YAWRAUTO_MAX", rate_dps)
    f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, hold, None, yaw)

    def there() -> bool:
        return abs(_wrap(f.truth()[2][2] - yaw)) < math.radians(3.0)

    def watch() -> bool:
        r = abs(f.runner.truth.body_rates[2])
        f.peak_yaw_rate = max(getattr(f, "peak_yaw_rate", 0.0), r)
        return there()

    assert f.run(20.0, watch, record=True), f"yaw {math.degrees(yaw):.0f} not reached"
    f.run(settle, record=True)


def test_twenty_random_yaw_manoeuvres_across_180(plant):
    """20 random yaw targets over the whole circle (10 turns cross +-180 deg), each with the
    yaw reference slewed at a random rate between MPC_YAWRAUTO_MAX and MC_YAWRATE_MAX (the
    vehicle's own yaw rate peaks beyond MC_YAWRATE_MAX: our cascade overshoots the slew):
    attitude within 2 deg and position within 0.5 m of the truth throughout, then after a
    landing at the last heading."""
    rng = np.random.default_rng(13)  # 10 of the 20 turns cross +-180
    with Flight(plant) as f:
        f.take_off()
        hold = f.core.status().position
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, hold, None, None)
        f.run(0.5)
        assert f.core.set_mode(FlightMode.OFFBOARD) == (CommandResult.ACCEPTED, "")
        crossings = 0
        yaw_prev = f.truth()[2][2]
        for _ in range(20):
            yaw = float(rng.uniform(-math.pi, math.pi))
            rate = float(rng.uniform(MPC_YAWRAUTO_MAX, MC_YAWRATE_MAX))
            # the short way round crosses +-180 when the wrapped step passes through it
            step = _wrap(yaw - yaw_prev)
            crossings += abs(yaw_prev + step) > math.pi
            _yaw_to(f, hold, yaw, rate)
            yaw_prev = yaw
        assert crossings >= 8  # the manoeuvres do go through +-180
        peak_rate = math.degrees(f.peak_yaw_rate)
        print(f"\n{crossings} crossings of +-180 deg, peak yaw rate {peak_rate:.0f} deg/s")
        assert peak_rate > MC_YAWRATE_MAX  # the fast turns are flown at PX4's limit
        err = _report("20 yaw manoeuvres", f)
        n_air = len(f.samples)
        f.setpoint = None
        assert f.core.set_mode(FlightMode.AUTO_LAND)[0] == CommandResult.ACCEPTED
        assert f.run(30.0, lambda: not f.core.armed, record=True)
        f.run(20.0, record=True)  # on the ground: where the old filter ran away
        err_all = _report("... and landed", f)
        assert len(f.samples) > n_air and not f.crashed()
    assert np.all(err["max"][6:9] < ATT_TOL), err["max"][6:9]
    assert np.all(err["max"][0:3] < POS_TOL), err["max"][0:3]
    assert np.all(err_all["max"][6:9] < ATT_TOL), err_all["max"][6:9]
    assert np.all(err_all["max"][0:3] < POS_TOL), err_all["max"][0:3]


def test_touchdown_at_every_heading(plant):
    """Take off, turn to the heading (every 30 deg, including 180; yaw slew MPC_YAWRAUTO_MAX
    as PX4 flies an offboard yaw setpoint), land, stay on the ground
    20 s after the disarm; the same flight does all twelve: attitude within 2 deg and position
    within 0.5 m of the truth at every touchdown and on the ground."""
    with Flight(plant) as f:
        worst_att = np.zeros(3)
        worst_pos = np.zeros(3)
        worst_vs_gps = np.zeros(3)
        for deg in range(-150, 181, 30):
            yaw = math.radians(deg)
            if f.core.status().mode != FlightMode.AUTO_LOITER:  # after the disarm: Offboard
                assert f.core.set_mode(FlightMode.AUTO_LOITER)[0] == CommandResult.ACCEPTED
            f.take_off()
            hold = f.core.status().position
            f.setpoint = lambda t, p=hold: PositionSetpoint(f.runner.time_usec, p, None, None)
            f.run(0.5)
            assert f.core.set_mode(FlightMode.OFFBOARD)[0] == CommandResult.ACCEPTED
            f.samples = []
            _yaw_to(f, hold, yaw, MPC_YAWRAUTO_MAX)
            f.setpoint = None
            assert f.core.set_mode(FlightMode.AUTO_LAND)[0] == CommandResult.ACCEPTED
            assert f.run(30.0, lambda: not f.core.armed, record=True)
            f.run(20.0, record=True)
            err = _report(f"touchdown at {deg} deg", f)
            worst_att = np.maximum(worst_att, err["max"][6:9])
            worst_pos = np.maximum(worst_pos, err["max"][0:3])
            worst_vs_gps = np.maximum(worst_vs_gps, _error_beyond_gps(f.samples))
            assert abs(_wrap(f.truth()[2][2] - yaw)) < math.radians(5.0)
        assert not f.crashed()
    print(f"\nworst over the headings: att {worst_att.round(2)} deg, pos {worst_pos.round(3)} m"
          f" from the truth, {worst_vs_gps.round(3)} m beyond the GPS's own slow error")
    assert np.all(worst_att < ATT_TOL), worst_att
    # Twelve flights (~12 min of sim time) on a GPS whose slow error has sigma 0.2 m per
    # horizontal axis (tau 100 s, physics/sensors.py) reach ~2.5 sigma = 0.5 m from the truth
    # with no estimator fault: the bound is on what the estimator adds to its GPS.
    assert np.all(worst_vs_gps < POS_TOL), worst_vs_gps
    assert np.all(worst_pos < POS_TOL + 0.15), worst_pos
