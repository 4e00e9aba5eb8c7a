"""Sensor models for the PX4 bridge: IMU, barometer, magnetometer and GPS (SPEC §7).

All noise comes from one seeded `numpy.random.Generator`, drawn in a fixed pattern (the same
number of normals every IMU step, whether or not a slower sensor is due), so a seed fixes the
whole sensor stream. With `noise=False` every sensor reads the truth (GPS keeps its delay).

Models (SI inside; frames FRD for body quantities, NED for world ones):
- accelerometer: specific force + Gauss-Markov bias + white noise,
- gyroscope: body rates + Gauss-Markov bias + white noise,
- magnetometer: R^T B_NED (Earth field at home) + white noise,
- barometer: ISA pressure at the altitude AMSL + constant bias + white noise, ISA temperature,
- GPS: position and velocity delayed by `delay`, white noise plus a Gauss-Markov position
  error, reported accuracy eph/epv, fix 3.
White noise of density N (unit/sqrt(Hz)) sampled at rate f has sigma = N sqrt(f) (as
Gazebo's sensor plugins). A Gauss-Markov process with stationary sigma s and correlation time
tau steps as b <- phi b + s sqrt(1 - phi^2) n, phi = exp(-dt / tau); it starts from a draw of
its stationary distribution (a turn-on bias).

Configuration: the `sensors:` section of the airframe YAML (all keys optional; defaults below,
from SPEC §7 where it names a value).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from octo_sitl.errors import ConfigError
from octo_sitl.physics.environment import (
    DEFAULT_WMM_YEAR,
    GAUSS_PER_TESLA,
    Home,
    LocalProjection,
    MagneticField,
    isa_altitude,
    isa_pressure,
    isa_temperature,
)

DEFAULT_SEED = 1


@dataclass(frozen=True)
class GaussMarkov:
    """First-order Gauss-Markov process: stationary sigma (unit of the sensor), tau (s)."""

    sigma: float
    tau: float


@dataclass(frozen=True)
class SensorConfig:
    """Sensor model parameters, SI (magnetic quantities in T)."""

    seed: int = DEFAULT_SEED
    accel_noise_density: float = 6.4e-3  # m/s^2/sqrt(Hz), SPEC §7 (Gazebo-classic)
    accel_bias: GaussMarkov = GaussMarkov(0.05, 300.0)  # m/s^2, s
    gyro_noise_density: float = 8.7e-4  # rad/s/sqrt(Hz), SPEC §7
    gyro_bias: GaussMarkov = GaussMarkov(1.0e-3, 1000.0)  # rad/s, s
    mag_rate: float = 100.0  # Hz
    mag_noise_density: float = 4.0e-4 / GAUSS_PER_TESLA  # T/sqrt(Hz), SPEC §7: 4e-4 G/sqrt(Hz)
    mag_field: MagneticField | None = None  # None: the World Magnetic Model at home
    wmm_year: float = DEFAULT_WMM_YEAR  # decimal year for the WMM
    baro_rate: float = 50.0  # Hz
    baro_noise: float = 1.0  # Pa per sample, SPEC §7
    baro_bias: float = 0.0  # Pa
    gps_rate: float = 10.0  # Hz (issue 3; PX4 accepts 5-10 Hz)
    gps_delay: float = 0.1  # s
    gps_noise_horizontal: float = 0.05  # m per sample
    gps_noise_vertical: float = 0.1  # m per sample
    gps_velocity_noise: float = 0.05  # m/s per sample and axis
    gps_error_horizontal: GaussMarkov = GaussMarkov(0.2, 100.0)  # m, s (slow position error)
    gps_error_vertical: GaussMarkov = GaussMarkov(0.3, 100.0)  # m, s
    gps_eph: float = 0.5  # reported horizontal accuracy, m (PX4 needs <= 3 m)
    gps_epv: float = 0.8  # reported vertical accuracy, m (PX4 needs <= 5 m)
    gps_satellites: int = 10
    gps_fix_type: int = 3  # 3D fix

    @classmethod
    def from_airframe(cls, airframe: Any) -> SensorConfig:
        """Parse the `sensors:` section of `airframe.document` (errors name file and key)."""
        doc = getattr(airframe, "document", {}) or {}
        return cls.from_document(doc.get("sensors", {}), str(getattr(airframe, "source", "?")))

    @classmethod
    def from_document(cls, section: Any, where: str) -> SensorConfig:
        """Parse a `sensors:` mapping; `where` names the file in errors."""
        if section is None:
            section = {}
        r = _Section(section, where, "sensors")
        d = cls()
        seed = r.get("seed", d.seed)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"{where}: sensors.seed must be an integer >= 0, got {seed!r}")

        def gm(path: str, unit: str, default: GaussMarkov, scale: float = 1.0) -> GaussMarkov:
            return GaussMarkov(
                r.number(f"{path}.bias_sigma_{unit}", default.sigma / scale, nonneg=True) * scale,
                r.number(f"{path}.bias_correlation_time_s", default.tau, positive=True))

        field_spec = r.get("magnetometer.field", "wmm")
        if field_spec == "wmm":
            field = None
        elif isinstance(field_spec, dict):
            f = _Section(field_spec, where, "sensors.magnetometer.field")
            field = MagneticField.from_degrees(
                f.number("declination_deg"), f.number("inclination_deg"),
                f.number("strength_gauss", positive=True), "sensors.magnetometer.field")
            if abs(field.inclination) > math.pi / 2:
                raise ConfigError(f"{where}: sensors.magnetometer.field.inclination_deg must "
                                  f"be in [-90, 90]")
        else:
            raise ConfigError(f"{where}: sensors.magnetometer.field must be 'wmm' or a mapping "
                              f"with declination_deg, inclination_deg, strength_gauss; got "
                              f"{field_spec!r}")
        sats = r.get("gps.satellites", d.gps_satellites)
        if isinstance(sats, bool) or not isinstance(sats, int) or not 0 <= sats <= 255:
            raise ConfigError(f"{where}: sensors.gps.satellites must be an integer in "
                              f"[0, 255], got {sats!r}")
        g = 1.0 / GAUSS_PER_TESLA
        cfg = cls(
            seed=seed,
            accel_noise_density=r.number("accelerometer.noise_density_m_s2_sqrtHz",
                                         d.accel_noise_density, nonneg=True),
            accel_bias=gm("accelerometer", "m_s2", d.accel_bias),
            gyro_noise_density=r.number("gyroscope.noise_density_rad_s_sqrtHz",
                                        d.gyro_noise_density, nonneg=True),
            gyro_bias=gm("gyroscope", "rad_s", d.gyro_bias),
            mag_rate=r.number("magnetometer.rate_hz", d.mag_rate, positive=True),
            mag_noise_density=r.number("magnetometer.noise_density_gauss_sqrtHz",
                                       d.mag_noise_density / g, nonneg=True) * g,
            mag_field=field,
            wmm_year=r.number("magnetometer.wmm_decimal_year", d.wmm_year, positive=True),
            baro_rate=r.number("barometer.rate_hz", d.baro_rate, positive=True),
            baro_noise=r.number("barometer.noise_Pa", d.baro_noise, nonneg=True),
            baro_bias=r.number("barometer.bias_Pa", d.baro_bias),
            gps_rate=r.number("gps.rate_hz", d.gps_rate, positive=True),
            gps_delay=r.number("gps.delay_s", d.gps_delay, nonneg=True),
            gps_noise_horizontal=r.number("gps.position_noise_horizontal_m",
                                          d.gps_noise_horizontal, nonneg=True),
            gps_noise_vertical=r.number("gps.position_noise_vertical_m",
                                        d.gps_noise_vertical, nonneg=True),
            gps_velocity_noise=r.number("gps.velocity_noise_m_s", d.gps_velocity_noise,
                                        nonneg=True),
            gps_error_horizontal=GaussMarkov(
                r.number("gps.position_error_horizontal_sigma_m", d.gps_error_horizontal.sigma,
                         nonneg=True),
                r.number("gps.position_error_correlation_time_s", d.gps_error_horizontal.tau,
                         positive=True)),
            gps_error_vertical=GaussMarkov(
                r.number("gps.position_error_vertical_sigma_m", d.gps_error_vertical.sigma,
                         nonneg=True),
                r.number("gps.position_error_correlation_time_s", d.gps_error_vertical.tau,
                         positive=True)),
            gps_eph=r.number("gps.reported_eph_m", d.gps_eph, positive=True),
            gps_epv=r.number("gps.reported_epv_m", d.gps_epv, positive=True),
            gps_satellites=sats,
        )
        if cfg.gps_delay > 2.0:
            raise ConfigError(f"{where}: sensors.gps.delay_s must be <= 2 s, got "
                              f"{cfg.gps_delay}")
        return cfg


class _Section:
    """Typed access to a nested YAML mapping; errors name the file and the full key."""

    def __init__(self, doc: Any, where: str, prefix: str) -> None:
        if not isinstance(doc, dict):
            raise ConfigError(f"{where}: {prefix} must be a mapping, got {doc!r}")
        self.doc = doc
        self.where = where
        self.prefix = prefix

    def get(self, path: str, default: Any = ...) -> Any:
        node: Any = self.doc
        parts = path.split(".")
        for i, part in enumerate(parts):
            if not isinstance(node, dict):
                key = ".".join([self.prefix, *parts[:i]])
                raise ConfigError(f"{self.where}: {key} must be a mapping, got {node!r}")
            if part not in node:
                if default is not ...:
                    return default
                raise ConfigError(f"{self.where}: missing key {self.prefix}.{path}")
            node = node[part]
        return node

    def number(self, path: str, default: Any = ..., *, positive: bool = False,
               nonneg: bool = False) -> float:
        v = self.get(path, default)
        key = f"{self.prefix}.{path}"
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{self.where}: {key} must be a finite number, got {v!r}")
        if positive and not v > 0:
            raise ConfigError(f"{self.where}: {key} must be > 0, got {v!r}")
        if nonneg and v < 0:
            raise ConfigError(f"{self.where}: {key} must be >= 0, got {v!r}")
        return float(v)


@dataclass(frozen=True, slots=True)
class Truth:
    """True vehicle state at a sample time (SI): NED position/velocity, body->NED quaternion
    (w, x, y, z), FRD body rates and specific force."""

    position: tuple[float, float, float]  # m, NED from home
    velocity: tuple[float, float, float]  # m/s, NED
    quaternion: tuple[float, float, float, float]
    body_rates: tuple[float, float, float]  # rad/s, FRD
    specific_force: tuple[float, float, float]  # m/s^2, FRD (at rest level: z = -g)


@dataclass(frozen=True, slots=True)
class SensorSample:
    """One IMU-rate sample (SI). `mag_updated` / `baro_updated` say whether those sensors
    produced a new reading at this time (otherwise their fields repeat the last one)."""

    time_usec: int
    accel: tuple[float, float, float]  # m/s^2, FRD
    gyro: tuple[float, float, float]  # rad/s, FRD
    mag: tuple[float, float, float]  # T, FRD
    pressure: float  # Pa, static
    pressure_altitude: float  # m AMSL, ISA altitude of `pressure`
    temperature: float  # K
    mag_updated: bool
    baro_updated: bool


@dataclass(frozen=True, slots=True)
class GpsSample:
    """One GPS fix (SI): WGS-84-like latitude/longitude (deg), altitude AMSL (m), NED velocity,
    reported accuracies (m), fix type and satellites."""

    time_usec: int
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    velocity: tuple[float, float, float]  # m/s, NED
    eph: float  # m
    epv: float  # m
    fix_type: int
    satellites: int


_K = 25  # normals drawn per IMU step (see SensorSuite._draw)
_BLOCK = 256  # IMU steps per block of normals


# With noise off, every reading still alternates by a few float32 steps around the truth:
# PX4's sensor voter (src/lib/sensor/... DataValidator, VALUE_EQUAL_COUNT_DEFAULT = 100)
# flags a sensor whose value repeats exactly 100 times as STALE and switches away from it (seen
# with a clean barometer and magnetometer at rest: "BARO #0 failed: STALE!", and a 0.3 m height
# error in EKF2). Real sensors never repeat; these amplitudes are far below any noise model.
DITHER_ACCEL = 1e-5  # m/s^2 (float32 step at 9.81: 9.5e-7)
DITHER_GYRO = 1e-6  # rad/s
DITHER_MAG = 1e-10  # T (1e-6 gauss; float32 step at 0.5 G: 3e-8 G)
DITHER_BARO = 0.05  # Pa (4 mm; float32 step at 955 hPa: 0.006 Pa)


class SensorSuite:
    """All sensors of the vehicle, sampled once per lockstep step.

    Call `sample(time_usec, truth)` every step, then `gps(time_usec)` (which reads the delayed
    truth recorded by `sample`). `reset()` restores the seeded initial state.
    """

    def __init__(self, config: SensorConfig, home: Home, field: MagneticField, *,
                 step: float, noise: bool = True, seed: int | None = None) -> None:
        if not step > 0:
            raise ValueError(f"sensor step must be > 0 s, got {step}")
        self.config = config
        self.home = home
        self.field = field
        self.step = step
        self.noise = noise
        self.seed = config.seed if seed is None else seed
        self.projection = LocalProjection(home)
        self._field_ned = tuple(float(v) for v in field.ned)
        c = config
        rate = 1.0 / step
        self._sig_acc = c.accel_noise_density * math.sqrt(rate)
        self._sig_gyr = c.gyro_noise_density * math.sqrt(rate)
        self._sig_mag = c.mag_noise_density * math.sqrt(c.mag_rate)
        self._phi_acc, self._drv_acc = _gm_step(c.accel_bias, step)
        self._phi_gyr, self._drv_gyr = _gm_step(c.gyro_bias, step)
        self._gps_period_us = max(1, round(1e6 / c.gps_rate))
        self._mag_period_us = max(1, round(1e6 / c.mag_rate))
        self._baro_period_us = max(1, round(1e6 / c.baro_rate))
        gps_dt = 1.0 / c.gps_rate
        self._phi_gh, self._drv_gh = _gm_step(c.gps_error_horizontal, gps_dt)
        self._phi_gv, self._drv_gv = _gm_step(c.gps_error_vertical, gps_dt)
        self._delay_us = round(c.gps_delay * 1e6)
        self._history: deque[tuple[int, tuple[float, ...], tuple[float, ...]]] = deque(
            maxlen=int(math.ceil(c.gps_delay / step)) + 3)
        self.reset()

    def reset(self) -> None:
        """Back to the seeded start: same biases, same noise sequence."""
        self._rng = np.random.default_rng(self.seed)
        self._rows: list[list[float]] = []
        self._row = _BLOCK
        c = self.config
        if self.noise:
            init = self._rng.standard_normal(9).tolist()
            self._b_acc = [c.accel_bias.sigma * v for v in init[0:3]]
            self._b_gyr = [c.gyro_bias.sigma * v for v in init[3:6]]
            self._e_gps = [c.gps_error_horizontal.sigma * init[6],
                           c.gps_error_horizontal.sigma * init[7],
                           c.gps_error_vertical.sigma * init[8]]
        else:
            self._b_acc = [0.0, 0.0, 0.0]
            self._b_gyr = [0.0, 0.0, 0.0]
            self._e_gps = [0.0, 0.0, 0.0]
        self._dither = self._dither_mag = self._dither_baro = 1.0  # signs, noise off
        self._next_mag_us: int | None = None
        self._next_baro_us: int | None = None
        self._next_gps_us: int | None = None
        self._mag = (0.0, 0.0, 0.0)
        self._pressure = 0.0
        self._pressure_alt = 0.0
        self._temperature = 0.0
        self._history.clear()
        self._row_now: list[float] = [0.0] * _K

    def _draw(self) -> list[float]:
        """The next step's _K standard normals: [0:3] accel white, [3:6] accel bias drive,
        [6:9] gyro white, [9:12] gyro bias drive, [12:15] mag, [15] baro, [16:19] GPS
        position white, [19:22] GPS velocity, [22:25] GPS error drive."""
        if self._row >= _BLOCK:
            self._rows = self._rng.standard_normal((_BLOCK, _K)).tolist()
            self._row = 0
        row = self._rows[self._row]
        self._row += 1
        return row

    def sample(self, time_usec: int, truth: Truth) -> SensorSample:
        """The IMU sample at `time_usec` (+ mag/baro when due) from `truth`."""
        f = truth.specific_force
        w = truth.body_rates
        if self.noise:
            n = self._draw()
            self._row_now = n
            ba, bg = self._b_acc, self._b_gyr
            sa, sg = self._sig_acc, self._sig_gyr
            accel = (f[0] + ba[0] + sa * n[0], f[1] + ba[1] + sa * n[1],
                     f[2] + ba[2] + sa * n[2])
            gyro = (w[0] + bg[0] + sg * n[6], w[1] + bg[1] + sg * n[7],
                    w[2] + bg[2] + sg * n[8])
            pa, da, pg, dg = self._phi_acc, self._drv_acc, self._phi_gyr, self._drv_gyr
            for i in range(3):
                ba[i] = pa * ba[i] + da * n[3 + i]
                bg[i] = pg * bg[i] + dg * n[9 + i]
        else:  # the truth, dithered so that PX4 never sees a repeating value
            self._dither = -self._dither
            da, dg = DITHER_ACCEL * self._dither, DITHER_GYRO * self._dither
            accel = (float(f[0]) + da, float(f[1]) + da, float(f[2]) + da)
            gyro = (float(w[0]) + dg, float(w[1]) + dg, float(w[2]) + dg)

        p = truth.position
        self._history.append((time_usec, tuple(p), tuple(truth.velocity)))

        mag_due = self._next_mag_us is None or time_usec >= self._next_mag_us
        if mag_due:
            self._next_mag_us = _advance(self._next_mag_us, time_usec, self._mag_period_us)
            self._mag = self._magnetometer(truth.quaternion)
        baro_due = self._next_baro_us is None or time_usec >= self._next_baro_us
        if baro_due:
            self._next_baro_us = _advance(self._next_baro_us, time_usec, self._baro_period_us)
            self._barometer(p[2])
        return SensorSample(time_usec, accel, gyro, self._mag, self._pressure,
                            self._pressure_alt, self._temperature, mag_due, baro_due)

    def _magnetometer(self, q: tuple[float, float, float, float]) -> tuple[float, float, float]:
        """R^T B_NED (+ noise), T, FRD."""
        qw, qx, qy, qz = q
        bx, by, bz = self._field_ned
        mx = ((1.0 - 2.0 * (qy * qy + qz * qz)) * bx + 2.0 * (qx * qy + qw * qz) * by
              + 2.0 * (qx * qz - qw * qy) * bz)
        my = (2.0 * (qx * qy - qw * qz) * bx + (1.0 - 2.0 * (qx * qx + qz * qz)) * by
              + 2.0 * (qy * qz + qw * qx) * bz)
        mz = (2.0 * (qx * qz + qw * qy) * bx + 2.0 * (qy * qz - qw * qx) * by
              + (1.0 - 2.0 * (qx * qx + qy * qy)) * bz)
        if self.noise:
            n, s = self._row_now, self._sig_mag
            return mx + s * n[12], my + s * n[13], mz + s * n[14]
        self._dither_mag = -self._dither_mag
        d = DITHER_MAG * self._dither_mag
        return mx + d, my + d, mz + d

    def _barometer(self, down: float) -> None:
        alt = self.home.altitude_m - down
        p = isa_pressure(alt) + self.config.baro_bias
        if self.noise:
            p += self.config.baro_noise * self._row_now[15]
        else:
            self._dither_baro = -self._dither_baro
            p += DITHER_BARO * self._dither_baro
        self._pressure = p
        self._pressure_alt = isa_altitude(p)
        self._temperature = isa_temperature(alt)

    @property
    def gps_slow_error(self) -> tuple[float, float, float]:
        """The GPS's Gauss-Markov position error now (NED, m): the part of its error that no
        estimator fusing this GPS can remove (white noise and delay aside)."""
        return (self._e_gps[0], self._e_gps[1], self._e_gps[2])

    def gps(self, time_usec: int) -> GpsSample | None:
        """The GPS fix at `time_usec` when one is due (call after `sample` of that step)."""
        if self._next_gps_us is not None and time_usec < self._next_gps_us:
            return None
        self._next_gps_us = _advance(self._next_gps_us, time_usec, self._gps_period_us)
        target = time_usec - self._delay_us
        pos, vel = self._history[0][1], self._history[0][2]
        for t, p_, v_ in reversed(self._history):
            if t <= target:
                pos, vel = p_, v_
                break
        n_, e_, d_ = pos
        vn, ve, vd = vel
        if self.noise:
            c, e, r = self.config, self._e_gps, self._row_now
            e[0] = self._phi_gh * e[0] + self._drv_gh * r[22]
            e[1] = self._phi_gh * e[1] + self._drv_gh * r[23]
            e[2] = self._phi_gv * e[2] + self._drv_gv * r[24]
            n_ += e[0] + c.gps_noise_horizontal * r[16]
            e_ += e[1] + c.gps_noise_horizontal * r[17]
            d_ += e[2] + c.gps_noise_vertical * r[18]
            s = c.gps_velocity_noise
            vn, ve, vd = vn + s * r[19], ve + s * r[20], vd + s * r[21]
        lat, lon, alt = self.projection.to_geodetic(n_, e_, d_)
        c = self.config
        return GpsSample(time_usec, lat, lon, alt, (float(vn), float(ve), float(vd)),
                         c.gps_eph, c.gps_epv, c.gps_fix_type, c.gps_satellites)


def _gm_step(gm: GaussMarkov, dt: float) -> tuple[float, float]:
    """(phi, drive sigma) of a Gauss-Markov process stepped by dt."""
    phi = math.exp(-dt / gm.tau)
    return phi, gm.sigma * math.sqrt(max(0.0, 1.0 - phi * phi))


def _advance(next_us: int | None, now_us: int, period_us: int) -> int:
    """Next due time after a sample at now_us (keeps the average rate, never falls behind)."""
    nxt = (now_us if next_us is None else next_us) + period_us
    return nxt if nxt > now_us else now_us + period_us
