"""A real MAVSDK (native binding, v4) client flies the fake autopilot over UDP on loopback.

`test_mavsdk_flight_fake_core`: the endpoints with `gcs_helpers.FakeCore` (deterministic
kinematics) in a sim loop thread at 4x real time: connection, identity, health, parameters,
arm, take-off, hold, an offboard position, a 3-waypoint mission, landing and disarm. It checks
what MAVSDK needs from the MAVLink side.

`test_mavsdk_flight_full_stack`: the same flight against the real stack (plant + autopilot
runner + core, lockstep over TCP), at 4x real time.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest
from gcs_helpers import FakeCore

from octo_sitl.autopilot.interface import FlightMode
from octo_sitl.mavlink.gcs_endpoint import GcsEndpoints

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.autopilot import Autopilot  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.info import Info  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode as TFlightMode  # noqa: E402
from mavsdk.plugins.telemetry import LandedState, Telemetry  # noqa: E402

TIMEOUT = 30.0  # wall s: a generous bound for anything that takes a few sim seconds


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _until(cond: Callable[[], bool], what: str, timeout: float = TIMEOUT,
           poll: float = 0.02) -> None:
    """Wait (bounded) for cond(); pytest failure naming `what` on timeout."""
    deadline = time.monotonic() + timeout
    ev = threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        ev.wait(poll)


class SimLoop:
    """FakeCore + GcsEndpoints stepped at `speed` x real time in a thread (4 ms steps)."""

    def __init__(self, core: FakeCore, ep: GcsEndpoints, speed: float = 4.0) -> None:
        self.core, self.ep, self.speed = core, ep, speed
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.t = 0
        self.thread = threading.Thread(target=self._run, name="sim-loop", daemon=True)

    def _run(self) -> None:
        try:
            start = time.monotonic()
            socks = self.ep.sockets()
            while not self.stop.is_set():
                self.t += 4000
                self.core.tick(self.t)
                self.ep.service(self.t)
                wait = start + self.t * 1e-6 / self.speed - time.monotonic()
                if wait > 0:
                    select.select(socks, [], [], wait)
        except BaseException as e:  # noqa: BLE001 - reported by the test
            self.error = e

    def __enter__(self) -> SimLoop:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(10.0)
        assert not self.thread.is_alive()


@contextmanager
def mavsdk_system(port: int) -> Iterator[tuple[Mavsdk, object]]:
    """A MAVSDK ground station listening on UDP `port` (as `udpin://0.0.0.0:14540`, with a
    test port), and the first autopilot it discovers."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    m = Mavsdk(cfg)
    try:
        res = m.add_any_connection(f"udpin://127.0.0.1:{port}")
        assert res.name == "SUCCESS", res
        system = m.first_autopilot(TIMEOUT)
        assert system is not None, "MAVSDK found no autopilot"
        yield m, system
    finally:
        m.destroy()
        cfg.destroy()


def fly_with_mavsdk(system, *, in_air_alt: float,
                    expect_setpoints: Callable[[], bool] | None = None,
                    mission_speed: float | None = 3.0) -> None:
    """The flight every MAVSDK test does: health, params, arm, take-off, hold, offboard,
    3-waypoint mission, land, disarm. Asserts along the way."""
    telemetry, action, param = Telemetry(system), Action(system), Param(system)
    offboard, mission, info = Offboard(system), Mission(system), Info(system)
    assert system.autopilot_type() == Autopilot.PX4
    _until(lambda: _version(info) is not None, "AUTOPILOT_VERSION")
    v = _version(info)
    assert (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch) == (1, 15, 4)
    # health_all_ok leaves out is_armable (MAVSDK): wait for both
    _until(lambda: telemetry.health_all_ok() and telemetry.health().is_armable,
           "health_all_ok and armable")
    h = telemetry.health()
    assert h.is_gyrometer_calibration_ok and h.is_global_position_ok and h.is_armable
    assert h.is_home_position_ok
    # parameters: float and int (PX4's bytewise encoding), set and read back
    assert param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
    param.set_param_float("MIS_TAKEOFF_ALT", 3.0)
    assert param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(3.0)
    name = "COM_OBL_RC_ACT" if "COM_OBL_RC_ACT" in _names(param) else "NAV_DLL_ACT"
    old = param.get_param_int(name)
    param.set_param_int(name, 5 if old != 5 else 4)
    assert param.get_param_int(name) == (5 if old != 5 else 4)
    param.set_param_int(name, old)
    # arm, take off (to MIS_TAKEOFF_ALT), hold
    action.arm()
    _until(telemetry.armed, "armed")
    action.takeoff()
    _until(lambda: telemetry.in_air() and -telemetry.position_velocity_ned().position.down_m
           > in_air_alt, "airborne")
    _until(lambda: telemetry.flight_mode() == TFlightMode.HOLD, "hold after take-off")
    action.hold()
    # offboard: stream setpoints first (MAVSDK repeats them at 20 Hz), then switch
    target = PositionNedYaw(2.0, -1.0, -3.0, 0.0)
    offboard.set_position_ned(target)
    if expect_setpoints is not None:
        _until(expect_setpoints, "offboard setpoints at the core")
    offboard.start()
    _until(lambda: telemetry.flight_mode() == TFlightMode.OFFBOARD, "offboard mode")

    def near(n: float, e: float, d: float, tol: float) -> bool:
        p = telemetry.position_velocity_ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), (n, e, d)) < tol

    _until(lambda: near(2.0, -1.0, -3.0, 0.5), "the offboard position")
    offboard.stop()
    # a 3-waypoint mission around home (as HOME_POSITION told MAVSDK)
    home = telemetry.home()
    lat0, lon0 = home.latitude_deg, home.longitude_deg
    assert math.isfinite(lat0) and abs(lat0) > 1.0
    dlat = 4.0 / 111_320.0
    dlon = 4.0 / (111_320.0 * math.cos(math.radians(lat0)))
    wps = [(lat0 + dlat, lon0, 4.0), (lat0 + dlat, lon0 + dlon, 5.0), (lat0, lon0 + dlon, 4.0)]
    mission.upload_mission(MissionPlan([
        MissionItem(latitude_deg=la, longitude_deg=lo, relative_altitude_m=alt,
                    speed_m_s=mission_speed, is_fly_through=True, acceptance_radius_m=1.0)
        for la, lo, alt in wps]))
    got = mission.download_mission()
    assert len(got.mission_items) == 3
    assert got.mission_items[1].latitude_deg == pytest.approx(wps[1][0], abs=1e-6)
    mission.start_mission()
    _until(mission.is_mission_finished, "the mission to finish", timeout=2 * TIMEOUT)
    progress = mission.mission_progress()
    assert progress.current == progress.total == 3
    # land and disarm
    action.land()
    _until(lambda: telemetry.landed_state() == LandedState.ON_GROUND and not telemetry.armed(),
           "landed and disarmed", timeout=2 * TIMEOUT)


def _version(info: Info):
    try:
        return info.get_version()
    except Exception:  # noqa: BLE001 - InfoError until AUTOPILOT_VERSION arrived
        return None


def _names(param: Param) -> set[str]:
    allp = param.get_all_params()
    return {p.name for p in allp.int_params} | {p.name for p in allp.float_params}


def test_mavsdk_flight_fake_core(tmp_path):
    core = FakeCore(tmp_path / "params.json")
    api_port = _free_udp_port()
    gcs_client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # nobody: a silent GCS
    gcs_client.bind(("127.0.0.1", 0))
    ep = GcsEndpoints(core, api_port=api_port, gcs_port=gcs_client.getsockname()[1],
                      gcs_local_port=0, api_local_port=0)
    try:
        with SimLoop(core, ep) as loop, mavsdk_system(api_port) as (_m, system):
            fly_with_mavsdk(system, in_air_alt=2.0,
                            expect_setpoints=lambda: len(core.setpoints) > 3)
            assert loop.error is None
        assert loop.error is None
        calls = [c[0] for c in core.calls]
        for needed in ("arm", "takeoff", "set_mode", "set_mission", "start_mission", "land"):
            assert needed in calls
        assert any(c == ("set_mode", int(FlightMode.OFFBOARD)) for c in core.calls)
        assert core.params.get("MIS_TAKEOFF_ALT") == 3.0  # set through MAVSDK, persisted
        assert ep.stats.bad_crc == 0 and ep.stats.unknown == 0
    finally:
        ep.close()
        gcs_client.close()


def test_mavsdk_flight_full_stack(tmp_path):
    """The full stack: the plant (lockstep over TCP) + the autopilot runner + the real core,
    at 4x real time (MAVSDK's 20 Hz wall-clock setpoints are then 5 Hz of sim time, above
    PX4's 2 Hz offboard requirement)."""
    runner_mod = pytest.importorskip("octo_sitl.sim.autopilot_runner")
    from px4_helpers import PlantThread

    from octo_sitl.sim.plant_runner import PlantConfig

    api_port = _free_udp_port()
    gcs_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a silent GCS
    gcs_sink.bind(("127.0.0.1", 0))
    made: list[GcsEndpoints] = []

    def endpoints(core):
        ep = GcsEndpoints(core, api_port=api_port, gcs_port=gcs_sink.getsockname()[1],
                          gcs_local_port=0, api_local_port=0)
        made.append(ep)
        return ep

    plant = PlantThread(PlantConfig(speed=4.0))
    runner = None
    thread = None
    try:
        cfg = runner_mod.AutopilotConfig(port=plant.port, param_file=tmp_path / "params.json",
                                         quiet=True, connect_timeout=TIMEOUT)
        runner = runner_mod.AutopilotRunner(cfg, endpoints=endpoints)
        core = runner.core
        result: dict[str, object] = {}
        thread = threading.Thread(target=lambda: result.setdefault("rc", runner.serve()),
                                  name="autopilot", daemon=True)
        thread.start()
        with mavsdk_system(api_port) as (_m, system):
            fly_with_mavsdk(system, in_air_alt=2.0,
                            expect_setpoints=lambda: core.offboard_streaming,
                            mission_speed=None)
        st = made[0].stats
        assert st.bad_crc == 0 and st.unknown == 0 and st.commands > 5
        assert core.params.get("MIS_TAKEOFF_ALT") == 3.0
    finally:
        if runner is not None:
            runner.stop()
        if thread is not None:
            thread.join(TIMEOUT)
            assert not thread.is_alive(), "autopilot thread did not stop"
        plant.stop()
        gcs_sink.close()
    assert result.get("rc") == 0
