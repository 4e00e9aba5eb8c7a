"""The estimator's accelerometer bias, zero-velocity update and averaged alignment
(octo_sitl/autopilot/accel_bias.py), fed sensor samples directly (no sockets: the kernels'
arithmetic), and its ESTIMATOR_STATUS fields (estimator_status.py).

PX4 v1.15: src/modules/ekf2/EKF/covariance.cpp (the delta-velocity bias states),
ekf_helper.cpp updateIMUBiasInhibit (EKF2_ABL_LIM / _ACCLIM / _GYRLIM / _TAU),
aid_sources/ZeroVelocityUpdate.cpp, ekf_helper.cpp get_ekf_soln_status.
"""

from __future__ import annotations

import math

import numpy as np

from octo_sitl.autopilot.accel_bias import ABL_LIM, AccelBiasLearning
from octo_sitl.autopilot.estimator import Estimator
from octo_sitl.autopilot.estimator_status import (
    ATTITUDE,
    CONST_POS_MODE,
    POS_VERT_ABS,
    VELOCITY_HORIZ,
    estimator_status,
)
from octo_sitl.autopilot.ins import K_BA_RATE
from octo_sitl.physics.sensors import SensorSample

G = 9.80665
MAG = (2.1e-5, 0.1e-5, 4.3e-5)  # T, FRD, level and heading ~north (Zurich-like inclination)
DT_US = 4000


def _fly_static(est: Estimator, seconds: float, accel_bias=(0.0, 0.0, 0.0), noise=0.0,
                seed=1, landed=True, t0=0) -> int:
    """Feed `seconds` of a vehicle at rest, level (accel -g plus bias and white noise,
    m/s^2), baro at 488 m every 5th sample, mag every 2nd. Returns the last time (us)."""
    rng = np.random.default_rng(seed)
    est.flow.in_air = not landed
    n = int(seconds * 1e6 / DT_US)
    t = t0
    for i in range(n):
        t = t0 + (i + 1) * DT_US
        a = rng.standard_normal(3) * noise
        s = SensorSample(t, (accel_bias[0] + a[0], accel_bias[1] + a[1],
                             -G + accel_bias[2] + a[2]), (0.0, 0.0, 0.0), MAG, 95_000.0,
                         488.0, 288.0, i % 2 == 0, i % 5 == 0)
        est.update(s, None)
    return t


def test_thrust_axis_bias_is_learnt_from_the_height_aiding():
    """A 0.2 m/s^2 z bias at rest with the barometer as height: the bias estimate reaches it
    (within 0.02 m/s^2 after 30 s) and the height stays within 2 cm; the horizontal axes
    are not learnt (they tilt the levelled attitude instead: b / g)."""
    est = Estimator()
    _fly_static(est, 30.0, accel_bias=(0.1, 0.0, 0.2))
    bx, by, bz = est.accel_bias
    assert abs(bz - 0.2) < 0.02, est.accel_bias
    assert bx == 0.0 and by == 0.0
    assert abs(est.position[2]) < 0.02
    assert abs(est.euler[1] - math.atan2(0.1, G)) < 2e-3  # the x bias is carried as pitch


def test_learning_is_inhibited_by_a_high_manoeuvre_and_bounded():
    """EKF2_ABL_GYRLIM 3 rad/s / EKF2_ABL_ACCLIM 25 m/s^2, peak-held with EKF2_ABL_TAU
    0.5 s: no learning above them, and again once the peak has decayed."""
    k = np.zeros(11)
    learn = AccelBiasLearning()
    learn.step(k, (0.0, 0.0, -G), (0.0, 0.0, 0.0), 0.004)
    assert k[K_BA_RATE] > 0.0
    learn.step(k, (0.0, 0.0, -G), (0.0, 0.0, 3.5), 0.004)
    assert k[K_BA_RATE] == 0.0
    for _ in range(50):  # 0.2 s: 3.5 rad/s decays to 2.35 < 3
        learn.step(k, (0.0, 0.0, -G), (0.0, 0.0, 0.0), 0.004)
    assert k[K_BA_RATE] > 0.0
    learn.step(k, (0.0, 0.0, -30.0), (0.0, 0.0, 0.0), 0.004)
    assert k[K_BA_RATE] == 0.0
    est = Estimator()
    _fly_static(est, 20.0, accel_bias=(0.0, 0.0, 1.0))
    assert abs(est.accel_bias[2] - ABL_LIM) < 1e-9  # bounded by EKF2_ABL_LIM


def test_zero_velocity_update_holds_the_velocity_at_rest():
    """A velocity error at rest on the ground (landed) is removed by the zero-velocity
    update (horizontal within 1 cm/s after 3 s, vertical within 3 cm/s: the barometer's
    filter shares that axis); in the air it stays."""
    for landed in (True, False):
        est = Estimator()
        t = _fly_static(est, 1.0, landed=landed)
        est.flow.starts = 1  # as if flow had started: the horizontal states are kept
        est.x[10:13] = (0.3, -0.2, 0.1)
        _fly_static(est, 3.0, landed=landed, t0=t)
        v = est.velocity
        if landed:
            assert max(abs(v[0]), abs(v[1])) < 0.01 and abs(v[2]) < 0.03, v
        else:
            assert abs(v[0] - 0.3) < 0.05, v


def test_alignment_averages_the_first_half_second():
    """With 0.1 m/s^2 of accelerometer noise per sample (the plant's), the tilt after the
    averaged alignment is within 0.2 deg of level; the first sample alone was off by up to
    ~1 deg."""
    worst_first, worst_mean = 0.0, 0.0
    for seed in range(1, 6):
        est = Estimator()
        _fly_static(est, 0.004, noise=0.1, seed=seed)
        worst_first = max(worst_first, abs(est.euler[0]), abs(est.euler[1]))
        _fly_static(est, 0.6, noise=0.1, seed=seed, t0=DT_US)
        worst_mean = max(worst_mean, abs(est.euler[0]), abs(est.euler[1]))
    assert worst_mean < math.radians(0.2) < worst_first


def test_estimator_status_flags_without_and_with_aiding():
    """Before a sample: nothing; at rest with only the barometer: attitude, vertical
    position, constant-position mode, no horizontal velocity (EKF2's flags without aiding)."""
    est = Estimator()
    assert estimator_status(est).flags & ATTITUDE == 0
    _fly_static(est, 1.0)
    st = estimator_status(est)
    assert st.flags & ATTITUDE and st.flags & POS_VERT_ABS and st.flags & CONST_POS_MODE
    assert not st.flags & VELOCITY_HORIZ
    assert math.isnan(st.vel_ratio) and math.isnan(st.pos_horiz_ratio)
    assert 0.0 <= st.pos_vert_ratio < 1.0 and math.isnan(st.hagl_ratio)
