"""Shared fixtures: the shipped airframe and scenario, and one default paper flight."""

from __future__ import annotations

import pytest
from real_px4 import require_px4_build

from octo_sitl.scenario import load_scenario
from octo_sitl.sim.loop import FlightConfig, FlightResult, fly
from octo_sitl.vehicle.airframe import Airframe, load_airframe


@pytest.fixture(scope="session")
def airframe() -> Airframe:
    return load_airframe()


@pytest.fixture(scope="session")
def paper_flight(airframe: Airframe) -> FlightResult:
    """The default `octo-sitl fly`: the paper's scenario at 10 kHz, command disturbance."""
    return fly(airframe, load_scenario(), FlightConfig())


@pytest.fixture(scope="session")
def px4_build():
    """The real PX4 v1.15.4 SITL build (real_px4.py): skips without one, unless
    OCTO_SITL_REQUIRE_PX4=1, where a missing PX4 fails."""
    return require_px4_build()
