"""The estimator's compiled core (`estimator.py` describes the filters): the state and
history layout, the attitude filter, the strapdown INS prediction and the barometer's height
filter, once per IMU sample (`imu_step`). The aiding sources correct this state in their own
kernels: GPS (`gps_fusion.py`), external vision / motion capture (`vision_fusion.py`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.physics.dynamics import quat_from_euler, rotation

GAUSS_PER_TESLA = 1.0e4
G = 9.80665  # m/s^2, the estimator's gravity (the plant's is the airframe's, 9.81)

# State vector layout (float64).
X_Q = 0  # quaternion (w, x, y, z), body -> NED
X_BG = 4  # gyro bias, rad/s
X_P = 7  # position, m, NED from home
X_V = 10  # velocity, m/s, NED
X_CA = 13  # acceleration correction, m/s^2, NED
X_AM = 16  # specific force in NED, R f, m/s^2, low-passed (gates the accel term, tilt aiding)
X_EUL = 19  # phi, theta, psi, rad (output)
X_W = 22  # body rates = gyro - bias, rad/s (output)
X_BARO_REF = 25  # baro altitude where z = 0: mean of the first readings, m AMSL
X_DECL = 26  # magnetic declination, rad
X_WACC = 27  # accel weight of the last step (diagnostic)
X_TILT_ERR = 28  # angle between measured and predicted specific force, rad (diagnostic)
X_BARO_N = 29  # baro readings averaged into the reference
X_CR = 30  # pending GPS correction rates: dp_n, dp_e (m/s), dv_n, dv_e, dv_d (m/s^2), tilt
#            eps_n, eps_e (rad/s), spread over the GPS interval
X_CR_T = 37  # time left to apply them, s
X_BA = 38  # accelerometer bias, m/s^2, FRD body (subtracted from every sample; accel_bias.py)
X_BARO_INN = 41  # the last barometer height innovation, m (diagnostic: estimator_status.py)
X_MAG_INN = 42  # the last magnetometer heading innovation, rad (diagnostic)
N_X = 43
BARO_INIT = 25  # readings averaged into the baro reference (0.5 s at 50 Hz)

# Configuration array layout.
K_ACC, K_MAG, K_BIAS, K_BARO_W, K_DT_MAX, K_G, K_AM_TAU, K_A_GATE, K_BARO_FUSE = range(9)
K_BA_RATE, K_BA_LIM = 9, 10  # accel bias learning: 1/s (0: inhibited), bound m/s^2
N_K = 11  # K_BARO_FUSE: 1 the barometer corrects the height, 0 only its reference is kept

HIST = 64  # history entries (one per IMU step): 256 ms at 250 Hz
H_T, H_P, H_V, H_PSI = 0, 1, 4, 7  # time us, position m, velocity m/s, heading rad
N_H = 8

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}

@nb.njit(**_JIT)
def history_index(hist: np.ndarray, t_meas_us: float) -> int:
    """The history row stored nearest to `t_meas_us` (a measurement's time, us); -1 when the
    history is still empty (rows with t < 0)."""
    best = -1
    best_dt = 1e18
    for i in range(hist.shape[0]):
        t = hist[i, H_T]
        if t < 0.0:
            continue
        d = abs(t - t_meas_us)
        if d < best_dt:
            best_dt = d
            best = i
    return best


@nb.njit(**_JIT)
def _euler(x: np.ndarray) -> None:
    w, qx, qy, qz = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
    x[X_EUL] = math.atan2(2.0 * (qy * qz + w * qx), 1.0 - 2.0 * (qx * qx + qy * qy))
    st = 2.0 * (w * qy - qx * qz)
    st = min(1.0, max(-1.0, st))
    x[X_EUL + 1] = math.asin(st)
    x[X_EUL + 2] = math.atan2(2.0 * (qx * qy + w * qz), 1.0 - 2.0 * (qy * qy + qz * qz))


@nb.njit(**_JIT)
def _rotate_ned(x: np.ndarray, en: float, ee: float) -> None:
    """Rotate the attitude by the small angles (en, ee) about the NED north and east axes:
    q <- dq (x) q."""
    dx, dy = 0.5 * en, 0.5 * ee
    qw, qx, qy, qz = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
    # dq (x) q with dq = (1, dx, dy, 0): the rotation is about the NED axes (q (x) dq would
    # rotate about the body axes, which turns the correction around when the vehicle yaws)
    nw = qw - dx * qx - dy * qy
    nx = qx + dx * qw + dy * qz
    ny = qy + dy * qw - dx * qz
    nz = qz + dx * qy - dy * qx
    m = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = nw / m, nx / m, ny / m, nz / m


@nb.njit(**_JIT)
def _apply_corrections(x: np.ndarray, h: float) -> None:
    """Apply h s worth of the pending GPS corrections."""
    h = min(h, x[X_CR_T])
    if h <= 0.0:
        return
    x[X_P] += x[X_CR] * h
    x[X_P + 1] += x[X_CR + 1] * h
    x[X_V] += x[X_CR + 2] * h
    x[X_V + 1] += x[X_CR + 3] * h
    x[X_V + 2] += x[X_CR + 4] * h
    _rotate_ned(x, x[X_CR + 5] * h, x[X_CR + 6] * h)
    x[X_CR_T] -= h


@nb.njit(**_JIT)
def _learn_accel_bias(x: np.ndarray, r: np.ndarray, kdt: float, lim: float) -> None:
    """Move kdt of the acceleration correction's body-z component into the accelerometer's z
    bias (accel_bias.py): c_a = R (b_est - b) along the thrust axis, so b_z -= kdt (R^T c_a)_z,
    and c_a gives back what the bias now carries (R e_z db), so that R (f - b) + c_a, the INS
    acceleration, does not change."""
    if not (kdt > 0.0):
        return
    d = r[0, 2] * x[X_CA] + r[1, 2] * x[X_CA + 1] + r[2, 2] * x[X_CA + 2]
    old = x[X_BA + 2]
    new = min(lim, max(-lim, old - min(kdt, 1.0) * d))
    db = new - old
    x[X_BA + 2] = new
    for i in range(3):
        x[X_CA + i] += r[i, 2] * db


@nb.njit(**_JIT)
def align(x: np.ndarray, ax: float, ay: float, az: float, mx: float, my: float, mz: float,
          decl: float, keep_tilt: bool) -> None:
    """Initial attitude: roll and pitch from the specific force (unless `keep_tilt`), yaw from
    the tilt-compensated magnetometer and the declination (rad)."""
    if keep_tilt:
        phi, theta = x[X_EUL], x[X_EUL + 1]
    else:
        phi = math.atan2(-ay, -az)
        theta = math.atan2(ax, math.sqrt(ay * ay + az * az))
    # magnetometer rotated into the level (yaw-only) frame
    cp, sp = math.cos(phi), math.sin(phi)
    ct, stt = math.cos(theta), math.sin(theta)
    hx = ct * mx + stt * sp * my + stt * cp * mz
    hy = cp * my - sp * mz
    psi = decl - math.atan2(hy, hx) if (hx != 0.0 or hy != 0.0) else 0.0
    quat_from_euler(phi, theta, psi, x[X_Q:X_Q + 4])
    _euler(x)


@nb.njit(**_JIT)
def imu_step(x, hist, slot, t_us, ax, ay, az, gx, gy, gz, mx, my, mz, mag_ok, baro_alt,
             baro_dt, dt, k, meas):
    """One IMU sample (SI, FRD) dt s after the last: attitude filter, INS prediction, baro
    correction (`baro_dt` > 0: a new reading, that long after the previous one); writes the
    history slot and the cascade measurement `meas` (12: p, v NED, phi, theta, psi, p, q, r)."""
    if not (dt > 0.0):
        dt = 0.0
    dt = min(dt, k[K_DT_MAX])
    ax -= x[X_BA]  # the accelerometer bias estimate (accel_bias.py)
    ay -= x[X_BA + 1]
    az -= x[X_BA + 2]
    r = np.empty((3, 3))
    rotation(x[X_Q:X_Q + 4], r)
    g = k[K_G]

    # -- attitude: accelerometer gravity-direction correction. A drag-free multirotor's
    # accelerometer reads thrust only, so the term holds only when the vehicle is not
    # accelerating: it fades out with the (low-passed) horizontal INS acceleration.
    fn = math.sqrt(ax * ax + ay * ay + az * az)
    # predicted specific force -g e3, into the body: R^T (0, 0, -g) / g
    vx, vy, vz = -r[2, 0], -r[2, 1], -r[2, 2]
    cx = cy = cz = 0.0
    w_acc = 0.0
    if fn > 0.5 * g:
        fh_n = r[0, 0] * ax + r[0, 1] * ay + r[0, 2] * az
        fh_e = r[1, 0] * ax + r[1, 1] * ay + r[1, 2] * az
        ah = max(math.sqrt(fh_n * fh_n + fh_e * fh_e),
                 math.sqrt(x[X_AM] * x[X_AM] + x[X_AM + 1] * x[X_AM + 1]))
        w_acc = max(0.0, 1.0 - abs(fn - g) / (0.2 * g)) * max(0.0, 1.0 - ah / k[K_A_GATE])
        ux, uy, uz = ax / fn, ay / fn, az / fn
        ex = uy * vz - uz * vy
        ey = uz * vx - ux * vz
        ez = ux * vy - uy * vx
        x[X_TILT_ERR] = math.asin(min(1.0, math.sqrt(ex * ex + ey * ey + ez * ez)))
        cx, cy, cz = w_acc * ex, w_acc * ey, w_acc * ez
    x[X_WACC] = w_acc
    cx *= k[K_ACC]
    cy *= k[K_ACC]
    cz *= k[K_ACC]
    bias_x, bias_y, bias_z = cx, cy, cz

    # -- attitude: magnetometer heading correction
    if mag_ok:
        men = r[0, 0] * mx + r[0, 1] * my + r[0, 2] * mz
        mee = r[1, 0] * mx + r[1, 1] * my + r[1, 2] * mz
        if men != 0.0 or mee != 0.0:
            err = math.atan2(mee, men) - x[X_DECL]
            err = math.pi - (math.pi - err) % (2.0 * math.pi)
            x[X_MAG_INN] = err
            c = -err * k[K_MAG]
            # R^T (0, 0, c)
            cx += r[2, 0] * c
            cy += r[2, 1] * c
            cz += r[2, 2] * c
            bias_x += r[2, 0] * c
            bias_y += r[2, 1] * c
            bias_z += r[2, 2] * c

    # -- gyro bias and attitude integration
    kb = k[K_BIAS] * dt
    lim = 0.05
    x[X_BG] = min(lim, max(-lim, x[X_BG] - kb * bias_x))
    x[X_BG + 1] = min(lim, max(-lim, x[X_BG + 1] - kb * bias_y))
    x[X_BG + 2] = min(lim, max(-lim, x[X_BG + 2] - kb * bias_z))
    wx = gx - x[X_BG]
    wy = gy - x[X_BG + 1]
    wz = gz - x[X_BG + 2]
    x[X_W], x[X_W + 1], x[X_W + 2] = wx, wy, wz
    ox, oy, oz = wx + cx, wy + cy, wz + cz
    ang = math.sqrt(ox * ox + oy * oy + oz * oz) * dt
    if ang > 0.0:
        h = 0.5 * ang
        s = math.sin(h) * dt / ang
        dw, dx, dy, dz = math.cos(h), ox * s, oy * s, oz * s
        qw, qx, qy, qz = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
        nw = qw * dw - qx * dx - qy * dy - qz * dz
        nx = qw * dx + qx * dw + qy * dz - qz * dy
        ny = qw * dy - qx * dz + qy * dw + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * dw
        n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        if n > 0.0 and n == n:
            if nw < 0.0:
                n = -n
            x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = nw / n, nx / n, ny / n, nz / n
    _euler(x)

    # -- INS prediction with the mean attitude of the step (the updated one is close enough)
    rotation(x[X_Q:X_Q + 4], r)
    an = r[0, 0] * ax + r[0, 1] * ay + r[0, 2] * az + x[X_CA]
    ae = r[1, 0] * ax + r[1, 1] * ay + r[1, 2] * az + x[X_CA + 1]
    ad = r[2, 0] * ax + r[2, 1] * ay + r[2, 2] * az + g + x[X_CA + 2]
    lp = min(1.0, dt / k[K_AM_TAU])
    x[X_AM] += lp * (an - x[X_CA] - x[X_AM])
    x[X_AM + 1] += lp * (ae - x[X_CA + 1] - x[X_AM + 1])
    x[X_AM + 2] += lp * (ad - g - x[X_CA + 2] - x[X_AM + 2])
    hdt2 = 0.5 * dt * dt
    x[X_P] += x[X_V] * dt + an * hdt2
    x[X_P + 1] += x[X_V + 1] * dt + ae * hdt2
    x[X_P + 2] += x[X_V + 2] * dt + ad * hdt2
    x[X_V] += an * dt
    x[X_V + 1] += ae * dt
    x[X_V + 2] += ad * dt

    # -- barometer: third-order complementary filter on the height
    if baro_dt > 0.0 and baro_alt == baro_alt:
        if x[X_BARO_N] < BARO_INIT:
            # the reference is the mean of the first readings (z = 0 there)
            nb_ = x[X_BARO_N]
            ref = baro_alt if nb_ == 0.0 else x[X_BARO_REF]
            x[X_BARO_REF] = ref + (baro_alt - ref) / (nb_ + 1.0)
            x[X_BARO_N] = nb_ + 1.0
            x[X_P + 2] = 0.0
            x[X_V + 2] = 0.0
        elif k[K_BARO_FUSE] > 0.0:
            z_meas = -(baro_alt - x[X_BARO_REF])
            e = z_meas - x[X_P + 2]
            x[X_BARO_INN] = e
            w = k[K_BARO_W]
            tb = min(baro_dt, 0.1)
            x[X_P + 2] += 3.0 * w * e * tb
            x[X_V + 2] += 3.0 * w * w * e * tb
            x[X_CA + 2] += w * w * w * e * tb

    # -- the acceleration correction's part along the thrust axis is the accelerometer's
    # z bias: moved into X_BA at K_BA_RATE (the INS acceleration is unchanged by the move)
    _learn_accel_bias(x, r, k[K_BA_RATE] * dt, k[K_BA_LIM])

    # -- pending GPS corrections, then the history for the GPS delay
    _apply_corrections(x, dt)
    _euler(x)
    hist[slot, H_T] = t_us
    for i in range(3):
        hist[slot, H_P + i] = x[X_P + i]
        hist[slot, H_V + i] = x[X_V + i]
    hist[slot, H_PSI] = x[X_EUL + 2]

    for i in range(3):
        meas[i] = x[X_P + i]
        meas[3 + i] = x[X_V + i]
        meas[6 + i] = x[X_EUL + i]
        meas[9 + i] = x[X_W + i]


@dataclass(frozen=True)
class EstimatorConfig:
    """Gains of the filters (rad/s are inverse time constants)."""

    acc_gain: float = 0.4  # rad/s, tilt correction from the accelerometer
    mag_gain: float = 0.2  # rad/s, heading correction from the magnetometer
    bias_gain: float = 0.05  # 1/s^2, gyro bias learning
    baro_omega: float = 1.5  # rad/s, triple pole of the height filter
    gps_pos_gain: float = 0.3  # 1/s, horizontal position from GPS position
    gps_vel_gain: float = 1.0  # 1/s, velocity from GPS velocity
    gps_pv_gain: float = 0.1  # 1/s^2, velocity from GPS position
    motion_tau: float = 0.3  # s, low-pass of the INS acceleration that gates the accel term
    accel_gate: float = 1.0  # m/s^2, horizontal acceleration at which the accel term is off
    tilt_gain: float = 0.5  # 1/s^2, tilt correction from GPS velocity innovations
    gps_timeout: float = 0.5  # s without a good fix -> GPS unhealthy
    baro_timeout: float = 0.5  # s without a new baro reading -> baro unhealthy
    mag_timeout: float = 0.5  # s
    ev_omega: float = 5.0  # rad/s, triple pole of the vision position filter (per axis)
    ev_yaw_gain: float = 1.0  # rad/s, heading correction from the vision yaw
    ev_bias_gain: float = 0.1  # 1/s^2, gyro bias learning from the vision yaw

    def array(self) -> np.ndarray:
        k = np.zeros(N_K)
        k[K_ACC], k[K_MAG], k[K_BIAS] = self.acc_gain, self.mag_gain, self.bias_gain
        k[K_BARO_W] = self.baro_omega
        k[K_DT_MAX] = 0.05
        k[K_G] = G
        k[K_AM_TAU] = self.motion_tau
        k[K_A_GATE] = self.accel_gate
        k[K_BARO_FUSE] = 1.0
        return k
