"""Dryden turbulence, low altitude (MIL-F-8785C §3.7.2 / MIL-HDBK-1797 Appendix A), seeded.

Low-altitude model (heights in feet, valid 10..1000 ft; the octorotor flies below 10 ft, so
the height is held at that floor unless asked otherwise):

  sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
  L_w = h,            L_u = L_v = h / (0.177 + 0.000823 h)^1.2

with W20 the wind speed at 20 ft: light 15 kt, moderate 30 kt, severe 45 kt. Spectra of the
gust velocity (MIL-F-8785C forms, one-sided per rad/s of temporal frequency omega = Omega V,
each integrating to sigma^2 over [0, inf)):

  Phi_u(omega) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u omega / V)^2)
  Phi_v(omega) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v omega / V)^2) / (1 + (L_v omega / V)^2)^2
  Phi_w: Phi_v with sigma_w, L_w

Taylor's frozen field: the turbulence is convected past the vehicle at the airspeed V, here
the mean wind speed (the vehicle hovers), at least MIN_AIRSPEED_M_S. The shaping filters
  H_u(s) = sigma_u sqrt(2 L_u / V) / (1 + (L_u / V) s)
  H_v(s) = sigma_v sqrt(L_v / V) (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)^2
driven by unit-intensity white noise give these spectra; they are sampled exactly (the state
transition and the integrated noise covariance, Van Loan 1978), so the samples are the
continuous process at the sample times. u is along the mean wind (north if there is none),
v to its right, w down: rotated into NED by `gust_ned`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.errors import ConfigError

FT = 0.3048  # m
KNOT = 0.514444  # m/s
W20_KNOTS = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
INTENSITIES = tuple(W20_KNOTS)
MIN_HEIGHT_M = 10.0 * FT  # the low-altitude model's floor
MAX_HEIGHT_M = 1000.0 * FT
MIN_AIRSPEED_M_S = 1.0
BURN_IN_TAU = 8.0  # filter time constants run before the first sample (start transient e^-16)


@dataclass(frozen=True)
class Dryden:
    """Intensities sigma (m/s), scale lengths L (m) and the airspeed V (m/s) of the model."""

    sigma_u: float
    sigma_v: float
    sigma_w: float
    length_u: float
    length_v: float
    length_w: float
    airspeed: float

    @classmethod
    def low_altitude(cls, intensity: str, airspeed: float,
                     height: float = MIN_HEIGHT_M) -> Dryden:
        """The MIL-F-8785C low-altitude model at `height` m (clamped to 10..1000 ft)."""
        if intensity not in W20_KNOTS:
            raise ConfigError(f"gust intensity must be one of {INTENSITIES}, got {intensity!r}")
        if not (math.isfinite(airspeed) and math.isfinite(height)):
            raise ConfigError("Dryden model: airspeed and height must be finite")
        h = min(max(height, MIN_HEIGHT_M), MAX_HEIGHT_M) / FT
        k = 0.177 + 0.000823 * h
        sigma_w = 0.1 * W20_KNOTS[intensity] * KNOT
        sigma_uv = sigma_w / k**0.4
        length_uv = h / k**1.2 * FT
        return cls(sigma_uv, sigma_uv, sigma_w, length_uv, length_uv, h * FT,
                   max(abs(airspeed), MIN_AIRSPEED_M_S))

    def psd(self, axis: str, f: np.ndarray) -> np.ndarray:
        """One-sided PSD of the gust velocity on `axis` (u, v, w) at f Hz, (m/s)^2 / Hz
        (= 2 pi Phi(2 pi f), what scipy.signal.welch estimates)."""
        sigma, length = self._axis(axis)
        x = 2.0 * math.pi * np.asarray(f, dtype=float) * length / self.airspeed
        tau = length / self.airspeed
        if axis == "u":
            phi = sigma**2 * 2.0 * tau / math.pi / (1.0 + x * x)
        else:
            phi = sigma**2 * tau / math.pi * (1.0 + 3.0 * x * x) / (1.0 + x * x) ** 2
        return 2.0 * math.pi * phi

    def _axis(self, axis: str) -> tuple[float, float]:
        return {"u": (self.sigma_u, self.length_u), "v": (self.sigma_v, self.length_v),
                "w": (self.sigma_w, self.length_w)}[axis]

    def _filter(self, axis: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) of the shaping filter in state-space form."""
        sigma, length = self._axis(axis)
        tau = length / self.airspeed
        if axis == "u":
            k = sigma * math.sqrt(2.0 * tau)
            return np.array([[-1.0 / tau]]), np.array([[1.0]]), np.array([[k / tau]])
        k = sigma * math.sqrt(tau)
        a = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
        b = np.array([[0.0], [1.0]])
        c = np.array([[k / tau**2, k * math.sqrt(3.0) / tau]])
        return a, b, c

    def sample(self, n: int, dt: float, rng: np.random.Generator) -> np.ndarray:
        """n samples every dt s of the gust (u, v, w), m/s, shape (n, 3), in the stationary
        distribution (`GustGenerator`)."""
        return GustGenerator(self, dt, rng).take(n)


class GustGenerator:
    """A stream of Dryden gust samples (u, v, w) every dt s, drawn from `rng`: `take(n)`
    continues where the last call ended. Each axis is its shaping filter sampled exactly
    (Van Loan: Phi and the integrated noise covariance Qd, x+ = Phi x + chol(Qd) xi, y = C x),
    run as one IIR filter per noise input whose state carries over between calls; the filters
    first run BURN_IN_TAU time constants so that the first sample is stationary."""

    def __init__(self, model: Dryden, dt: float, rng: np.random.Generator) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ConfigError(f"gust sample period must be > 0 s, got {dt}")
        from scipy.linalg import cholesky, expm  # here: importing this module stays light
        from scipy.signal import ss2tf

        self.rng = rng
        self._axes = []
        for axis in "uvw":
            a, b, c = model._filter(axis)
            m = a.shape[0]
            blk = np.zeros((2 * m, 2 * m))
            blk[:m, :m] = -a
            blk[:m, m:] = b @ b.T
            blk[m:, m:] = a.T
            e = expm(blk * dt)
            phi = e[m:, m:].T
            qd = phi @ e[:m, m:]
            lq = cholesky(0.5 * (qd + qd.T), lower=True)
            filters = []
            for i in range(m):
                num, den = ss2tf(phi, lq[:, i : i + 1], c, np.zeros((1, 1)))
                filters.append([num[0], den, np.zeros(max(len(num[0]), len(den)) - 1)])
            self._axes.append(filters)
        burn = max(int(math.ceil(BURN_IN_TAU * model._axis(ax)[1] / model.airspeed / dt))
                   for ax in "uvw")
        self.take(burn)

    def take(self, n: int) -> np.ndarray:
        """The next n samples, (n, 3) m/s."""
        from scipy.signal import lfilter

        out = np.zeros((n, 3))
        for j, filters in enumerate(self._axes):
            xi = self.rng.standard_normal((len(filters), n))
            for i, f in enumerate(filters):
                y, f[2] = lfilter(f[0], f[1], xi[i], zi=f[2])
                out[:, j] += y
        return out


def gust_ned(gust_uvw: np.ndarray, mean_wind_ned: tuple[float, float, float]) -> np.ndarray:
    """Gust (u along the mean wind's horizontal direction, v to its right, w down) -> NED."""
    n, e = mean_wind_ned[0], mean_wind_ned[1]
    heading = math.atan2(e, n) if math.hypot(n, e) > 0.0 else 0.0
    c, s = math.cos(heading), math.sin(heading)
    u, v, w = gust_uvw[:, 0], gust_uvw[:, 1], gust_uvw[:, 2]
    return np.column_stack([c * u - s * v, s * u + c * v, w])


def air_velocity(intensity: str, mean_wind_ned: tuple[float, float, float], duration: float,
                 dt: float, seed: int, height: float = MIN_HEIGHT_M) -> np.ndarray:
    """Air velocity (mean wind + Dryden gust of `intensity`, or none) at the vehicle, NED
    m/s, every dt s over `duration` s (shape (n, 3)), from `seed`."""
    mean = tuple(float(v) for v in mean_wind_ned)
    if not all(map(math.isfinite, mean)):
        raise ConfigError(f"mean wind must be finite, got {mean}")
    n = int(math.ceil(duration / dt)) + 1
    if intensity == "none":
        return np.tile(np.asarray(mean), (n, 1))
    model = Dryden.low_altitude(intensity, math.hypot(mean[0], mean[1]), height)
    gust = model.sample(n, dt, np.random.default_rng(seed))
    return gust_ned(gust, mean) + np.asarray(mean)


class AirStream:
    """Air velocity at the vehicle (mean wind + Dryden gust, NED m/s) one sample per call of
    `next()`, every dt s, generated in blocks: for a plant that runs for as long as it is
    connected."""

    BLOCK = 2500

    def __init__(self, intensity: str, mean_wind_ned: tuple[float, float, float], dt: float,
                 seed: int, height: float = MIN_HEIGHT_M) -> None:
        self.mean = tuple(float(v) for v in mean_wind_ned)
        if not all(map(math.isfinite, self.mean)):
            raise ConfigError(f"mean wind must be finite, got {self.mean}")
        self._gen = None
        if intensity != "none":
            model = Dryden.low_altitude(intensity, math.hypot(self.mean[0], self.mean[1]),
                                        height)
            self._gen = GustGenerator(model, dt, np.random.default_rng(seed))
        self._block = np.zeros((0, 3))
        self._i = 0

    def next(self) -> np.ndarray:
        """The air velocity for the next dt, (3,) m/s NED."""
        if self._i >= len(self._block):
            gust = (self._gen.take(self.BLOCK) if self._gen is not None
                    else np.zeros((self.BLOCK, 3)))
            self._block = gust_ned(gust, self.mean) + np.asarray(self.mean)
            self._i = 0
        v = self._block[self._i]
        self._i += 1
        return v
