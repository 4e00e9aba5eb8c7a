"""Follow-me (PX4's AUTO.FOLLOW_TARGET) on our autopilot, lockstep: the real vehicle core flying
the real plant, a pymavlink ground station streaming FOLLOW_TARGET fixes of a moving target.

PX4 v1.15: src/modules/flight_mode_manager/tasks/AutoFollowTarget/FlightTaskAutoFollowTarget.cpp
(distance FLW_TGT_DST at the angle FLW_TGT_FA from the target's course, height FLW_TGT_HT,
height first within ALT_ACCEPTANCE_THRESHOLD, yaw toward the target; no estimate: hold),
follow_target_estimator/TargetEstimator.cpp (GNSS_MESSAGE_STALE_TIMEOUT_MS 3 s: the target is
lost), follow_target_params.yaml (FLW_TGT_* names, defaults, bounds),
src/modules/mavlink/mavlink_receiver.cpp handle_message_follow_target,
src/modules/commander/ModeUtil/mode_requirements.cpp (AUTO_FOLLOW_TARGET needs a local
position and prevents arming), src/modules/commander/px4_custom_mode.h (AUTO main 4, sub 8).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from px4_helpers import PlantThread
from pymavlink.dialects.v20 import common as mavlink
from test_gcs_live import ACCEPTED, Live

from octo_sitl.autopilot.interface import FlightMode
from octo_sitl.autopilot.navigation.follow_target import STALE_US, TargetEstimator, TargetFix
from octo_sitl.physics.environment import LocalProjection
from octo_sitl.sim.plant_runner import PlantConfig

SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
FOLLOW = (1, 4, 8)  # custom mode enabled, AUTO, FOLLOW_TARGET
DST, HT = 5.0, 8.0  # m
SPEED = 2.0  # m/s, the target east
FIX_EVERY = 25  # control steps (250 Hz): 10 Hz fixes


@pytest.fixture(scope="module")
def plant():
    p = PlantThread(PlantConfig(noise=True, write_log=False))
    yield p
    p.stop()


def test_estimator_predicts_blends_and_goes_stale():
    """Constant-velocity prediction between fixes, a fix blended by 1 - FLW_TGT_RS, nothing
    after the 3 s stale timeout."""
    e = TargetEstimator()
    assert e.estimate(0) is None
    e.fuse(TargetFix((0.0, 0.0, 0.0), (0.0, 2.0, 0.0), 1_000_000), 0.1)
    pos, vel = e.estimate(2_000_000)
    assert np.allclose(pos, (0.0, 2.0, 0.0)) and np.allclose(vel, (0.0, 2.0, 0.0))
    e.fuse(TargetFix((1.0, 2.0, 0.0), (0.0, 2.0, 0.0), 2_000_000), 0.1)
    assert np.allclose(e.estimate(2_000_000)[0], (0.9, 2.0, 0.0))
    assert e.estimate(2_000_000 + STALE_US + 1) is None


def _fix(v: Live, proj: LocalProjection, n: float, e: float, alt: float,
         vel: tuple[float, float, float], lat: float | None = None) -> None:
    la, lo, _ = proj.to_geodetic(n, e, 0.0)
    la = la if lat is None else lat
    v.api.send(mavlink.MAVLink_follow_target_message(
        int(v.t * 1e3), 3, int(round(la * 1e7)) if math.isfinite(la) else 0,
        int(round(lo * 1e7)), alt, list(vel), [0.0] * 3, [1.0, 0, 0, 0], [0.0] * 3,
        [0.0] * 3, 0))


def test_follow_me_moving_target_loss_and_bad_fixes(plant):
    """Disarmed the switch is taken but arming in it is denied; in the air without fixes the
    vehicle holds; with a target moving east at 2 m/s it climbs to FLW_TGT_HT, then flies
    FLW_TGT_DST behind the target (FLW_TGT_FA 180), facing it; NaN / out-of-range fixes are
    dropped; the target lost (no fix for 3 s) -> it holds in FOLLOW_TARGET."""
    with Live(plant, FLW_TGT_DST=DST, FLW_TGT_HT=HT) as v:
        assert v.run(10.0, lambda: v.core.status().armable)
        st = v.core.status()
        proj = v.core.estimator.projection  # of the local frame the estimate is in
        home_amsl = st.home[2]
        # the parameters as PX4 lists them
        v.gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"FLW_TGT_FA", -1))
        fa = v.wait(v.gcs, lambda m: m.get_type() == "PARAM_VALUE" and
                    m.param_id == "FLW_TGT_FA")
        assert fa.param_value == 180.0
        # disarmed: the mode is taken, arming in it is not (mode_req_prevent_arming)
        assert v.command(SET_MODE, *FOLLOW).result == ACCEPTED
        assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result != ACCEPTED
        assert v.command(SET_MODE, 1, 4, 3).result == ACCEPTED  # Hold
        v.take_off(3.0)
        assert v.command(SET_MODE, *FOLLOW).result == ACCEPTED
        hb = v.wait(v.gcs, lambda m: m.get_type() == "HEARTBEAT" and
                    m.custom_mode == FlightMode.AUTO_FOLLOW_TARGET)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        p0 = np.array(v.core.status().position)
        v.run(2.0)  # no target yet: hold
        assert np.linalg.norm(np.array(v.core.status().position) - p0) < 0.5
        # the target: 12 m north of home moving east, on the ground at home's altitude
        t0, steps, errs, invalid0 = v.t, 0, [], v.runner.endpoints.stats.invalid
        bad = 0
        while v.t - t0 < 30.0:
            v.step()
            steps += 1
            tn, te = 12.0, SPEED * (v.t - t0)
            if steps % FIX_EVERY == 0:
                _fix(v, proj, tn, te, home_amsl, (0.0, SPEED, 0.0))
                if steps % (4 * FIX_EVERY) == 0:  # bad fixes between the good ones
                    _fix(v, proj, tn + 50, te, math.nan, (0.0, SPEED, 0.0))
                    _fix(v, proj, tn + 50, te, home_amsl, (0.0, SPEED, 0.0), lat=95.0)
                    _fix(v, proj, tn, te, home_amsl, (math.nan, 50.0, 0.0))  # velocity dropped
                    bad += 2
            if v.t - t0 > 20.0:
                s = v.core.status()
                want = (tn, te - DST, -HT)  # behind: west of the target
                errs.append(np.subtract(s.position, want))
                bearing = math.atan2(te - s.position[1], tn - s.position[0])
                assert abs(math.remainder(s.attitude[2] - bearing, 2 * math.pi)) < \
                    math.radians(15), "not facing the target"
        errs = np.array(errs)
        horiz = np.hypot(errs[:, 0], errs[:, 1])
        print(f"follow error: horizontal max {horiz.max():.2f} m, mean {horiz.mean():.2f} m;"
              f" height max {np.abs(errs[:, 2]).max():.2f} m; mean NED {errs.mean(axis=0)}")
        assert horiz.max() < 0.5 and np.abs(errs[:, 2]).max() < 0.6
        assert v.runner.endpoints.stats.invalid - invalid0 >= bad
        # the target lost: within 3 s the estimate still moves on, then the vehicle holds
        v.run(3.5)
        assert v.core.status().mode == FlightMode.AUTO_FOLLOW_TARGET
        v.run(4.0)
        p_hold = np.array(v.core.status().position)
        v.run(4.0)
        s = v.core.status()
        assert s.mode == FlightMode.AUTO_FOLLOW_TARGET
        assert np.linalg.norm(np.array(s.position) - p_hold) < 0.5
        assert np.linalg.norm(s.velocity) < 0.3
