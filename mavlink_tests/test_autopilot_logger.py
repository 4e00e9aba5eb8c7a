"""The autopilot's logger (octo_sitl/autopilot/logger.py) against PX4 v1.15's logger
(src/modules/logger/logger.cpp, SDLOG_MODE in logger/params.c): -1 no log, 0 a file per
arming (PX4's default), 1 from boot to the first disarm and then per arming, 2 one file from
boot to the end; files under log/<date>/<time>.ulg, log.ulg the latest. Driven step by step with
the real AutopilotCore (its arming state set directly)."""

from __future__ import annotations

import pytest

from octo_sitl.autopilot.core import AutopilotCore
from octo_sitl.autopilot.logger import AutopilotLogger
from octo_sitl.mavlink.autopilot_link import SimStep
from octo_sitl.physics.sensors import SensorSample

pyulog = pytest.importorskip("pyulog")


@pytest.fixture(scope="module")
def core() -> AutopilotCore:
    return AutopilotCore()


def fly_pattern(core: AutopilotCore, logger: AutopilotLogger, t0: int) -> int:
    """Disarmed, armed, disarmed, armed, disarmed: 50 steps each (4 ms)."""
    t = t0
    for armed in (False, True, False, True, False):
        core.commander.armed = armed
        for _ in range(50):
            t += 4000
            s = SensorSample(t, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (2e-5, 0.0, 4e-5),
                             101325.0, 0.0, 288.15, True, True)
            core.estimate(s)
            logger.update(core, SimStep(s, None, None))
    core.commander.armed = False
    return t


def test_latest_link_never_moves_back(core, tmp_path):
    """log.ulg stays on the latest session's file when an earlier session's writer thread
    finishes after it (CI: SDLOG_MODE 1's from-boot file, twice as long, ended its write last
    and log.ulg pointed to it)."""
    core.params.set("SDLOG_MODE", 0)
    logger = AutopilotLogger(tmp_path, core.params)
    fly_pattern(core, logger, 9_000_000)
    logger.close()
    first, last = logger.files
    logger._link_latest(first)  # the first file's writer finishing late
    assert (tmp_path / "log.ulg").read_bytes() == last.read_bytes() != first.read_bytes()


@pytest.mark.parametrize("mode, files", [(-1, 0), (0, 2), (1, 2), (2, 1)])
def test_sdlog_mode(core, tmp_path, mode, files):
    core.params.set("SDLOG_MODE", mode)
    logger = AutopilotLogger(tmp_path, core.params)
    fly_pattern(core, logger, 1_000_000 * (mode + 2))
    logger.close()
    ulgs = sorted((tmp_path / "log").glob("*/*.ulg"))
    assert len(ulgs) == files
    if not files:
        assert not (tmp_path / "log.ulg").exists()
        return
    assert (tmp_path / "log.ulg").read_bytes() == ulgs[-1].read_bytes()
    spans = []
    for p in ulgs:
        u = pyulog.ULog(str(p))
        assert not u.file_corruption
        assert u.initial_parameters["SDLOG_MODE"] == mode
        a = u.get_dataset("vehicle_attitude").data["timestamp"]
        spans.append(len(a))
    # arming..disarming is 50 steps (+ the disarming step); from boot adds the 50 before
    want = {0: [51, 51], 1: [101, 51], 2: [250]}[mode]
    assert spans == want
