"""State estimation of the fake autopilot from its sensors only (never HIL_STATE_QUATERNION).

Two coupled complementary filters, run once per HIL_SENSOR (250 Hz), compiled:

Attitude (Mahony-type complementary filter on the body -> NED quaternion):
    omega = gyro - b_g + k_acc w_acc e_acc + k_mag e_mag
    q <- q (x) exp(omega dt / 2);   b_g <- b_g - k_bias (w_acc e_acc + e_mag) dt
  - e_acc = f_meas x f_pred (unit vectors, body): the measured specific force against the one
    predicted from the attitude, f_pred = R^T (a_motion - g e3). a_motion, the vehicle's NED
    acceleration, is the low-passed derivative of the GPS velocity, so that accelerating flight
    (in which a drag-free multirotor's accelerometer reads only thrust) does not pull the
    estimate towards level. w_acc fades the term out when |f_meas| and |f_pred| disagree by
    more than 0.25 g (unmodelled accelerations).
  - e_mag = R^T (0, 0, -(heading(R m) - declination)): only heading; the field's declination is
    the World Magnetic Model's at home (`physics.environment.earth_field`, as PX4 looks up
    its WMM tables). The yaw is re-aligned from the magnetometer once, when home is set.
  - b_g: gyro bias, clamped to +-0.05 rad/s.

Position / velocity (strapdown INS with complementary corrections, per NED axis):
    a = R f_meas + g e3 + c_a;  p <- p + v dt + a dt^2 / 2;  v <- v + a dt
  - GPS (5-10 Hz): position (north, east) and velocity (N, E, D) innovations are formed against
    the estimate at the measurement's time (the fix time minus EKF2_GPS_DELAY, read from a
    256 ms history of the estimate) and applied now to p, v and the acceleration correction
    c_a (which absorbs accelerometer bias and attitude error); the stored history is shifted by
    the same correction, so that a later fix is not corrected twice.
  - Barometer (every new reading): the height is baro altitude minus the altitude at the first
    reading; a third-order filter (triple pole at -EST_BARO_W) corrects z, vz and c_a,z. The
    barometer is the height reference (PX4's EKF2_HGT_REF = baro); GPS altitude only sets home.
  - Home = the first good fix (3D fix, >= 6 satellites, eph <= 3 m, epv <= 5 m): latitude,
    longitude, GPS altitude AMSL. Local NED is from home with PX4's azimuthal equidistant
    projection on a sphere (`LocalProjection`): at the kilometre scale of these flights the
    flat-earth error is far below a millimetre per metre. Before home the horizontal position is
    held at 0 and reported invalid.

Accuracy against the plant's truth (`mavlink_tests/test_autopilot_core.py`: take-off, then a
6 m x 4 m box at up to 5 m/s with altitude and 90 deg yaw changes, 17 s recorded):
- clean sensors: position rms 1.5 / 0.8 / 0.05 cm (N/E/D), max 4.4 cm; velocity rms <= 1.4
  cm/s; attitude rms <= 0.1 deg, max 0.26 deg.
- default noise (seed 1): position rms 7 / 16 / 2.4 cm, max 25 cm (the GPS's own 0.2 m
  Gauss-Markov error, which no GPS-only filter removes); velocity rms <= 4.2 cm/s; roll/pitch
  rms 0.3 deg (the accelerometer bias, 0.05 m/s^2, tilts the gravity reference by 0.3 deg),
  yaw rms 0.84 deg (that tilt error reaches the heading through the field's 63 deg
  inclination).
- yaw manoeuvres and touchdowns at any heading (`mavlink_tests/test_estimator_yaw.py`,
  default noise): 20 random turns across +-180 deg, max attitude error 1.5 deg, position
  0.44 m; touchdowns every 30 deg: 1.24 deg, 0.45 m. (The GPS tilt correction is a rotation
  about the NED axes, dq (x) q; composed on the body side it reversed at heading 180 deg and
  ran the attitude away on the ground.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.physics.dynamics import rotation
from octo_sitl.physics.environment import Home, LocalProjection, earth_field
from octo_sitl.physics.sensors import GpsSample, SensorSample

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
N_X = 38
BARO_INIT = 25  # readings averaged into the baro reference (0.5 s at 50 Hz)

# Configuration array layout.
K_ACC, K_MAG, K_BIAS, K_BARO_W, K_DT_MAX, K_G, K_AM_TAU, K_A_GATE = range(8)
N_K = 8

HIST = 64  # history entries (one per IMU step): 256 ms at 250 Hz
H_T, H_P, H_V = 0, 1, 4
N_H = 7

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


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

    def array(self) -> np.ndarray:
        k = np.zeros(N_K)
        k[K_ACC], k[K_MAG], k[K_BIAS] = self.acc_gain, self.mag_gain, self.bias_gain
        k[K_BARO_W] = self.baro_omega
        k[K_DT_MAX] = 0.05
        k[K_G] = G
        k[K_AM_TAU] = self.motion_tau
        k[K_A_GATE] = self.accel_gate
        return k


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
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cq, sq = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    x[X_Q] = cr * cq * cy + sr * sq * sy
    x[X_Q + 1] = sr * cq * cy - cr * sq * sy
    x[X_Q + 2] = cr * sq * cy + sr * cq * sy
    x[X_Q + 3] = cr * cq * sy - sr * sq * cy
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
        else:
            z_meas = -(baro_alt - x[X_BARO_REF])
            e = z_meas - x[X_P + 2]
            w = k[K_BARO_W]
            tb = min(baro_dt, 0.1)
            x[X_P + 2] += 3.0 * w * e * tb
            x[X_V + 2] += 3.0 * w * w * e * tb
            x[X_CA + 2] += w * w * w * e * tb

    # -- pending GPS corrections, then the history for the GPS delay
    _apply_corrections(x, dt)
    _euler(x)
    hist[slot, H_T] = t_us
    for i in range(3):
        hist[slot, H_P + i] = x[X_P + i]
        hist[slot, H_V + i] = x[X_V + i]

    for i in range(3):
        meas[i] = x[X_P + i]
        meas[3 + i] = x[X_V + i]
        meas[6 + i] = x[X_EUL + i]
        meas[9 + i] = x[X_W + i]


@nb.njit(**_JIT)
def gps_step(x, hist, t_meas_us, n, e, vn, ve, vd, gains, dt_gps):
    """Fuse one GPS fix (position n, e in local NED m; velocity NED m/s) measured at
    `t_meas_us`: innovations against the stored estimate at that time, corrections applied now
    to the history, and spread over the next `dt_gps` s for the estimate itself (applied by
    `imu_step`). `gains` (4): position, velocity, position -> velocity, tilt.
    Velocity innovations also correct the tilt: an attitude error eps (NED) makes the INS
    acceleration err by eps x (R f), so eps += k_tilt T (R f) x dv / |R f|^2 (horizontal
    components only; the heading is the magnetometer's). Returns the horizontal position
    innovation norm (m)."""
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
    if best < 0:
        return 0.0
    ep_n = n - hist[best, H_P]
    ep_e = e - hist[best, H_P + 1]
    ev_n = vn - hist[best, H_V]
    ev_e = ve - hist[best, H_V + 1]
    ev_d = vd - hist[best, H_V + 2]
    kp, kv, kpv, kt = gains[0], gains[1], gains[2], gains[3]
    T = dt_gps
    dpn, dpe = kp * T * ep_n, kp * T * ep_e
    dvn = (kv * ev_n + kpv * ep_n) * T
    dve = (kv * ev_e + kpv * ep_e) * T
    dvd = 0.5 * kv * ev_d * T  # the barometer leads the vertical channel
    for i in range(hist.shape[0]):
        hist[i, H_P] += dpn
        hist[i, H_P + 1] += dpe
        hist[i, H_V] += dvn
        hist[i, H_V + 1] += dve
        hist[i, H_V + 2] += dvd
    # tilt aiding: eps = k T (f x dv) / |f|^2, f = R f_body (low-passed), NED
    en = ee = 0.0
    fn_, fe_, fd_ = x[X_AM], x[X_AM + 1], x[X_AM + 2]
    f2 = fn_ * fn_ + fe_ * fe_ + fd_ * fd_
    if f2 > 1.0:
        c = kt * T / f2
        lim = 0.02
        en = min(lim, max(-lim, c * (fe_ * ev_d - fd_ * ev_e)))
        ee = min(lim, max(-lim, c * (fd_ * ev_n - fn_ * ev_d)))
    # the estimate takes the corrections smoothly over the next GPS interval (as EKF2's
    # output predictor does): a step would kick the stiff position loop at 10 Hz
    _apply_corrections(x, 1e9)  # what is left of the previous fix
    x[X_CR] = dpn / T
    x[X_CR + 1] = dpe / T
    x[X_CR + 2] = dvn / T
    x[X_CR + 3] = dve / T
    x[X_CR + 4] = dvd / T
    x[X_CR + 5] = en / T
    x[X_CR + 6] = ee / T
    x[X_CR_T] = T
    return math.sqrt(ep_n * ep_n + ep_e * ep_e)


@dataclass(frozen=True)
class EstimateHealth:
    """Sensor health as the commander sees it."""

    gyro: bool
    accel: bool
    mag: bool
    baro: bool  # readings arrive, and the height reference is established
    gps: bool


class Estimator:
    """The autopilot's state estimate; feed `update(sample, gps)` once per HIL_SENSOR."""

    def __init__(self, config: EstimatorConfig | None = None, gps_delay: float = 0.1) -> None:
        self.config = config or EstimatorConfig()
        self.gps_delay = gps_delay  # s, EKF2_GPS_DELAY
        self.x = np.zeros(N_X)
        self.hist = np.full((HIST, N_H), -1.0)
        self.meas = np.zeros(12)
        self.k = self.config.array()
        c = self.config
        self._gps_gains = np.array([c.gps_pos_gain, c.gps_vel_gain, c.gps_pv_gain,
                                    c.tilt_gain])
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new plant connection)."""
        self.x[:] = 0.0
        self.x[X_Q] = 1.0
        self.hist[:] = -1.0
        self._slot = 0
        self.time_usec = 0
        self.aligned = False
        self.home: Home | None = None
        self.projection: LocalProjection | None = None
        self.declination = 0.0
        self.last_gps: GpsSample | None = None
        self.last_good_gps_usec: int | None = None
        self.last_baro_usec: int | None = None
        self.last_mag_usec: int | None = None
        self.gps_innovation = 0.0  # m, last horizontal position innovation
        self.imu_ok = False
        self.accel_ok = False
        self.gyro_ok = False
        self.samples = 0
        self.baro_altitude = math.nan  # m AMSL, last reading

    # -- per step

    def update(self, s: SensorSample, gps: GpsSample | None) -> None:
        """Advance to `s.time_usec` with the IMU sample (and a GPS fix, if one arrived)."""
        t = s.time_usec
        dt = (t - self.time_usec) * 1e-6 if self.samples else 0.0
        self.time_usec = t
        self.samples += 1
        ax, ay, az = s.accel
        gx, gy, gz = s.gyro
        mx, my, mz = s.mag
        acc_ok = ax == ax and ay == ay and az == az and abs(ax) + abs(ay) + abs(az) < 1e3
        gyr_ok = gx == gx and gy == gy and gz == gz and abs(gx) + abs(gy) + abs(gz) < 100.0
        self.accel_ok, self.gyro_ok = acc_ok, gyr_ok
        mnorm = math.sqrt(mx * mx + my * my + mz * mz) * GAUSS_PER_TESLA if mx == mx else 0.0
        mag_ok = 0.1 < mnorm < 1.5
        if s.mag_updated and mag_ok:
            self.last_mag_usec = t
        if not acc_ok:
            ax, ay, az = 0.0, 0.0, -G
        if not gyr_ok:
            gx = gy = gz = 0.0
        if not mag_ok:
            mx = my = mz = 0.0
        if not self.aligned and acc_ok:
            align(self.x, ax, ay, az, mx, my, mz, self.declination, False)
            self.aligned = True
        baro = s.pressure_altitude
        baro_dt = 0.0
        if s.baro_updated and baro == baro and -1000.0 < baro < 20000.0:
            last = self.last_baro_usec
            baro_dt = 0.02 if last is None else max(1e-3, (t - last) * 1e-6)
            self.last_baro_usec = t
            self.baro_altitude = baro
        imu_step(self.x, self.hist, self._slot, float(t), ax, ay, az, gx, gy, gz, mx, my, mz,
                 mag_ok, baro, baro_dt, dt, self.k, self.meas)
        self._slot = (self._slot + 1) % HIST
        if gps is not None:
            self._gps(gps, mx, my, mz, mag_ok)
        if self.home is None:  # no horizontal position before home
            x = self.x
            x[X_P] = x[X_P + 1] = 0.0
            x[X_V] = x[X_V + 1] = 0.0
            self.meas[0] = self.meas[1] = self.meas[3] = self.meas[4] = 0.0

    @staticmethod
    def gps_good(g: GpsSample) -> bool:
        """EKF2-like fix quality gate: 3D fix, >= 6 satellites, eph <= 3 m, epv <= 5 m."""
        return (g.fix_type >= 3 and g.satellites >= 6 and g.eph <= 3.0 and g.epv <= 5.0
                and all(math.isfinite(v) for v in (g.latitude_deg, g.longitude_deg,
                                                   g.altitude_m)))

    def _gps(self, g: GpsSample, mx: float, my: float, mz: float, mag_ok: bool) -> None:
        self.last_gps = g
        if not self.gps_good(g):
            return
        t = g.time_usec
        if self.home is None:
            self.home = Home(g.latitude_deg, g.longitude_deg, g.altitude_m)
            self.projection = LocalProjection(self.home)
            self.declination = earth_field(self.home).declination
            self.x[X_DECL] = self.declination
            if mag_ok:  # yaw re-alignment with the declination (EKF2 aligns on its fix too)
                align(self.x, 0.0, 0.0, -G, mx, my, mz, self.declination, True)
            self.x[X_V], self.x[X_V + 1] = g.velocity[0], g.velocity[1]
            for i in range(HIST):
                self.hist[i, H_P:H_P + 2] = 0.0
                self.hist[i, H_V:H_V + 2] = g.velocity[0:2]
        assert self.projection is not None
        n, e, _ = self.projection.to_ned(g.latitude_deg, g.longitude_deg, g.altitude_m)
        vn, ve, vd = g.velocity
        dt_gps = 0.1
        if self.last_good_gps_usec is not None:
            dt_gps = min(0.5, max(0.02, (t - self.last_good_gps_usec) * 1e-6))
        self.last_good_gps_usec = t
        self.gps_innovation = gps_step(self.x, self.hist, float(t - round(self.gps_delay * 1e6)),
                                       n, e, vn, ve, vd, self._gps_gains, dt_gps)

    # -- outputs

    def health(self, time_usec: int) -> EstimateHealth:
        """Which sensors are delivering plausible data now."""
        c = self.config

        def recent(t: int | None, timeout: float) -> bool:
            return t is not None and (time_usec - t) * 1e-6 <= timeout

        return EstimateHealth(
            gyro=self.gyro_ok and self.samples > 0,
            accel=self.accel_ok and self.samples > 0,
            mag=recent(self.last_mag_usec, c.mag_timeout),
            baro=recent(self.last_baro_usec, c.baro_timeout) and self.height_valid,
            gps=recent(self.last_good_gps_usec, c.gps_timeout),
        )

    @property
    def position_valid(self) -> bool:
        """A local position exists (home set) and GPS is recent."""
        return (self.home is not None and self.last_good_gps_usec is not None
                and (self.time_usec - self.last_good_gps_usec) * 1e-6 <= 1.0)

    @property
    def height_valid(self) -> bool:
        """The barometer's reference (z = 0) is established (BARO_INIT readings averaged)."""
        return self.x[X_BARO_N] >= BARO_INIT

    @property
    def baro_reference(self) -> float:
        """Barometric altitude AMSL where z = 0 (the take-off point), m (NaN before it)."""
        return float(self.x[X_BARO_REF]) if self.x[X_BARO_N] > 0 else math.nan

    @property
    def position(self) -> tuple[float, float, float]:
        return (float(self.x[X_P]), float(self.x[X_P + 1]), float(self.x[X_P + 2]))

    @property
    def velocity(self) -> tuple[float, float, float]:
        return (float(self.x[X_V]), float(self.x[X_V + 1]), float(self.x[X_V + 2]))

    @property
    def euler(self) -> tuple[float, float, float]:
        return (float(self.x[X_EUL]), float(self.x[X_EUL + 1]), float(self.x[X_EUL + 2]))

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        q = self.x[X_Q:X_Q + 4]
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    @property
    def body_rates(self) -> tuple[float, float, float]:
        return (float(self.x[X_W]), float(self.x[X_W + 1]), float(self.x[X_W + 2]))

    def kinematic_state(self) -> tuple[tuple[float, ...], ...]:
        """(position, velocity, euler, quaternion, body_rates) as the properties give them,
        read in one go."""
        x = self.x.tolist()
        return (tuple(x[X_P:X_P + 3]), tuple(x[X_V:X_V + 3]), tuple(x[X_EUL:X_EUL + 3]),
                tuple(x[X_Q:X_Q + 4]), tuple(x[X_W:X_W + 3]))

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        return (float(self.x[X_BG]), float(self.x[X_BG + 1]), float(self.x[X_BG + 2]))

    def geodetic(self) -> tuple[float, float, float]:
        """(latitude deg, longitude deg, altitude AMSL m) of the estimate (NaN before home)."""
        if self.projection is None:
            return (math.nan, math.nan, math.nan)
        return self.projection.to_geodetic(*self.position)
