"""Optical flow + range finder fusion of the estimator, as PX4 v1.15 EKF2 configures it
(EKF2_OF_CTRL, EKF2_RNG_CTRL, EKF2_HGT_REF 2, EKF2_OF_QMIN / _QMIN_GND, EKF2_OF_N_MIN / _N_MAX,
EKF2_OF_DELAY, EKF2_OF_GYR_SRC, EKF2_RNG_DELAY, EKF2_RNG_A_HMAX / _A_VMAX, EKF2_MIN_RNG;
`estimator.py`, docs/positioning.md "Our autopilot on flow").

Flow (PX4 src/modules/ekf2/EKF2.cpp UpdateFlowSample, src/modules/ekf2/EKF/aid_sources/
optical_flow/optical_flow_control.cpp controlOpticalFlowFusion, calcOptFlowBodyRateComp,
optical_flow_fusion.cpp calcOptFlowMeasVar, predictFlowRange), per HIL_OPTICAL_FLOW sample:
  - rates: flow = -integrated / T, gyro = -integrated_gyro / T (EKF2 reverses the sensor's
    signs), measured at the receipt stamp - T / 2 (the interval's midpoint) - EKF2_OF_DELAY;
  - gyro source (EKF2_OF_GYR_SRC 0 auto: the sensor's own integrals when finite, else the
    IMU's; 1 the IMU's) and its bias against the IMU, b <- 0.99 b + 0.01 clip(gyro - ref,
    +-0.1), ref = -(IMU rate - gyro bias); compensated c = flow - (gyro - b)_xy;
  - the range along the camera ray, (terrain - z) / R22 with the height above the terrain at
    least EKF2_MIN_RNG; the body velocity v_b = (-c_y r, c_x r);
  - quality good: quality >= EKF2_OF_QMIN in the air, >= EKF2_OF_QMIN_GND on the ground;
    magnitude good: |flow| and |c| <= the sensor's maximum rate (SENS_FLOW_MAXR 8 rad/s);
    tilt good: R22 > cos 45 deg; within the sensor's distance (SENS_FLOW_MINHGT/MAXHGT);
  - start (all good, 10 samples, a terrain estimate, 2 s since the last fusion): the
    horizontal velocity is reset to the low-passed flow velocity (and on the ground the
    position held); then every good sample is fused; when none was for EKF2_NOAID_TOUT it
    restarts (flow required and good) or stops; no sample for 7 s stops it.
  - fusion: v_b (with the estimate's body-z velocity) to NED with the attitude, innovation e
    against the stored horizontal velocity at the measurement time corrects the velocity
    now, v += w e T (T the sample interval), the acceleration correction c_a += k_a e T
    (EKF2's delta-velocity bias, which its flow fusion corrects through the covariances:
    src/modules/ekf2/EKF/covariance.cpp, optical_flow_fusion.cpp; without it a steady
    acceleration error, e.g. the tilt the attitude filter carries from a gyro bias error,
    left a steady velocity error that the position integrated: 2-4 cm/s, 30 cm over the
    suite's pipe flight). The tilt is left to the attitude filter (the specific force): a
    tilt aiding from these innovations, as the GPS's (gps_fusion.py), competed with c_a for
    the same error and wandered the tilt by up to 0.6 deg, which the magnetometer's heading
    turns into 1.2 deg through the field's 63 deg inclination (the 20 m flight at seed 2:
    23.5 cm lateral RMS with it, 8.3 cm without). w = 2 1/s x EKF2_OF_N_MIN / sigma,
    k_a = 1 1/s^2 x (EKF2_OF_N_MIN / sigma)^2 (the pair critically damped), sigma
    interpolated from EKF2_OF_N_MIN at quality 255 to EKF2_OF_N_MAX at EKF2_OF_QMIN
    (calcOptFlowMeasVar's weighting); |c_a| <= 0.5 m/s^2 per axis.

Range (src/modules/ekf2/EKF/aid_sources/range_finder/range_height_control.cpp): the downward
reading d (quality above 0 %, within its limits, tilt good) gives the height above the terrain
h = d R22, measured at the receipt stamp - EKF2_RNG_DELAY. The range is the height source when
EKF2_HGT_REF is 2, or EKF2_RNG_CTRL 2, or EKF2_RNG_CTRL 1 and in the air below EKF2_RNG_A_HMAX
and slower than EKF2_RNG_A_VMAX horizontally (isConditionalRangeAidSuitable): z is corrected
towards terrain - h (the third-order height filter of the vision z, `vision_fusion.ev_step`)
and the barometer only keeps its reference; the terrain is held (at 0 where the range is the
reference: the height is then above the ground under the vehicle). Otherwise the terrain follows
z + h (1 s time constant). On the ground without a reading the terrain is z + EKF2_MIN_RNG
(PX4's ground clearance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.autopilot.ins import (
    _JIT,
    H_V,
    X_CA,
    X_P,
    X_Q,
    X_V,
    X_W,
    history_index,
)
from octo_sitl.autopilot.vision_fusion import ev_step
from octo_sitl.physics.dynamics import rotation

HGT_REF_RANGE = 2  # EKF2_HGT_REF
COS_MAX_TILT = math.cos(math.radians(45.0))  # EKF2's range_cos_max_tilt (0.7071)
RESET_TIMEOUT_US = 7_000_000  # EKF2's reset_timeout_max: no flow sample that long stops it
START_HOLDOFF_US = 2_000_000  # EKF2: 2 s since the last fusion before a new start
CA_MAX = 0.5  # m/s^2, the horizontal acceleration correction's bound (10 x the plant's bias)
TERRAIN_TAU_S = 1.0  # s, the terrain following z + h where the range is not the height


@dataclass(frozen=True)
class FlowSettings:
    """The EKF2_* (and SENS_FLOW_*) parameters of the flow and range fusion, PX4 v1.15 names
    and defaults (SI: s, m, m/s, rad/s)."""

    of_ctrl: int = 0  # EKF2_OF_CTRL: 1 fuse optical flow
    rng_ctrl: int = 1  # EKF2_RNG_CTRL: 0 off, 1 conditional, 2 always a height source
    hgt_ref: int = 0  # EKF2_HGT_REF: 2 the range finder is the height reference
    qmin: int = 1  # EKF2_OF_QMIN, in the air
    qmin_gnd: int = 0  # EKF2_OF_QMIN_GND, on the ground
    n_min: float = 0.15  # EKF2_OF_N_MIN, rad/s, the noise at quality 255
    n_max: float = 0.5  # EKF2_OF_N_MAX, rad/s, the noise at EKF2_OF_QMIN
    delay_s: float = 0.02  # EKF2_OF_DELAY
    gyr_src: int = 0  # EKF2_OF_GYR_SRC: 0 auto (the sensor's gyro when finite), 1 the IMU's
    rng_delay_s: float = 0.005  # EKF2_RNG_DELAY
    rng_a_hmax: float = 5.0  # EKF2_RNG_A_HMAX, m
    rng_a_vmax: float = 1.0  # EKF2_RNG_A_VMAX, m/s
    min_rng: float = 0.1  # EKF2_MIN_RNG, m, the ground clearance
    max_rate: float = 8.0  # SENS_FLOW_MAXR, rad/s
    min_hgt: float = 0.08  # SENS_FLOW_MINHGT, m
    max_hgt: float = 100.0  # SENS_FLOW_MAXHGT, m
    noaid_tout_s: float = 5.0  # EKF2_NOAID_TOUT


# parameter name -> (FlowSettings field, scale to SI)
PARAMS = {"EKF2_OF_CTRL": ("of_ctrl", 1), "EKF2_RNG_CTRL": ("rng_ctrl", 1),
          "EKF2_HGT_REF": ("hgt_ref", 1), "EKF2_OF_QMIN": ("qmin", 1),
          "EKF2_OF_QMIN_GND": ("qmin_gnd", 1), "EKF2_OF_N_MIN": ("n_min", 1.0),
          "EKF2_OF_N_MAX": ("n_max", 1.0), "EKF2_OF_DELAY": ("delay_s", 1e-3),
          "EKF2_OF_GYR_SRC": ("gyr_src", 1), "EKF2_RNG_DELAY": ("rng_delay_s", 1e-3),
          "EKF2_RNG_A_HMAX": ("rng_a_hmax", 1.0), "EKF2_RNG_A_VMAX": ("rng_a_vmax", 1.0),
          "EKF2_MIN_RNG": ("min_rng", 1.0), "EKF2_NOAID_TOUT": ("noaid_tout_s", 1e-6)}


def flow_settings(get) -> FlowSettings:
    """FlowSettings from a parameter getter (`params.get`), names in `PARAMS`."""
    kw = {}
    for name, (f, scale) in PARAMS.items():
        v = get(name)
        kw[f] = int(v) if isinstance(scale, int) else float(v) * scale
    return FlowSettings(**kw)


@nb.njit(**_JIT)
def flow_step(x, hist, t_meas_us, vbx, vby, w, ka, T):
    """Fuse one flow body velocity (vbx, vby m/s, FRD) measured at `t_meas_us` (see the
    module docstring); `w` < 0 puts the horizontal velocity on it (a reset). Returns the horizontal
    velocity innovation norm (m/s)."""
    best = history_index(hist, t_meas_us)
    if best < 0:
        return 0.0
    r = np.empty((3, 3))
    rotation(x[X_Q:X_Q + 4], r)
    vbz = r[0, 2] * x[X_V] + r[1, 2] * x[X_V + 1] + r[2, 2] * x[X_V + 2]
    inn = np.zeros(2)
    for a in range(2):
        meas = r[a, 0] * vbx + r[a, 1] * vby + r[a, 2] * vbz
        inn[a] = meas - hist[best, H_V + a]
        dv = inn[a] if w < 0.0 else w * inn[a] * T  # w < 0: a reset
        x[X_V + a] += dv
        if w >= 0.0:  # the acceleration correction integrates the velocity innovations
            x[X_CA + a] = min(CA_MAX, max(-CA_MAX, x[X_CA + a] + ka * inn[a] * T))
        for i in range(hist.shape[0]):
            hist[i, H_V + a] += dv
    return math.sqrt(inn[0] * inn[0] + inn[1] * inn[1])


def flow_noise(s: FlowSettings, quality: int) -> float:
    """The flow's 1-sigma noise (rad/s) at `quality`: EKF2_OF_N_MIN at 255, EKF2_OF_N_MAX at
    EKF2_OF_QMIN, linear between (PX4's calcOptFlowMeasVar, as a standard deviation)."""
    best = max(s.n_min, 0.05)
    worst = max(s.n_max, best)
    span = 255.0 - s.qmin
    wgt = min(1.0, max(0.0, (quality - s.qmin) / span)) if span >= 1.0 else 0.0
    return best * wgt + worst * (1.0 - wgt)


class FlowAiding:
    """The flow and range fusion's state (one per estimator)."""

    def __init__(self, pole: float = 2.0, range_pole: float = 3.0, accel_gain: float = 1.0
                 ) -> None:
        self.pole = pole  # 1/s, the flow velocity gain at EKF2_OF_N_MIN
        self.accel_gain = accel_gain  # 1/s^2, acceleration correction at EKF2_OF_N_MIN
        self.range_pole = range_pole  # rad/s, the range height filter
        self.settings = FlowSettings()
        self.reset()

    def reset(self) -> None:
        self.active = False  # flow fused (EKF2's control_status opt_flow)
        self.rng_height = False  # the range is the height source now (rng_hgt)
        # set by the autopilot from its land detector each step (None: never told, the
        # ground's rules apply here, and the estimator makes no zero-gyro update)
        self.in_air: bool | None = None
        self.counter = 0
        self.gyro_bias = np.zeros(3)
        self.vel_body_lpf = np.zeros(2)
        self.terrain = math.nan  # m, NED z of the surface under the vehicle
        self.hagl_meas = math.nan  # m, the last range's height above the terrain
        self.last_range_usec: int | None = None
        self.last_fuse_usec: int | None = None
        self.last_sample_usec: int | None = None
        self.fused = 0
        self.starts = 0  # fusion starts (EKF2 "starting optical flow")
        self.rejected = 0  # samples not fused while active (quality, magnitude, tilt)
        self.innovation = 0.0  # m/s
        self.innovation_noise = math.nan  # m/s, the last fused sample's sigma (noise x range)
        self.rng_innovation = math.nan  # m, the last range height innovation (range height)

    def terrain_valid(self, t_us: int) -> bool:
        return self.terrain == self.terrain and self.last_range_usec is not None and \
            t_us - self.last_range_usec <= 1_000_000

    # -- range

    def range(self, est, d: float | None, time_usec: int) -> None:
        """One downward range reading (m along the body's down axis, None: no object)."""
        s = self.settings
        x = est.x
        r22 = 1.0 - 2.0 * (x[X_Q + 1] ** 2 + x[X_Q + 2] ** 2)
        z = float(x[X_P + 2])
        if d is None or not math.isfinite(d) or s.rng_ctrl == 0 and s.hgt_ref != HGT_REF_RANGE \
                or r22 <= COS_MAX_TILT:
            self.rng_height = False
            if not self.in_air and self.last_range_usec is None:
                self.terrain = z + s.min_rng
            return
        h = max(d * r22, s.min_rng)  # at least the ground clearance, EKF2_MIN_RNG
        dt = 0.05 if self.last_range_usec is None else \
            min(0.5, max(1e-3, (time_usec - self.last_range_usec) * 1e-6))
        if s.hgt_ref == HGT_REF_RANGE:
            self.terrain = 0.0  # the height is above the ground: terrain not observable
        elif not self.terrain_valid(time_usec):
            self.terrain = z + h
        self.last_range_usec = time_usec
        self.hagl_meas = h
        vh = math.hypot(float(x[X_V]), float(x[X_V + 1]))
        self.rng_height = (s.hgt_ref == HGT_REF_RANGE or s.rng_ctrl == 2
                           or (s.rng_ctrl == 1 and self.in_air and h < s.rng_a_hmax
                               and vh < s.rng_a_vmax))
        if self.rng_height:
            self.rng_innovation = (self.terrain - h) - z
            t_meas = float(time_usec - round(s.rng_delay_s * 1e6))
            ev_step(x, est.hist, t_meas, 0.0, 0.0, self.terrain - h, math.nan, False, True,
                    False, self.range_pole, 0.0, 0.0, dt, False)
        else:
            self.terrain += min(1.0, dt / TERRAIN_TAU_S) * (z + h - self.terrain)

    # -- flow

    def flow(self, est, f, time_usec: int) -> None:
        """One HIL_OPTICAL_FLOW sample (physics.optical_flow.FlowSample, sensor convention)."""
        s = self.settings
        if s.of_ctrl != 1:
            self.stop()
            return
        T = f.integration_us * 1e-6
        if not (0.0 < T <= 0.5):
            return
        flow_rate = np.array([-f.flow[0] / T, -f.flow[1] / T])
        gyro = np.array([-g / T for g in f.gyro])
        x = est.x
        ref = -(x[X_W:X_W + 3])  # IMU rate minus its bias, EKF2's sign
        if s.gyr_src == 1 or not (np.isfinite(gyro[0]) and np.isfinite(gyro[1])):
            gyro[0:2] = ref[0:2]
        if not np.isfinite(gyro[2]):
            gyro[2] = ref[2]
        self.gyro_bias = 0.99 * self.gyro_bias + 0.01 * np.clip(gyro - ref, -0.1, 0.1)
        comp = flow_rate - (gyro - self.gyro_bias)[0:2]
        r22 = 1.0 - 2.0 * (x[X_Q + 1] ** 2 + x[X_Q + 2] ** 2)
        z = float(x[X_P + 2])
        terrain_ok = self.terrain_valid(time_usec) or not self.in_air
        hagl = self.terrain - z if self.terrain == self.terrain else math.nan
        rng = max(hagl, s.min_rng, 0.01) / max(r22, 0.1) if hagl == hagl else s.min_rng
        vel_body = np.array([-comp[1] * rng, comp[0] * rng])
        if self.counter == 0:
            self.vel_body_lpf[:] = vel_body
        else:
            self.vel_body_lpf += 0.1 * (vel_body - self.vel_body_lpf)
        self.counter += 1
        t_meas = time_usec - f.integration_us // 2 - round(s.delay_s * 1e6)
        q_min = s.qmin if self.in_air else s.qmin_gnd
        quality_good = f.quality >= q_min
        finite = bool(np.all(np.isfinite(flow_rate)) and np.all(np.isfinite(comp)))
        magnitude_good = finite and float(np.hypot(*flow_rate)) <= s.max_rate and \
            float(np.hypot(*comp)) <= s.max_rate
        tilt_good = r22 > COS_MAX_TILT
        on_ground_hagl = s.min_rng if not self.in_air else hagl
        within = hagl == hagl and s.min_hgt <= max(hagl, on_ground_hagl) <= s.max_hgt
        good = quality_good and magnitude_good and tilt_good
        self.last_sample_usec = time_usec
        since = math.inf if self.last_fuse_usec is None else time_usec - self.last_fuse_usec
        if self.active:
            if not within:
                self.stop()
                return
            if good:
                self._fuse(est, float(t_meas), vel_body, f.quality, T, time_usec)
                self.innovation_noise = flow_noise(s, f.quality) * rng
            else:
                self.rejected += 1
            if time_usec - (self.last_fuse_usec or 0) > s.noaid_tout_s * 1e6:
                if self.in_air and quality_good and magnitude_good:
                    self._reset(est, float(t_meas), time_usec)
                else:
                    self.stop()
        elif within and good and self.counter > 10 and terrain_ok and \
                since > START_HOLDOFF_US:
            self._reset(est, float(t_meas), time_usec)
            self.active = True
            self.starts += 1

    def check_timeout(self, time_usec: int) -> None:
        """No flow sample for 7 s stops the fusion (EKF2's reset_timeout_max)."""
        if self.active and self.last_sample_usec is not None and \
                time_usec - self.last_sample_usec > RESET_TIMEOUT_US:
            self.stop()

    def _fuse(self, est, t_meas: float, vel_body, quality: int, T: float, t_us: int) -> None:
        w = self.pole * self.settings.n_min / flow_noise(self.settings, quality)
        self.innovation = flow_step(est.x, est.hist, t_meas, float(vel_body[0]),
                                    float(vel_body[1]), w, self.accel_gain * (w / self.pole) ** 2,
                                    min(max(T, 0.002), 0.1))
        self.last_fuse_usec = t_us
        self.fused += 1

    def _reset(self, est, t_meas: float, t_us: int) -> None:
        """The horizontal velocity on the low-passed flow velocity (EKF2 resetFlowFusion)."""
        flow_step(est.x, est.hist, t_meas, float(self.vel_body_lpf[0]),
                  float(self.vel_body_lpf[1]), -1.0, 0.0, 0.0)
        self.last_fuse_usec = t_us

    def stop(self) -> None:
        if self.active:
            self.active = False
            self.counter = 0

    def aiding(self, time_usec: int) -> bool:
        """Flow fused within EKF2_NOAID_TOUT (EKF2 is not dead-reckoning on the IMU alone)."""
        return self.last_fuse_usec is not None and \
            (time_usec - self.last_fuse_usec) * 1e-6 <= self.settings.noaid_tout_s
