"""The accelerometer's bias, the zero-velocity update and the averaged initial alignment of
the estimator (PX4 v1.15 EKF2: src/modules/ekf2/EKF/covariance.cpp predictCovariance, the
delta-velocity bias states and their process noise; ekf_helper.cpp updateIMUBiasInhibit, the
EKF2_ABL_* learning limits; aid_sources/ZeroVelocityUpdate.cpp; ekf.cpp initialiseFilter).

Bias (state X_BA, m/s^2, FRD body; subtracted from every accelerometer sample by
`ins.imu_step`). EKF2 learns the delta-velocity bias through the covariances: an aiding
velocity or height innovation corrects the bias where the bias and the observed quantity
have become correlated in the prediction (the bias integrates into the velocity through the
attitude, R b dt). A body-axis bias is told from an attitude error only where the attitude
does not move the same way: along the thrust axis (the height sources: barometer, range,
vision, GPS altitude through the barometer's filter) always; across it only when the
heading changes (the bias turns with the body, a tilt error stays in the earth frame) or the
thrust changes (a tilt error acts in proportion to the thrust, a bias does not). Here the
attitude is levelled on the accelerometer (`ins.imu_step`), so a horizontal bias is carried
as a tilt of b / g that no velocity aiding reveals at a steady heading; what is learnt is the
thrust axis: the part of the acceleration correction c_a (which every aiding's innovations
drive: `ins`, `vision_fusion`, `flow_fusion`) along the body z axis moves into X_BA at
LEARN_RATE, bounded by EKF2_ABL_LIM. As EKF2 does, learning stops while the manoeuvre is
high: the peak-held |gyro| above EKF2_ABL_GYRLIM or |accel| above EKF2_ABL_ACCLIM, decaying
with EKF2_ABL_TAU.

Zero-velocity update (EKF2 ZeroVelocityUpdate.cpp: at rest, the velocity is observed as zero,
every 0.2 s): at rest on the ground (the zero-gyro update's windows, `zero_gyro.py`: landed,
not rotating, specific force near g), the window's mean velocity estimate is an innovation
against zero; it is applied once the vehicle is still landed DELAY_S later (as the zero-gyro
windows, so that the lift-off is never taken for a velocity error): v -= ZV_GAIN v_mean.
(*) The acceleration correction is not taught (ZV_ACCEL_GAIN 0): through the 1 s delay the
loop rang (c_a -= 0.2 1/s x v_mean per window: a 0.36 m/s error was still 0.16 m/s after 3 s).

Alignment: the tilt is taken from the first sample (as before) and again, with the heading,
from the mean of the first ALIGN_S of samples (accelerometer, and the magnetometer where it
is fused; EKF2 initialises its tilt and heading from the low-passed accelerometer and
magnetometer): one sample's noise tilted seed 3's start by 2.5 deg.
"""

from __future__ import annotations

import math

from octo_sitl.autopilot.ins import (
    H_V,
    HIST,
    K_BA_LIM,
    K_BA_RATE,
    X_BA,
    X_CA,
    X_EUL,
    X_Q,
    X_V,
    G,
    align,
)
from octo_sitl.physics.dynamics import quat_from_euler

# PX4 v1.15.4 defaults (ekf2_params: EKF2_ABL_*), not settable here
ABL_LIM = 0.4  # m/s^2, EKF2_ABL_LIM: the bias's bound
ABL_ACCLIM = 25.0  # m/s^2, EKF2_ABL_ACCLIM: no learning above this (peak-held) |accel|
ABL_GYRLIM = 3.0  # rad/s, EKF2_ABL_GYRLIM: no learning above this (peak-held) |gyro|
ABL_TAU = 0.5  # s, EKF2_ABL_TAU: the peak-hold's decay time constant
LEARN_RATE = 0.2  # 1/s, the move of c_a's thrust-axis part into the bias
ZV_GAIN = 0.5  # the share of a window's velocity error removed by a zero-velocity update
ZV_ACCEL_GAIN = 0.0  # 1/s, acceleration correction per m/s of a window's velocity error (*)
ALIGN_S = 0.5  # s of samples averaged for the initial tilt and heading


class AccelBiasLearning:
    """EKF2's learning limits (updateIMUBiasInhibit) on the estimator's bias rate `k`."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.gyro_filt = 0.0  # rad/s, peak-held |gyro|
        self.accel_filt = 0.0  # m/s^2, peak-held |accel|
        self.inhibited = False

    def step(self, k, accel: tuple[float, float, float], gyro: tuple[float, float, float],
             dt: float) -> None:
        """One IMU sample (m/s^2, rad/s): sets k[K_BA_RATE] (0 while inhibited) and
        k[K_BA_LIM]."""
        beta = math.exp(-dt / ABL_TAU) if dt > 0.0 else 1.0
        self.gyro_filt = max(math.sqrt(sum(g * g for g in gyro)), beta * self.gyro_filt)
        self.accel_filt = max(math.sqrt(sum(a * a for a in accel)), beta * self.accel_filt)
        self.inhibited = self.gyro_filt > ABL_GYRLIM or self.accel_filt > ABL_ACCLIM
        k[K_BA_RATE] = 0.0 if self.inhibited else LEARN_RATE
        k[K_BA_LIM] = ABL_LIM


def zero_velocity_update(x, hist, v_mean, pending) -> None:
    """Fuse zero velocity against a window's mean velocity estimate `v_mean` (m/s, NED):
    the velocity now, its history and the later windows' means (`pending`: lists whose
    [3:6] are their mean velocity) move by the same correction, so that no window corrects
    twice; the acceleration correction learns ZV_ACCEL_GAIN of it."""
    for a in range(3):
        dv = -ZV_GAIN * v_mean[a]
        x[X_V + a] += dv
        x[X_CA + a] -= ZV_ACCEL_GAIN * v_mean[a]
        for i in range(HIST):
            hist[i, H_V + a] += dv
        for w in pending:
            w[3 + a] += dv


class Alignment:
    """The averaged initial alignment: sums the first ALIGN_S of accelerometer samples."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.sum = [0.0] * 6  # accelerometer m/s^2 s, magnetometer T s
        self.t = 0.0
        self.t_mag = 0.0
        self.done = False

    def add(self, accel: tuple[float, float, float], mag: tuple[float, float, float] | None,
            dt: float) -> tuple[tuple[float, ...], tuple[float, ...] | None] | None:
        """Add a sample (the magnetometer's latest good reading, or None); the mean
        accelerometer and magnetometer (None without readings) once ALIGN_S is averaged
        (once), else None."""
        if self.done:
            return None
        for i in range(3):
            self.sum[i] += accel[i] * dt
        if mag is not None:
            for i in range(3):
                self.sum[3 + i] += mag[i] * dt
            self.t_mag += dt
        self.t += dt
        if self.t < ALIGN_S:
            return None
        self.done = True
        m = tuple(s / self.t_mag for s in self.sum[3:6]) if self.t_mag > 0.0 else None
        return tuple(s / self.t for s in self.sum[0:3]), m


def realign(x, accel: tuple[float, ...], mag: tuple[float, ...] | None,
            declination: float) -> None:
    """The tilt from the mean accelerometer of the first samples (`Alignment`, less the bias
    estimate), the heading kept, or from their mean magnetometer `mag` (T, FRD; None: kept)
    and the declination (rad): EKF2 aligns on the averaged sensors."""
    ax, ay, az = (accel[i] - x[X_BA + i] for i in range(3))
    phi = math.atan2(-ay, -az)
    theta = math.atan2(ax, math.sqrt(ay * ay + az * az))
    psi = float(x[X_EUL + 2])
    quat_from_euler(phi, theta, psi, x[X_Q:X_Q + 4])
    x[X_EUL], x[X_EUL + 1] = phi, theta
    if mag is not None:
        align(x, 0.0, 0.0, -G, *mag, declination, True)
