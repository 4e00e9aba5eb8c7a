"""The world around the vehicle: home, local NED <-> geodetic, ISA atmosphere, Earth field.

- Home defaults to PX4's SITL home (47.397742 N, 8.545594 E, 488 m AMSL).
- NED <-> latitude/longitude uses the azimuthal equidistant projection on a sphere of radius
  6,371,000 m, the projection PX4 itself uses (lib/geo `MapProjection`), so PX4's local position
  computed from our GPS equals our NED truth. Altitude is AMSL: alt = home alt - d.
- ISA (ICAO standard atmosphere): troposphere (lapse 6.5 K/km) up to 11 km, isothermal above,
  geometric altitude taken as geopotential (error < 0.1 m below 1 km).
- Earth magnetic field at home: the World Magnetic Model (WMM2025) through `pygeomag`, a
  maintained pure-Python port of NOAA's WMM (PX4's EKF2 checks the measured field against its
  own WMM tables, so a real model matters). Without `pygeomag`, a table value at PX4's default
  home (computed with WMM2025 for 2025.5) is used there, and a centred tilted dipole (IGRF-13,
  epoch 2020, degree 1) elsewhere, with a warning: the dipole's declination can be ~15 deg off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.errors import ConfigError

EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH (spherical Earth)

# ISA constants.
ISA_P0_PA = 101325.0  # sea-level pressure, Pa
ISA_T0_K = 288.15  # sea-level temperature, K
ISA_LAPSE_K_M = 0.0065  # troposphere lapse rate, K/m
ISA_G0 = 9.80665  # standard gravity, m/s^2
ISA_R_AIR = 287.05287  # specific gas constant of dry air, J/(kg K)
ISA_TROPOPAUSE_M = 11000.0
_ISA_EXP = ISA_G0 / (ISA_R_AIR * ISA_LAPSE_K_M)  # 5.25588
_T11 = ISA_T0_K - ISA_LAPSE_K_M * ISA_TROPOPAUSE_M
_P11 = ISA_P0_PA * (_T11 / ISA_T0_K) ** _ISA_EXP

GAUSS_PER_TESLA = 1.0e4
DEFAULT_WMM_YEAR = 2025.5


@dataclass(frozen=True)
class Home:
    """Geodetic origin of the local NED frame: latitude/longitude (deg), altitude AMSL (m)."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float

    def __post_init__(self) -> None:
        for name, v in (("latitude", self.latitude_deg), ("longitude", self.longitude_deg),
                        ("altitude", self.altitude_m)):
            if not math.isfinite(v):
                raise ConfigError(f"home {name} must be finite, got {v!r}")
        if not -89.0 <= self.latitude_deg <= 89.0:
            raise ConfigError(f"home latitude must be in [-89, 89] deg, got {self.latitude_deg}")
        if not -180.0 <= self.longitude_deg <= 180.0:
            raise ConfigError(
                f"home longitude must be in [-180, 180] deg, got {self.longitude_deg}")
        if not -500.0 <= self.altitude_m <= 9000.0:
            raise ConfigError(f"home altitude must be in [-500, 9000] m, got {self.altitude_m}")


PX4_HOME = Home(47.397742, 8.545594, 488.0)


def parse_home(text: str) -> Home:
    """`LAT,LON,ALT` (deg, deg, m AMSL) -> Home; ConfigError naming --home when malformed."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise ConfigError(f"--home expects LAT,LON,ALT (deg, deg, m), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"--home expects three numbers LAT,LON,ALT, got {text!r}") from None
    try:
        return Home(lat, lon, alt)
    except ConfigError as e:
        raise ConfigError(f"--home: {e}") from None


class LocalProjection:
    """Local NED (m) <-> geodetic (deg, m AMSL) around `home` (azimuthal equidistant, as PX4)."""

    def __init__(self, home: Home) -> None:
        self.home = home
        self._lat0 = math.radians(home.latitude_deg)
        self._lon0 = math.radians(home.longitude_deg)
        self._sin_lat0 = math.sin(self._lat0)
        self._cos_lat0 = math.cos(self._lat0)

    def to_geodetic(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        """NED offset from home (m) -> (latitude deg, longitude deg, altitude m AMSL)."""
        x = north / EARTH_RADIUS_M
        y = east / EARTH_RADIUS_M
        c = math.sqrt(x * x + y * y)
        if c > 0.0:
            sin_c, cos_c = math.sin(c), math.cos(c)
            lat = math.asin(cos_c * self._sin_lat0 + x * sin_c * self._cos_lat0 / c)
            lon = self._lon0 + math.atan2(
                y * sin_c, c * self._cos_lat0 * cos_c - x * self._sin_lat0 * sin_c)
        else:
            lat, lon = self._lat0, self._lon0
        lon_deg = (math.degrees(lon) + 180.0) % 360.0 - 180.0
        return math.degrees(lat), lon_deg, self.home.altitude_m - down

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(latitude deg, longitude deg, altitude m AMSL) -> NED offset from home (m)."""
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_d_lon = math.cos(lon - self._lon0)
        arg = self._sin_lat0 * sin_lat + self._cos_lat0 * cos_lat * cos_d_lon
        arg = min(1.0, max(-1.0, arg))
        c = math.acos(arg)
        k = c / math.sin(c) if c > 0.0 else 1.0
        north = k * (self._cos_lat0 * sin_lat - self._sin_lat0 * cos_lat * cos_d_lon)
        east = k * cos_lat * math.sin(lon - self._lon0)
        return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M, self.home.altitude_m - alt_m


# ---------------------------------------------------------------------------- atmosphere


def isa_temperature(altitude_m: float) -> float:
    """ISA temperature (K) at `altitude_m` AMSL."""
    if altitude_m <= ISA_TROPOPAUSE_M:
        return ISA_T0_K - ISA_LAPSE_K_M * altitude_m
    return _T11


def isa_pressure(altitude_m: float) -> float:
    """ISA static pressure (Pa) at `altitude_m` AMSL."""
    if altitude_m <= ISA_TROPOPAUSE_M:
        return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * altitude_m / ISA_T0_K) ** _ISA_EXP
    return _P11 * math.exp(-ISA_G0 * (altitude_m - ISA_TROPOPAUSE_M) / (ISA_R_AIR * _T11))


def isa_density(altitude_m: float) -> float:
    """ISA air density (kg/m^3) at `altitude_m` AMSL."""
    return isa_pressure(altitude_m) / (ISA_R_AIR * isa_temperature(altitude_m))


def isa_altitude(pressure_pa: float) -> float:
    """Altitude AMSL (m) at which the ISA pressure is `pressure_pa` (inverse of isa_pressure)."""
    if not pressure_pa > 0.0:
        return float("nan")
    if pressure_pa >= _P11:
        return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / _ISA_EXP))
    return ISA_TROPOPAUSE_M - ISA_R_AIR * _T11 / ISA_G0 * math.log(pressure_pa / _P11)


# ---------------------------------------------------------------------------- magnetic field


@dataclass(frozen=True)
class MagneticField:
    """Earth field at a place: declination (rad, east of true north positive), inclination
    (rad, positive down), total strength (T); `source` says which model produced it."""

    declination: float
    inclination: float
    strength: float
    source: str

    @property
    def ned(self) -> np.ndarray:
        """The field vector in NED, T."""
        h = self.strength * math.cos(self.inclination)
        return np.array([
            h * math.cos(self.declination),
            h * math.sin(self.declination),
            self.strength * math.sin(self.inclination),
        ])

    @classmethod
    def from_degrees(cls, declination_deg: float, inclination_deg: float, strength_gauss: float,
                     source: str = "fixed") -> MagneticField:
        """Build from degrees and gauss (the units of tables and YAML)."""
        return cls(math.radians(declination_deg), math.radians(inclination_deg),
                   strength_gauss / GAUSS_PER_TESLA, source)


# WMM2025 at PX4's default home, 488 m, 2025.5 (pygeomag 1.1.0): fallback without pygeomag.
_PX4_HOME_WMM2025 = MagneticField.from_degrees(3.4844, 63.5110, 0.483410, "WMM2025 table")

# IGRF-13 degree-1 Gauss coefficients, epoch 2020.0, nT.
_IGRF_G10, _IGRF_G11, _IGRF_H11 = -29404.8, -1450.9, 4652.5


def wmm_field(home: Home, decimal_year: float = DEFAULT_WMM_YEAR) -> MagneticField:
    """World Magnetic Model field at home (needs `pygeomag`; ImportError without it)."""
    from pygeomag import GeoMag  # optional dependency, imported on use

    r = GeoMag().calculate(home.latitude_deg, home.longitude_deg, home.altitude_m / 1000.0,
                           decimal_year, allow_date_outside_lifespan=True)
    return MagneticField.from_degrees(r.d, r.i, r.f * 1e-5, f"WMM (pygeomag) {decimal_year}")


def dipole_field(home: Home) -> MagneticField:
    """Centred tilted dipole (IGRF-13 2020, degree 1) at the Earth's surface below home."""
    theta = math.radians(90.0 - home.latitude_deg)  # colatitude (geodetic used as geocentric)
    phi = math.radians(home.longitude_deg)
    st, ct = math.sin(theta), math.cos(theta)
    a = _IGRF_G11 * math.cos(phi) + _IGRF_H11 * math.sin(phi)
    x = -_IGRF_G10 * st + a * ct  # north, nT
    y = _IGRF_G11 * math.sin(phi) - _IGRF_H11 * math.cos(phi)  # east, nT
    z = -2.0 * (_IGRF_G10 * ct + a * st)  # down, nT
    h = math.hypot(x, y)
    return MagneticField(math.atan2(y, x), math.atan2(z, h), math.sqrt(h * h + z * z) * 1e-9,
                         "IGRF-13 dipole")


def earth_field(home: Home, decimal_year: float = DEFAULT_WMM_YEAR,
                warn=None) -> MagneticField:
    """WMM at home, or the documented fallback (table at PX4's home, else dipole) when
    `pygeomag` is not installed; `warn(text)` is called when a fallback is used."""
    try:
        return wmm_field(home, decimal_year)
    except ImportError:
        pass
    near_px4_home = (abs(home.latitude_deg - PX4_HOME.latitude_deg) < 0.5
                     and abs(home.longitude_deg - PX4_HOME.longitude_deg) < 0.5)
    if near_px4_home:
        field = _PX4_HOME_WMM2025
    else:
        field = dipole_field(home)
    if warn is not None:
        warn(f"pygeomag is not installed: magnetic field from the {field.source} "
             f"(install pygeomag for the World Magnetic Model)")
    return field
