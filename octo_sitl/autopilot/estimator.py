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
  - b_g: gyro bias, clamped to +-0.05 rad/s. At rest on the ground (the autopilot's land
    detector says landed) the zero-gyro update of EKF2 (zero_gyro_update.cpp) learns it
    directly from the gyro averaged over 0.2 s (`zero_gyro.py`): the tilt loop alone
    takes ~30 s, and meanwhile carries the bias error as a tilt (error / acc_gain).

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

External vision (motion capture, `vision_fusion.py`; EKF2_EV_CTRL, EKF2_HGT_REF 3,
EKF2_MAG_TYPE 5, EKF2_GPS_CTRL 0, EKF2_EV_DELAY, EKF2_NOAID_TOUT: `AidingSettings`): each
ODOMETRY pose corrects position, velocity and c_a per axis (third-order filter, triple pole
at ev_omega) and the heading, against the estimate at its measurement time; the first pose
resets position and heading. Optical flow + range (`flow_fusion.py`; EKF2_OF_*, EKF2_RNG_*,
EKF2_HGT_REF 2): the flow's body velocity corrects the horizontal velocity, c_a and the
tilt, the range the height or the terrain. Without GPS the geodetic origin and home come from
SET_GPS_GLOBAL_ORIGIN (`set_origin`). Measured in the room: docs/positioning.md.

Accelerometer bias, zero-velocity update, alignment (`accel_bias.py`, EKF2's delta-velocity
bias states and ZeroVelocityUpdate.cpp): a body-frame bias subtracted from every sample, its
thrust axis learnt from the height aiding (the cross axes tilt the levelled attitude instead
and are not observable at a steady heading); zero velocity fused at rest on the ground; the
tilt and heading re-aligned on the first 0.5 s of samples. `estimator_status.py` reports the
state as EKF2's estimator_status (ESTIMATOR_STATUS).

Accuracy against the plant's truth: docs/autopilot.md, "The estimator's accuracy".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.autopilot.accel_bias import AccelBiasLearning, Alignment, realign
from octo_sitl.autopilot.flow_fusion import HGT_REF_RANGE, FlowAiding
from octo_sitl.autopilot.gps_fusion import gps_step
from octo_sitl.autopilot.ins import (
    BARO_INIT,
    GAUSS_PER_TESLA,
    H_P,
    H_V,
    HIST,
    K_BARO_FUSE,
    N_H,
    N_X,
    X_BA,
    X_BARO_N,
    X_BARO_REF,
    X_BG,
    X_DECL,
    X_EUL,
    X_P,
    X_Q,
    X_V,
    X_W,
    EstimatorConfig,
    G,
    align,
    history_index,
    imu_step,
)
from octo_sitl.autopilot.vision_fusion import EV_HPOS, EV_VPOS, EV_YAW, ev_step, quaternion_yaw
from octo_sitl.autopilot.zero_gyro import ZeroGyroUpdate
from octo_sitl.physics.environment import Home, LocalProjection, earth_field
from octo_sitl.physics.mocap import MocapSample
from octo_sitl.physics.sensors import GpsSample, SensorSample

__all__ = ["Estimator", "EstimatorConfig", "EstimateHealth", "align", "gps_step", "imu_step",
           "ev_step"]

HGT_REF_VISION = 3  # EKF2_HGT_REF
MAG_ALPHA = 0.02  # low-pass of the magnetometer per reading (0.5 s at 100 Hz) for re-alignment
MAG_TYPE_NONE = 5  # EKF2_MAG_TYPE


@dataclass(frozen=True)
class AidingSettings:
    """The EKF2_* parameters the estimator honours (PX4 v1.15 names and meanings):
    gps_ctrl EKF2_GPS_CTRL (0: GPS not fused, else fused as before: horizontal position and
    3D velocity), ev_ctrl EKF2_EV_CTRL (bits 1 horizontal position, 2 vertical position,
    8 yaw; bit 4, velocity, is not fused), hgt_ref EKF2_HGT_REF (3 vision: the vision z is the
    height, the barometer only keeps its reference; else the barometer), mag_type
    EKF2_MAG_TYPE (5 none: no magnetometer heading), ev_delay_s EKF2_EV_DELAY, noaid_tout_s
    EKF2_NOAID_TOUT (dead reckoning keeps the position valid that long)."""

    gps_ctrl: int = 7
    ev_ctrl: int = 15
    hgt_ref: int = 0
    mag_type: int = 0
    ev_delay_s: float = 0.0
    noaid_tout_s: float = 5.0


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
        self.aiding = AidingSettings()
        self.x = np.zeros(N_X)
        self.hist = np.full((HIST, N_H), -1.0)
        self.meas = np.zeros(12)
        self.k = self.config.array()
        c = self.config
        self._gps_gains = np.array([c.gps_pos_gain, c.gps_vel_gain, c.gps_pv_gain,
                                    c.tilt_gain])
        self.flow = FlowAiding()  # optical flow + range (flow_fusion.py; its settings there)
        self.zero_gyro = ZeroGyroUpdate()  # the gyro bias at rest (zero_gyro.py)
        self.bias_learning = AccelBiasLearning()  # EKF2_ABL_* limits (accel_bias.py)
        self.alignment = Alignment()  # the averaged initial tilt (accel_bias.py)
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
        self.gps_vel_innovation = 0.0  # m/s, last velocity innovation (largest axis)
        self.imu_ok = False
        self.accel_ok = False
        self.gyro_ok = False
        self.samples = 0
        self.baro_altitude = math.nan  # m AMSL, last reading
        self.ev_started = False  # a vision pose has been fused (position from it)
        self.last_ev_usec: int | None = None  # receipt stamp of the last pose fused
        self.ev_fused = 0
        self.ev_innovation = 0.0  # m, last horizontal position innovation
        self.origin_set = False  # home from SET_GPS_GLOBAL_ORIGIN (not from a GPS fix)
        self.flow.reset()
        self._mag: tuple[float, ...] | None = None  # the good magnetometer, low-passed, T
        self._mag_n = 0  # readings in it
        self._aux: tuple = (None, None)  # the next step's flow sample and range reading
        self.zero_gyro.reset()
        self.bias_learning.reset()
        self.alignment.reset()

    def configure(self, aiding: AidingSettings) -> None:
        """Apply the EKF2_* settings (at the next step; a change of source starts anew)."""
        self.aiding = aiding

    @property
    def gps_fused(self) -> bool:
        return self.aiding.gps_ctrl != 0

    @property
    def _has_horizontal(self) -> bool:
        """A horizontal position source has been fused (GPS home, or vision)."""
        return (self.gps_fused and self.home is not None and not self.origin_set) or \
            self.ev_started or self.flow.starts > 0

    def queue_flow(self, flow, range_down) -> None:
        """The optical flow sample (physics.optical_flow.FlowSample) and the downward range
        reading (physics.rangefinder.RangeSample) that arrived with the next IMU sample: fused
        by the next `update` (the autopilot's runner hands them over before its step)."""
        self._aux = (flow, range_down)

    # -- per step

    def update(self, s: SensorSample, gps: GpsSample | None,
               vision: MocapSample | None = None) -> None:
        """Advance to `s.time_usec` with the IMU sample (and a GPS fix or a vision pose, if
        one arrived; the pose's time_usec is its receipt stamp, as PX4 stamps ODOMETRY)."""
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
            m0 = self._mag
            # averaged for the heading re-alignments (a running mean, then a low-pass): one
            # reading's noise is ~1 deg of heading (4e-3 G on the 0.22 G horizontal field)
            self._mag_n += 1
            a = max(MAG_ALPHA, 1.0 / self._mag_n)
            self._mag = (mx, my, mz) if m0 is None else tuple(
                m0[i] + a * (v - m0[i]) for i, v in enumerate((mx, my, mz)))
        if not acc_ok:
            ax, ay, az = 0.0, 0.0, -G
        if not gyr_ok:
            gx = gy = gz = 0.0
        if not mag_ok:
            mx = my = mz = 0.0
        if not self.aligned and acc_ok:
            align(self.x, ax, ay, az, mx, my, mz, self.declination, False)
            self.aligned = True
        elif acc_ok and dt > 0.0 and not self.alignment.done:
            mean = self.alignment.add((ax, ay, az), self._mag, dt)
            if mean is not None:
                use_mag = self.aiding.mag_type != MAG_TYPE_NONE and not self.ev_started
                realign(self.x, mean[0], mean[1] if use_mag else None, self.declination)
        baro = s.pressure_altitude
        baro_dt = 0.0
        if s.baro_updated and baro == baro and -1000.0 < baro < 20000.0:
            last = self.last_baro_usec
            baro_dt = 0.02 if last is None else max(1e-3, (t - last) * 1e-6)
            self.last_baro_usec = t
            self.baro_altitude = baro
        mag_fuse = mag_ok and self.aiding.mag_type != MAG_TYPE_NONE
        # vision height reference: the barometer takes over while the poses are missing (its
        # reference is the floor at the start, as the room's z), as EKF2 falls back
        vision_height = self.aiding.hgt_ref == HGT_REF_VISION and self.ev_started and \
            self.vision_recent
        range_height = self.flow.settings.hgt_ref == HGT_REF_RANGE and self.flow.rng_height
        self.k[K_BARO_FUSE] = 0.0 if vision_height or range_height else 1.0
        self.bias_learning.step(self.k, (ax, ay, az), (gx, gy, gz), dt)
        imu_step(self.x, self.hist, self._slot, float(t), ax, ay, az, gx, gy, gz, mx, my, mz,
                 mag_fuse, baro, baro_dt, dt, self.k, self.meas)
        self._slot = (self._slot + 1) % HIST
        if gyr_ok and acc_ok and dt > 0.0:  # the land detector's word: flow.in_air False
            self.zero_gyro.step(self.x, self.flow.in_air is False, (gx, gy, gz),
                                math.sqrt(ax * ax + ay * ay + az * az), dt, self.hist)
        if gps is not None:
            self._gps(gps, mx, my, mz, mag_fuse)
        if vision is not None and self.aiding.ev_ctrl & (EV_HPOS | EV_VPOS | EV_YAW):
            self._vision(vision)
        flow, rng = self._aux
        if flow is not None or rng is not None:
            self._aux = (None, None)
            self._flow(flow, rng, t)
        self.flow.check_timeout(t)
        if not self._has_horizontal:  # no horizontal position before a source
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

    def _vision(self, v: MocapSample) -> None:
        """Fuse one external-vision pose (vision_fusion.py) and publish the state anew."""
        a = self.aiding
        n, e, d = v.position
        if not all(math.isfinite(c) for c in (n, e, d)):
            return
        yaw = quaternion_yaw(v.quaternion)
        reset = not self.ev_started
        dt_ev = 0.01 if self.last_ev_usec is None else (v.time_usec - self.last_ev_usec) * 1e-6
        c = self.config
        t_meas = float(v.time_usec - round(a.ev_delay_s * 1e6))
        self.ev_innovation = ev_step(
            self.x, self.hist, t_meas, n, e, d, yaw, bool(a.ev_ctrl & EV_HPOS),
            bool(a.ev_ctrl & EV_VPOS), bool(a.ev_ctrl & EV_YAW), c.ev_omega, c.ev_yaw_gain,
            c.ev_bias_gain, dt_ev, reset)
        self.ev_started = self.ev_started or bool(a.ev_ctrl & EV_HPOS)
        self.last_ev_usec = v.time_usec
        self.ev_fused += 1
        x, m = self.x, self.meas
        for i in range(3):
            m[i], m[3 + i], m[6 + i] = x[X_P + i], x[X_V + i], x[X_EUL + i]

    def _flow(self, flow, rng, t: int) -> None:
        """Fuse a range reading and a flow sample (flow_fusion.py); publish the state anew."""
        if rng is not None:
            self.flow.range(self, rng.distance, rng.time_usec)
        if flow is not None:
            self.flow.flow(self, flow, flow.time_usec)
        x, m = self.x, self.meas
        for i in range(3):
            m[i], m[3 + i] = x[X_P + i], x[X_V + i]

    def set_origin(self, latitude_deg: float, longitude_deg: float, altitude_m: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: the local frame's geodetic origin where GPS does not give
        it (PX4 v1.15 EKF2.cpp, VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN -> setEkfGlobalOrigin).
        Home is set there too (commander sets home at the vehicle's position once the global
        position is valid; the vehicle starts at the room's origin); where the magnetometer is
        fused the heading is re-aligned with the origin's declination. False when refused
        (invalid numbers, or GPS already gives the origin)."""
        if not (math.isfinite(latitude_deg) and math.isfinite(longitude_deg)
                and math.isfinite(altitude_m) and abs(latitude_deg) <= 90.0
                and abs(longitude_deg) <= 180.0):
            return False
        if self.home is not None and not self.origin_set:
            return False  # the GPS set it
        self.home = Home(latitude_deg, longitude_deg, altitude_m)
        self.projection = LocalProjection(self.home)
        self.declination = earth_field(self.home).declination
        self.x[X_DECL] = self.declination
        self.origin_set = True
        if self._mag is not None and self.aiding.mag_type != MAG_TYPE_NONE:
            # the heading re-aligned with the origin's declination, as on a GPS home (the
            # magnetometer term alone takes ~5 s to remove the 3 deg of Zurich's declination)
            align(self.x, 0.0, 0.0, -G, *self._mag, self.declination, True)
        return True

    def _gps(self, g: GpsSample, mx: float, my: float, mz: float, mag_ok: bool) -> None:
        self.last_gps = g
        if not self.gps_good(g) or not self.gps_fused or self.origin_set:
            return
        t = g.time_usec
        if self.home is None:
            self.home = Home(g.latitude_deg, g.longitude_deg, g.altitude_m)
            self.projection = LocalProjection(self.home)
            self.declination = earth_field(self.home).declination
            self.x[X_DECL] = self.declination
            if mag_ok and self._mag is not None:  # yaw re-alignment with the declination
                align(self.x, 0.0, 0.0, -G, *self._mag, self.declination, True)  # (as EKF2)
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
        best = history_index(self.hist, float(t - round(self.gps_delay * 1e6)))
        if best >= 0:
            self.gps_vel_innovation = max(abs(g.velocity[i] - self.hist[best, H_V + i])
                                          for i in range(3))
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
        """A local position exists: GPS (home set), external vision or optical flow, each
        fused within EKF2_NOAID_TOUT (5 s: EKF2 dead-reckons that long on the IMU after its
        last horizontal aiding, ekf_helper.cpp; measured on PX4 v1.15.4's ULog of MAVSDK's
        failure_injection: GPS off at 18.1 s, position valid until 23.1 s)."""
        t = self.time_usec
        if self.flow.aiding(t):
            return True
        if self.ev_started and self.last_ev_usec is not None and \
                (t - self.last_ev_usec) * 1e-6 <= self.aiding.noaid_tout_s:
            return True
        return (self.gps_fused and not self.origin_set and self.home is not None
                and self.last_good_gps_usec is not None
                and (t - self.last_good_gps_usec) * 1e-6 <= self.aiding.noaid_tout_s)

    @property
    def vision_recent(self) -> bool:
        """A vision pose was fused within 0.5 s (the aiding is active, not dead reckoning)."""
        return self.last_ev_usec is not None and (self.time_usec - self.last_ev_usec) <= 500_000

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
    def accel_bias(self) -> tuple[float, float, float]:
        """The accelerometer bias estimate, m/s^2, FRD body (accel_bias.py)."""
        return (float(self.x[X_BA]), float(self.x[X_BA + 1]), float(self.x[X_BA + 2]))

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        return (float(self.x[X_BG]), float(self.x[X_BG + 1]), float(self.x[X_BG + 2]))

    def geodetic(self) -> tuple[float, float, float]:
        """(latitude deg, longitude deg, altitude AMSL m) of the estimate (NaN before home)."""
        if self.projection is None:
            return (math.nan, math.nan, math.nan)
        return self.projection.to_geodetic(*self.position)
