"""Sensor, environment and actuator models (no sockets)."""

from __future__ import annotations

import builtins
import copy
import math

import numpy as np
import pytest
from px4_helpers import airframe

from octo_sitl.actuators import ActuatorCommand, ActuatorMap, Actuators
from octo_sitl.errors import ConfigError
from octo_sitl.physics import environment as env
from octo_sitl.physics.dynamics import quat_from_euler
from octo_sitl.physics.sensors import (
    DITHER_ACCEL,
    DITHER_BARO,
    DITHER_GYRO,
    GaussMarkov,
    SensorConfig,
    SensorSuite,
    Truth,
)

STEP = 0.004


def rest_truth(position=(0.0, 0.0, 0.0), yaw=0.0) -> Truth:
    q = np.zeros(4)
    quat_from_euler(0.0, 0.0, yaw, q)
    return Truth(tuple(position), (0.0, 0.0, 0.0), tuple(q.tolist()), (0.0, 0.0, 0.0),
                 (0.0, 0.0, -9.81))


def suite(config: SensorConfig | None = None, noise: bool = True, seed: int | None = None,
          home: env.Home = env.PX4_HOME) -> SensorSuite:
    field = env.MagneticField.from_degrees(3.0, 63.0, 0.48)
    return SensorSuite(config or SensorConfig(), home, field, step=STEP, noise=noise, seed=seed)


def run(s: SensorSuite, n: int, truth_fn=lambda i: rest_truth()):
    samples, fixes = [], []
    for i in range(n):
        t_us = 4000 * (i + 1)
        samples.append(s.sample(t_us, truth_fn(i)))
        g = s.gps(t_us)
        if g is not None:
            fixes.append(g)
    return samples, fixes


# ---------------------------------------------------------------------------- environment


def test_isa_reference_values():
    assert env.isa_pressure(0.0) == pytest.approx(101325.0)
    assert env.isa_temperature(0.0) == pytest.approx(288.15)
    assert env.isa_pressure(11000.0) == pytest.approx(22632.1, abs=1.0)  # ICAO table
    assert env.isa_pressure(1000.0) == pytest.approx(89874.6, abs=1.0)
    assert env.isa_pressure(488.0) == pytest.approx(95598.3, abs=0.5)  # PX4's home
    assert env.isa_temperature(488.0) == pytest.approx(288.15 - 0.0065 * 488.0)
    assert env.isa_density(0.0) == pytest.approx(1.225, abs=1e-3)
    for alt in (-200.0, 0.0, 488.0, 5000.0, 11000.0, 15000.0):
        assert env.isa_altitude(env.isa_pressure(alt)) == pytest.approx(alt, abs=1e-6)
    # 1 Pa is about 8.5 cm at home: what the baro noise means in altitude
    assert env.isa_altitude(env.isa_pressure(488.0) - 1.0) - 488.0 == pytest.approx(0.087,
                                                                                  abs=0.005)


def test_projection_round_trip_and_scale():
    p = env.LocalProjection(env.PX4_HOME)
    lat0, lon0 = env.PX4_HOME.latitude_deg, env.PX4_HOME.longitude_deg
    lat, lon, alt = p.to_geodetic(1000.0, 0.0, -12.0)
    assert lat - lat0 == pytest.approx(math.degrees(1000.0 / env.EARTH_RADIUS_M), rel=1e-6)
    assert lon == pytest.approx(lon0, abs=1e-12)
    assert alt == pytest.approx(500.0)
    lat, lon, _ = p.to_geodetic(0.0, 100.0, 0.0)
    expect = math.degrees(100.0 / (env.EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    assert lon - lon0 == pytest.approx(expect, rel=1e-4)
    for ned in ((0.0, 0.0, 0.0), (123.4, -567.8, -30.0), (-2500.0, 1800.0, 5.0)):
        back = p.to_ned(*p.to_geodetic(*ned))
        assert back == pytest.approx(ned, abs=1e-6)


def test_home_parsing_and_validation():
    assert env.parse_home("47.4,8.5,500") == env.Home(47.4, 8.5, 500.0)
    for bad in ("47.4,8.5", "a,b,c", "95,0,0", "0,200,0", "0,0,nan"):
        with pytest.raises(ConfigError, match="--home"):
            env.parse_home(bad)


def test_wmm_field_at_px4_home():
    pytest.importorskip("pygeomag")
    f = env.wmm_field(env.PX4_HOME, 2025.5)
    table = env._PX4_HOME_WMM2025  # the fallback without pygeomag
    assert table.strength == pytest.approx(f.strength, rel=1e-4)
    assert table.inclination == pytest.approx(f.inclination, abs=1e-5)
    assert table.declination == pytest.approx(f.declination, abs=1e-5)
    assert f.strength * 1e4 == pytest.approx(0.4834, abs=0.002)  # gauss
    assert math.degrees(f.inclination) == pytest.approx(63.5, abs=0.3)
    assert math.degrees(f.declination) == pytest.approx(3.48, abs=0.3)
    n, e, d = f.ned
    assert math.degrees(math.atan2(e, n)) == pytest.approx(math.degrees(f.declination))
    assert np.linalg.norm(f.ned) == pytest.approx(f.strength)


def test_field_fallback_without_pygeomag(monkeypatch):
    real_import = builtins.__import__

    def no_pygeomag(name, *a, **kw):
        if name.startswith("pygeomag"):
            raise ImportError("no pygeomag")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_pygeomag)
    warnings = []
    f = env.earth_field(env.PX4_HOME, warn=warnings.append)
    assert f.source == "WMM2025 table"
    assert f.strength * 1e4 == pytest.approx(0.4834, abs=1e-3)
    far = env.earth_field(env.Home(-33.9, 151.2, 10.0), warn=warnings.append)
    assert far.source == "IGRF-13 dipole"
    assert math.degrees(far.inclination) < 0  # southern hemisphere: field points up
    assert len(warnings) == 2 and "pygeomag" in warnings[0]


# ---------------------------------------------------------------------------- sensors


def test_noise_statistics_at_rest():
    cfg = SensorConfig()
    samples, _ = run(suite(cfg, seed=3), 5000)
    acc = np.array([s.accel for s in samples])
    gyr = np.array([s.gyro for s in samples])
    sig_a = cfg.accel_noise_density * math.sqrt(250.0)
    sig_g = cfg.gyro_noise_density * math.sqrt(250.0)
    # detrend the slow bias: std of first differences / sqrt(2) is the white-noise sigma
    assert np.std(np.diff(acc, axis=0), axis=0) / math.sqrt(2) == pytest.approx(
        [sig_a] * 3, rel=0.08)
    assert np.std(np.diff(gyr, axis=0), axis=0) / math.sqrt(2) == pytest.approx(
        [sig_g] * 3, rel=0.08)
    assert acc[:, 2].mean() == pytest.approx(-9.81, abs=4 * cfg.accel_bias.sigma)
    assert np.abs(gyr.mean(axis=0)).max() < 5 * cfg.gyro_bias.sigma


def test_gauss_markov_bias_sigma_and_correlation():
    cfg = SensorConfig(accel_noise_density=0.0, accel_bias=GaussMarkov(0.05, 1.0))
    samples, _ = run(suite(cfg, seed=11), 25000)  # 100 s = 100 correlation times
    b = np.array([s.accel[0] for s in samples])
    assert b.std() == pytest.approx(0.05, rel=0.25)
    lag = 250  # 1 s = tau
    r = np.corrcoef(b[:-lag], b[lag:])[0, 1]
    assert r == pytest.approx(math.exp(-1.0), abs=0.15)


def test_same_seed_same_stream_and_reset():
    a, ga = run(suite(seed=5), 600)
    b, gb = run(suite(seed=5), 600)
    c, _ = run(suite(seed=6), 600)
    assert a == b and ga == gb
    assert a != c
    s = suite(seed=5)
    first, _ = run(s, 100)
    s.reset()
    again, _ = run(s, 100)
    assert first == again


def test_no_noise_reads_truth():
    """Clean signals: the truth, with a tiny alternating dither (never a repeated value)."""
    s = suite(noise=False)
    samples, fixes = run(s, 250, lambda i: rest_truth((0.0, 0.0, -10.0)))
    x = samples[-1]
    assert x.accel == pytest.approx((0.0, 0.0, -9.81), abs=DITHER_ACCEL * 1.001)
    assert x.gyro == pytest.approx((0.0, 0.0, 0.0), abs=DITHER_GYRO * 1.001)
    assert x.pressure == pytest.approx(env.isa_pressure(498.0), abs=DITHER_BARO * 1.001)
    assert x.temperature == env.isa_temperature(498.0)
    assert x.pressure_altitude == pytest.approx(498.0, abs=0.01)
    g = fixes[-1]
    assert g.altitude_m == pytest.approx(498.0)
    assert (g.latitude_deg, g.longitude_deg) == pytest.approx(
        (env.PX4_HOME.latitude_deg, env.PX4_HOME.longitude_deg))


def test_clean_sensors_never_repeat_a_value_as_px4_needs():
    """PX4's DataValidator (src/lib/sensor_calibration... sensors/data_validator) flags a
    sensor STALE after VALUE_EQUAL_COUNT_DEFAULT = 100 exactly equal readings; at rest with
    noise off every float32 reading still changes from one sample to the next, by less than
    the noise models' own sigma / 100, and averages to the truth."""
    s = suite(noise=False)
    samples, _ = run(s, 500, lambda i: rest_truth((0.0, 0.0, -10.0)))
    f32 = np.float32
    accel = [tuple(map(f32, x.accel)) for x in samples]
    gyro = [tuple(map(f32, x.gyro)) for x in samples]
    mag = [tuple(map(f32, x.mag)) for x in samples if x.mag_updated]
    baro = [f32(x.pressure / 100.0) for x in samples if x.baro_updated]  # hPa, as sent
    for series in (accel, gyro, mag, baro):
        assert len(series) > 20
        assert all(a != b for a, b in zip(series, series[1:], strict=False))
    assert np.mean([a[2] for a in accel]) == pytest.approx(-9.81, abs=1e-6)
    assert np.mean([x.pressure for x in samples if x.baro_updated]) == pytest.approx(
        env.isa_pressure(498.0), abs=DITHER_BARO)


def test_magnetometer_rotates_with_the_body():
    s = suite(noise=False)
    bn, be, bd = s.field.ned
    m0 = s.sample(4000, rest_truth(yaw=0.0)).mag
    assert m0 == pytest.approx((bn, be, bd), abs=2e-10)  # clean + dither
    s.reset()
    m90 = s.sample(4000, rest_truth(yaw=math.pi / 2)).mag  # nose east: body y points south
    assert m90 == pytest.approx((be, -bn, bd), abs=2e-10)


def test_sensor_rates():
    samples, fixes = run(suite(), 2500)  # 10 s
    assert sum(s.mag_updated for s in samples) == 1000  # 100 Hz
    assert sum(s.baro_updated for s in samples) == 500  # 50 Hz
    assert len(fixes) == 100  # 10 Hz
    times = np.diff([g.time_usec for g in fixes])
    assert set(times.tolist()) == {100000}


def test_gps_delay_and_reports():
    cfg = SensorConfig(gps_delay=0.1)
    s = suite(cfg, noise=False)

    def moving(i: int) -> Truth:  # north at 1 m/s
        return Truth((i * STEP, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                     (0.0, 0.0, 0.0), (0.0, 0.0, -9.81))

    _, fixes = run(s, 1000, moving)
    proj = env.LocalProjection(env.PX4_HOME)
    for g in fixes[2:]:
        t = (g.time_usec - 4000) * 1e-6  # truth time of that step
        north, _, _ = proj.to_ned(g.latitude_deg, g.longitude_deg, g.altitude_m)
        assert north == pytest.approx(t - 0.1, abs=1e-6)
        assert g.velocity == (1.0, 0.0, 0.0)
    g = fixes[-1]
    assert (g.eph, g.epv, g.fix_type, g.satellites) == (0.5, 0.8, 3, 10)


def test_sensor_yaml_parsing_and_errors():
    af = airframe()
    assert SensorConfig.from_airframe(af) == SensorConfig()
    doc = copy.deepcopy(af.document)
    doc["sensors"]["gps"]["rate_hz"] = 5
    doc["sensors"]["magnetometer"]["field"] = {"declination_deg": 2.0, "inclination_deg": 60.0,
                                               "strength_gauss": 0.5}
    cfg = SensorConfig.from_document(doc["sensors"], "x.yaml")
    assert cfg.gps_rate == 5.0 and cfg.mag_field.strength == pytest.approx(0.5e-4)
    cases = [
        ({"gps": {"rate_hz": -1}}, "sensors.gps.rate_hz must be > 0"),
        ({"gps": {"delay_s": "soon"}}, "sensors.gps.delay_s must be a finite number"),
        ({"magnetometer": {"field": "igrf"}}, "sensors.magnetometer.field must be"),
        ({"magnetometer": {"field": {"declination_deg": 1}}},
         "missing key sensors.magnetometer.field.inclination_deg"),
        ({"seed": -3}, "sensors.seed must be an integer"),
        ({"gps": 5}, "sensors.gps must be a mapping"),
        ({"gps": {"satellites": 3.5}}, "sensors.gps.satellites"),
    ]
    for section, msg in cases:
        with pytest.raises(ConfigError) as e:
            SensorConfig.from_document(section, "bad.yaml")
        assert "bad.yaml" in str(e.value) and msg in str(e.value)
    with pytest.raises(ConfigError, match="bad.yaml: sensors must be a mapping"):
        SensorConfig.from_document([1, 2], "bad.yaml")


# ---------------------------------------------------------------------------- actuators


def test_actuator_maps_invert_and_match_the_plant_limits():
    af = airframe()
    m = ActuatorMap.from_airframe(af)
    assert m.kind == "linear_speed" and m.motor_time_constant == 0.02
    assert m.speed(0.0) == pytest.approx(af.rotor_speed_min)
    assert m.speed(1.0) == pytest.approx(af.rotor_speed_max)
    for u in (0.0, 0.3, 0.5713, 1.0):
        assert m.control(m.speed(u)) == pytest.approx(u)
    t = ActuatorMap("linear_thrust", m.speed_min, m.speed_max, m.channels, 0.0)
    assert t.speed(0.5) ** 2 == pytest.approx((m.speed_min ** 2 + m.speed_max ** 2) / 2)
    assert t.control(t.speed(0.25)) == pytest.approx(0.25)
    assert float(t.relative_thrust(0.5)) == pytest.approx(0.5, abs=1e-3)


def test_actuators_clamp_and_count_bad_values():
    m = ActuatorMap.from_airframe(airframe())
    a = Actuators(m)
    inf, nan = float("inf"), float("nan")
    cmd = ActuatorCommand(4000, (nan, inf, -inf, -0.5, 1.5, 0.5, 0.0, 1.0) + (nan,) * 8, 129, 1)
    r = a.apply(cmd)
    assert r.armed and r.clamped == 5
    assert r.controls == (0.0, 1.0, 0.0, 0.0, 1.0, 0.5, 0.0, 1.0)
    assert np.all(np.isfinite(r.rotor_speed))
    assert (a.nan_count, a.inf_count, a.range_count) == (1, 2, 2)  # channels 8..15 unused
    off = a.apply(ActuatorCommand(8000, (1.0,) * 16, 1, 1))
    assert not off.armed and np.all(off.rotor_speed == 0.0)


def test_actuator_yaml_errors():
    af = airframe()
    for section, msg in [
        ({"map": "cubic"}, "actuators.map must be one of"),
        ({"channels": [0, 1, 2]}, "actuators.channels must list 8 distinct"),
        ({"channels": [0, 0, 1, 2, 3, 4, 5, 6]}, "actuators.channels"),
        ({"motor_time_constant_s": -1}, "actuators.motor_time_constant_s"),
    ]:
        doc = dict(af.document)
        doc["actuators"] = section
        bad = copy.copy(af)
        object.__setattr__(bad, "document", doc)
        with pytest.raises(ConfigError) as e:
            ActuatorMap.from_airframe(bad)
        assert af.source in str(e.value) and msg in str(e.value)
