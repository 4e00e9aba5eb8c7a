"""Shared fixtures: the shipped airframe and scenario, and one default paper flight."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from real_px4 import require_px4_build

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.loop import FlightConfig, FlightResult, fly
from octo_sitl.vehicle.airframe import Airframe


@pytest.fixture(scope="session", autouse=True)
def warm_numba_cache() -> None:
    """Compile the kernels the suite's processes load, once, before any test: after a change
    of the source (a fresh clone, a pull) every plant, autopilot and companion process would
    compile them itself, 33-70 s on a loaded 2-core machine (measured), past the start-up
    waits of the tests that start processes. Two short stacks (both companion output levels)
    fill the cache; later processes load it (a second or so). OCTO_SITL_NO_WARM=1 skips."""
    if os.environ.get("OCTO_SITL_NO_WARM") == "1":
        return
    # pytest-xdist workers: one compiles while the others wait, then finds the cache warm.
    lock_path = Path(tempfile.gettempdir()) / f"octo-sitl-warm-{os.getuid()}.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _warm_stacks()


def _warm_stacks() -> None:
    with tempfile.TemporaryDirectory(prefix="octo-sitl-warm-") as tmp:
        for output in ("actuators", "attitude"):
            try:
                r = subprocess.run(
                    [sys.executable, "-m", "octo_sitl.cli", "stack", "--output", output,
                     "--duration", "1", "--no-noise", "--no-figures", "--out",
                     os.path.join(tmp, output)], stdin=subprocess.DEVNULL,
                    capture_output=True, text=True, timeout=600)
                if r.returncode != 0:  # the tests that need it will say what is wrong
                    print(f"warm-up stack --output {output} exited {r.returncode}: "
                          f"{r.stderr.strip()[-300:]}", file=sys.stderr)
            except subprocess.TimeoutExpired:
                print(f"warm-up stack --output {output} took over 600 s", file=sys.stderr)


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
