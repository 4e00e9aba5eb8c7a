"""Dryden turbulence (MIL-F-8785C / MIL-HDBK-1797 low altitude): the generated gust has the
Dryden spectra and intensities, is seeded, and moves the vehicle in `fly`.

Tolerance of the spectrum check: Welch estimate (scipy.signal.welch, 4096-sample Hann
segments, 50 % overlap, about 175 segments over 2 h at 50 Hz) averaged over each of six
log-spaced bands between 0.1 and 5 Hz: within 15 % of the Dryden form in every band (the
estimate's own scatter, measured over six seeds, is 0.2-4 % per band: the bound is more than
3.5 standard deviations), and the variance within 10 % of sigma^2.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import welch

from octo_sitl.errors import ConfigError
from octo_sitl.physics.turbulence import FT, KNOT, Dryden, air_velocity

FS = 50.0
BANDS = np.geomspace(0.1, 5.0, 7)


def test_low_altitude_intensities_and_scales():
    m = Dryden.low_altitude("moderate", 5.0)
    # At the 10 ft floor: sigma_w = 0.1 W20, sigma_u = sigma_w / (0.177 + 0.00823)^0.4.
    assert m.sigma_w == pytest.approx(0.1 * 30 * KNOT)
    assert m.sigma_u == pytest.approx(m.sigma_w / (0.177 + 0.000823 * 10) ** 0.4)
    assert m.length_w == pytest.approx(10 * FT)
    assert m.length_u == pytest.approx(10 / (0.177 + 0.000823 * 10) ** 1.2 * FT)
    assert Dryden.low_altitude("severe", 5.0).sigma_w == pytest.approx(1.5 * m.sigma_w)
    with pytest.raises(ConfigError):
        Dryden.low_altitude("extreme", 5.0)


@pytest.mark.parametrize("intensity,airspeed", [("light", 3.0), ("severe", 8.0)])
def test_gust_psd_matches_the_dryden_form(intensity, airspeed):
    m = Dryden.low_altitude(intensity, airspeed)
    x = m.sample(int(7200 * FS), 1.0 / FS, np.random.default_rng(7))
    for j, axis in enumerate("uvw"):
        sigma = m._axis(axis)[0]
        assert np.var(x[:, j]) == pytest.approx(sigma**2, rel=0.10), axis
        f, p = welch(x[:, j], fs=FS, nperseg=4096)
        theory = m.psd(axis, f)
        for lo, hi in zip(BANDS[:-1], BANDS[1:], strict=True):
            band = (f >= lo) & (f < hi)
            ratio = p[band].mean() / theory[band].mean()
            assert ratio == pytest.approx(1.0, abs=0.15), (axis, lo, hi, ratio)


def test_air_velocity_is_seeded_and_along_the_mean_wind():
    a = air_velocity("moderate", (0.0, 4.0, 0.0), 20.0, 0.01, seed=3)
    b = air_velocity("moderate", (0.0, 4.0, 0.0), 20.0, 0.01, seed=3)
    c = air_velocity("moderate", (0.0, 4.0, 0.0), 20.0, 0.01, seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.shape == (2001, 3)
    # Mean wind east: u (the longitudinal gust, larger scale) is east.
    assert abs(np.mean(a[:, 1]) - 4.0) < 3.0


def _gusty(airframe, intensity, seed, duration=8.0, mean=(3.0, 0.0, 0.0)):
    from octo_sitl.scenario import load_scenario
    from octo_sitl.sim.loop import FlightConfig, fly

    scenario = load_scenario().with_options(duration=duration)
    cfg = FlightConfig(wind_model="dryden", gust_intensity=intensity, mean_wind=mean,
                       seed=seed)
    return fly(airframe, scenario, cfg)


def test_dryden_flight_is_seeded_and_gusts_move_the_vehicle(airframe):
    from octo_sitl.report.fault_report import rmse

    a = _gusty(airframe, "severe", seed=1)
    b = _gusty(airframe, "severe", seed=1)
    c = _gusty(airframe, "severe", seed=2)
    calm = _gusty(airframe, "none", seed=1)
    np.testing.assert_array_equal(a.log.data, b.log.data)
    assert not np.array_equal(a.log.data, c.log.data)
    assert a.crash_time is None and a.detections == ()  # a gust is not a rotor failure
    # The gusts push the vehicle off the calm flight's path.
    dev = np.hypot(a.log["x"] - calm.log["x"], a.log["y"] - calm.log["y"])
    assert np.max(dev) > 0.005  # 11 mm measured with seed 1
    assert rmse(a.log)["y"] > 2.0 * rmse(calm.log)["y"]  # 3.9 mm against 1.5 mm


def test_cli_gust_intensity_needs_the_dryden_model():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "fly", "--gust-intensity",
                        "light"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--wind-model dryden" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
