"""External vision (motion capture) fusion of the estimator, as PX4 EKF2's external vision
aiding is configured (EKF2_EV_CTRL, EKF2_HGT_REF, EKF2_EV_DELAY; `estimator.py`).

One pose (local NED position m, heading rad) measured at `t_meas_us` (the receipt stamp minus
EKF2_EV_DELAY, as EKF2 places a vision sample on its delayed horizon) is compared with the
stored estimate at that time (the 256 ms history of `ins.imu_step`), and the innovation e
corrects the estimate now, per fused axis, as a third-order complementary filter with a triple
pole at -w (the barometer's structure, `ins.imu_step`):

    p += 3 w e T,   v += 3 w^2 e T,   c_a += w^3 e T      (T: the interval since the last pose)

The stored history is shifted by the same corrections, so that the next pose is not corrected
twice. The heading innovation rotates the attitude about the NED down axis by k_yaw e T and
teaches the gyro bias (as the magnetometer's heading term does). `reset` (the first pose of a
fusion start, as EKF2 resets its position and yaw to the vision data when it starts fusing)
puts the position and heading on the measurement instead.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from octo_sitl.autopilot.ins import (
    _JIT,
    H_P,
    H_PSI,
    H_V,
    X_BG,
    X_CA,
    X_P,
    X_Q,
    X_V,
    _euler,
    history_index,
)
from octo_sitl.physics.dynamics import rotation

# EKF2_EV_CTRL bits (PX4 v1.15 ekf2_params.c / ev_control.cpp)
EV_HPOS, EV_VPOS, EV_VEL, EV_YAW = 1, 2, 4, 8


@nb.njit(**_JIT)
def _rotate_down(x: np.ndarray, a: float) -> None:
    """Rotate the attitude by `a` rad about the NED down axis: q <- dq (x) q."""
    dz = 0.5 * a
    qw, qx, qy, qz = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
    nw = qw - dz * qz
    nx = qx - dz * qy
    ny = qy + dz * qx
    nz = qz + dz * qw
    m = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = nw / m, nx / m, ny / m, nz / m


@nb.njit(**_JIT)
def ev_step(x, hist, t_meas_us, n, e, d, yaw, fuse_xy, fuse_z, fuse_yaw, w, k_yaw, k_bias,
            dt_ev, reset):
    """Fuse one vision pose (see the module docstring). Returns the horizontal position
    innovation norm (m)."""
    best = history_index(hist, t_meas_us)
    if best < 0:
        return 0.0
    T = min(max(dt_ev, 0.002), 0.1)
    meas = (n, e, d)
    inn = np.zeros(3)
    for a in range(3):
        if (a < 2 and fuse_xy) or (a == 2 and fuse_z):
            inn[a] = meas[a] - hist[best, H_P + a]
            if reset:
                x[X_P + a] += inn[a]
                for i in range(hist.shape[0]):
                    hist[i, H_P + a] += inn[a]
            else:
                dp = 3.0 * w * inn[a] * T
                dv = 3.0 * w * w * inn[a] * T
                x[X_P + a] += dp
                x[X_V + a] += dv
                x[X_CA + a] += w * w * w * inn[a] * T
                for i in range(hist.shape[0]):
                    hist[i, H_P + a] += dp
                    hist[i, H_V + a] += dv
    if fuse_yaw and yaw == yaw:
        err = yaw - hist[best, H_PSI]
        err = math.pi - (math.pi - err) % (2.0 * math.pi)
        a = err if reset else k_yaw * err * T
        _rotate_down(x, a)
        for i in range(hist.shape[0]):
            hist[i, H_PSI] += a
        if not reset:
            # the bias of the body axes about NED down: R^T (0, 0, err)
            r = np.empty((3, 3))
            rotation(x[X_Q:X_Q + 4], r)
            kb = k_bias * err * T
            for j in range(3):
                x[X_BG + j] = min(0.05, max(-0.05, x[X_BG + j] - kb * r[2, j]))
        _euler(x)
    return math.sqrt(inn[0] * inn[0] + inn[1] * inn[1])


def quaternion_yaw(q: tuple[float, float, float, float]) -> float:
    """The heading (rad, from north toward east) of a body -> NED quaternion (w, x, y, z)."""
    w, qx, qy, qz = q
    return math.atan2(2.0 * (qx * qy + w * qz), 1.0 - 2.0 * (qy * qy + qz * qz))
