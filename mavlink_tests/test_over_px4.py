"""The `px4_attitude` gain set in process: the companion's navigation and altitude layers with
the acceleration feedforward over a model of PX4 v1.15's attitude and rate control
(sim/over_px4.py, docs/gain_sets.md), with and without 20 ms of extra latency and estimate
noise; the 250 Hz set, and px4_attitude without the feedforward, do worse there."""

from __future__ import annotations

import numpy as np
import pytest

from octo_sitl.control.gain_sets import select_gain_set
from octo_sitl.errors import ConfigError
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.over_px4 import OverPx4Config, fly_over_px4
from octo_sitl.vehicle.airframe import Airframe

SET = "px4_attitude"
# Estimate errors assumed for EKF2's output with our sensor defaults (docs/gain_sets.md).
NOISE = {"gyro_noise_density": 8.7e-4, "position_noise": 0.05, "velocity_noise": 0.05,
         "attitude_noise": 0.005}


@pytest.fixture(scope="module")
def attitude_airframe(airframe: Airframe) -> Airframe:
    name, af, notes = select_gain_set(airframe, 250.0, 0.02, SET)
    assert name == SET and not any(n.startswith("warning") for n in notes), notes
    return af


@pytest.mark.parametrize("extra", [0.0, 0.02], ids=["no extra latency", "20 ms extra"])
def test_px4_attitude_tracks_over_px4(attitude_airframe, extra):
    """Issue 7 item 1, in process: truth RMSE <= 5 cm per axis without noise, no tilt-limit
    chattering (the setpoint never reaches the limit)."""
    r = fly_over_px4(attitude_airframe, load_scenario(), OverPx4Config(extra_latency=extra))
    assert r.crash_time is None
    assert np.all(r.rmse <= 0.05), r.rmse
    assert r.tilt_limit_switches() == 0 and not r.tilt_limited.any()
    assert r.saturated < 0.01


def test_px4_attitude_with_noise_and_50_hz_telemetry(attitude_airframe):
    """With estimate and gyro noise, telemetry at 50 Hz and 20 ms extra: <= 10 cm per axis."""
    cfg = OverPx4Config(telemetry_rate=50.0, extra_latency=0.02, **NOISE)
    r = fly_over_px4(attitude_airframe, load_scenario(), cfg)
    assert r.crash_time is None
    assert np.all(r.rmse <= 0.10), r.rmse
    assert r.tilt_limit_switches() == 0


def test_the_250_hz_set_is_worse_over_px4(airframe, attitude_airframe):
    """The set designed for our own attitude loop, flown over PX4's, and px4_attitude without
    the feedforward: both track worse than px4_attitude with it."""
    sc = load_scenario()
    good = fly_over_px4(attitude_airframe, sc, OverPx4Config(extra_latency=0.02))
    af = select_gain_set(airframe, 250.0, 0.02, None)[1]
    fast = fly_over_px4(af, sc, OverPx4Config(extra_latency=0.02))
    no_ff = fly_over_px4(attitude_airframe, sc, OverPx4Config(extra_latency=0.02,
                                                              acc_feedforward=0.0))
    assert fast.crash_time is not None or np.max(fast.rmse) > 2 * np.max(good.rmse)
    assert np.max(no_ff.rmse) > 2 * np.max(good.rmse)


def test_over_px4_config_is_checked(attitude_airframe):
    for bad in (OverPx4Config(telemetry_rate=60.0), OverPx4Config(telemetry_rate=float("nan")),
                OverPx4Config(extra_latency=-0.01), OverPx4Config(extra_latency=float("nan"))):
        with pytest.raises(ConfigError):
            fly_over_px4(attitude_airframe, load_scenario(), bad)
