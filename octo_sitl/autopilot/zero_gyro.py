"""The zero-gyro update of the estimator (PX4 v1.15 EKF2, src/modules/ekf2/EKF/
zero_gyro_update.cpp, EKF2_IMU_CTRL bit 0): at rest on the ground the gyro reads its bias.

EKF2 fuses the gyro, averaged over 0.2 s, as a direct observation of the bias while the
vehicle is at rest (not in the air, not rotating: estimator_interface.cpp's moving test on the
gyro rate). Here: the land detector says landed, the window's mean rate is below 0.05 rad/s
and its mean specific force within 0.5 m/s^2 of g; the bias then moves towards the window's
mean by the gain of a running mean (1 / windows, at least MIN_GAIN: the Kalman gain of a bias
with little process noise). A window counts only once the vehicle is still landed DELAY_S
later: the land detector says "in the air" a moment after the lift-off, and the windows of
the spin-up and lift-off carry real rotation (the room's take-off: 7.5 mrad/s of roll rate on
average over the 0.4 s after arming, below the 0.05 rad/s moving test). Without the
update the attitude filter's tilt loop learns the bias in ~30 s and meanwhile carries the
bias error as a tilt, error / acc_gain (1.2 mrad/s -> 0.17 deg), which an optical-flow
estimate turns into a drift (flow_fusion.py).

The same windows at rest carry the zero-velocity update (accel_bias.py): each window's mean
velocity estimate, fused as zero when the window counts.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from octo_sitl.autopilot.accel_bias import zero_velocity_update
from octo_sitl.autopilot.ins import X_BG, X_V, G

WINDOW_S = 0.2  # s, the averaging window (zero_gyro_update.cpp's zgup_dt)
MAX_RATE = 0.05  # rad/s, a mean rate above it is a moving vehicle
MAX_FORCE_ERROR = 0.5  # m/s^2, |mean specific force - g| above it: not at rest
MIN_GAIN = 0.02  # the least gain per window
DELAY_S = 1.0  # s, a window is used once the vehicle is still landed this long after it


class ZeroGyroUpdate:
    """Accumulates the gyro at rest and corrects the state's gyro bias once per window."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._acc = [0.0] * 8  # gyro x, y, z dt (rad), |f| dt (m/s), dt (s), v NED dt (m)
        # windows at rest, not yet used: mean gyro (rad/s), mean velocity estimate (m/s)
        self._pending: deque[list[float]] = deque()
        self.windows = 0  # updates made

    def step(self, x: np.ndarray, landed: bool, gyro: tuple[float, float, float],
             force: float, dt: float, hist: np.ndarray | None = None) -> None:
        """One IMU sample (gyro rad/s FRD, |specific force| m/s^2, dt s); `landed` from the
        land detector. Writes x[X_BG:X_BG + 3] at the end of a window at rest, and with the
        estimate's history `hist` makes the zero-velocity update (x's velocity)."""
        a = self._acc
        if not landed:
            a[:] = [0.0] * 8
            self._pending.clear()  # the last windows may hold the lift-off
            return
        for i in range(3):
            a[i] += gyro[i] * dt
            a[5 + i] += x[X_V + i] * dt
        a[3] += force * dt
        a[4] += dt
        if a[4] < WINDOW_S:
            return
        T = a[4]
        mean = [a[0] / T, a[1] / T, a[2] / T, a[5] / T, a[6] / T, a[7] / T]
        mf = a[3] / T
        a[:] = [0.0] * 8
        if math.sqrt(sum(m * m for m in mean[0:3])) > MAX_RATE or \
                abs(mf - G) > MAX_FORCE_ERROR:
            self._pending.clear()  # moving
            return
        self._pending.append(mean)
        if len(self._pending) * WINDOW_S <= DELAY_S + 1e-9:
            return
        mean = self._pending.popleft()
        if hist is not None:
            zero_velocity_update(x, hist, mean[3:6], self._pending)
        self.windows += 1
        k = max(1.0 / self.windows, MIN_GAIN)
        for i in range(3):
            x[X_BG + i] += k * (mean[i] - x[X_BG + i])
