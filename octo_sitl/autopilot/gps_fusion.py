"""GPS fusion of the estimator (`estimator.py` describes the filter): one fix against the
stored estimate at its measurement time, corrections spread over the GPS interval."""

from __future__ import annotations

import math

import numba as nb

from octo_sitl.autopilot.ins import (
    _JIT,
    H_P,
    H_V,
    X_AM,
    X_CR,
    X_CR_T,
    _apply_corrections,
    history_index,
)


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
    best = history_index(hist, t_meas_us)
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
