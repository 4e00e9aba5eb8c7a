"""`GcsEndpoints`: the dispatch core with every microservice plugged in (the public entry
point of the GCS/API endpoints)."""

from __future__ import annotations

from octo_sitl.autopilot.interface import MissionReached, VehicleCore
from octo_sitl.mavlink.gcs.calibration import SensorCalibration
from octo_sitl.mavlink.gcs.commands import Commands
from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.estimator_status import EstimatorStatusStream
from octo_sitl.mavlink.gcs.failure_injection import FailureInjection
from octo_sitl.mavlink.gcs.follow_target import FollowTargetInput
from octo_sitl.mavlink.gcs.ftp import Ftp
from octo_sitl.mavlink.gcs.heartbeat import Heartbeat
from octo_sitl.mavlink.gcs.highres_imu import HighresImu
from octo_sitl.mavlink.gcs.ids import (
    API_LOCAL_PORT,
    API_PORT,
    COMPONENT_ID,
    GCS_LOCAL_PORT,
    GCS_PORT,
    SYSTEM_ID,
)
from octo_sitl.mavlink.gcs.log_transfer import LogTransfer
from octo_sitl.mavlink.gcs.manual import ManualControl
from octo_sitl.mavlink.gcs.metadata import ComponentMetadata
from octo_sitl.mavlink.gcs.missions import Missions
from octo_sitl.mavlink.gcs.offboard import Offboard
from octo_sitl.mavlink.gcs.orbit import Orbit
from octo_sitl.mavlink.gcs.origin import GlobalOrigin
from octo_sitl.mavlink.gcs.params import Parameters
from octo_sitl.mavlink.gcs.shell import Shell
from octo_sitl.mavlink.gcs.telemetry import NORMAL_RATES, ONBOARD_RATES, Telemetry


class GcsEndpoints(Dispatch):
    """The GCS (QGC/MAVProxy) and API (MAVSDK/companion) MAVLink links of the fake autopilot.

    `service(time_usec)` once per sim step; `sockets()` for the runner's select; `close()`.
    `stats` sums both links' counters, `link_stats[name]` holds each link's ("gcs", "api").
    The microservices are attributes: `commands`, `telemetry`, `heartbeat`, `params`,
    `missions`, `offboard`, `manual`, `ftp`, `metadata`, `failures`, `shell`, `calibration`,
    `logs`, `highres_imu`.
    """

    def __init__(self, core: VehicleCore, *, host: str = "127.0.0.1", gcs_port: int = GCS_PORT,
                 api_port: int = API_PORT, gcs_local_port: int = GCS_LOCAL_PORT,
                 api_local_port: int = API_LOCAL_PORT, signing_key: bytes | None = None,
                 bind_host: str = "127.0.0.1", system_id: int = SYSTEM_ID,
                 component_id: int = COMPONENT_ID, max_datagrams: int = 64,
                 max_messages: int = 64, max_bytes: int = 1 << 18,
                 rx_budget_s: float = 0.001) -> None:
        super().__init__(core, host=host, gcs_port=gcs_port, api_port=api_port,
                         gcs_local_port=gcs_local_port, api_local_port=api_local_port,
                         signing_key=signing_key, bind_host=bind_host, system_id=system_id,
                         component_id=component_id, max_datagrams=max_datagrams,
                         max_messages=max_messages, max_bytes=max_bytes,
                         rx_budget_s=rx_budget_s)
        self.commands = Commands(self)
        self.telemetry = Telemetry(self, self.commands,
                                   {"gcs": NORMAL_RATES, "api": ONBOARD_RATES})
        self.heartbeat = Heartbeat(self, self.commands, self.telemetry)
        self.highres_imu = HighresImu(self, self.telemetry)
        self.estimator_status = EstimatorStatusStream(self, self.telemetry)
        self.params = Parameters(self)
        self.missions = Missions(self, self.commands, self.telemetry)
        self.offboard = Offboard(self)
        self.manual = ManualControl(self)
        self.ftp = Ftp(self)
        self.metadata = ComponentMetadata(self, self.telemetry, self.ftp)
        self.failures = FailureInjection(self, self.commands)
        self.orbit = Orbit(self, self.commands)
        self.follow_target = FollowTargetInput(self)
        self.origin = GlobalOrigin(self, self.telemetry)
        self.shell = Shell(self)
        self.calibration = SensorCalibration(self, self.commands)
        self.logs = LogTransfer(self)  # its `root` set by the runner (the ULog folder)
        self.streams = self.telemetry
        # in this order: acks first
        self.ticks += [self.missions.tick, self.params.tick, self.orbit.tick]
        self.event_handlers[MissionReached] = lambda e: self.missions.reached(e.seq)

    def set_message_interval(self, link: str, msg_id: int, interval_us: int) -> bool:
        """As SET_MESSAGE_INTERVAL: > 0 interval, 0 the link's default, -1 off."""
        return self.telemetry.set_interval(link, msg_id, interval_us)

    def message_interval(self, link: str, msg_id: int) -> int:
        """The current interval of a stream in us (-1 off, 0 not a stream we have)."""
        return self.telemetry.interval(link, msg_id)

    def heartbeat_now(self) -> None:
        """Send a HEARTBEAT on both links at once (while the simulation is held, so that a
        client starting late still finds the autopilot)."""
        if self.closed:
            return
        self.emit_all(self.heartbeat.message(self.vehicle()))
        for lk in self.all_links:
            if lk.out:
                lk.flush()

    def close(self) -> None:
        """Write the unsaved parameters, then close both sockets (idempotent)."""
        if not self.closed and hasattr(self, "params"):
            self.params.flush()
        super().close()

    def __enter__(self) -> GcsEndpoints:
        return self
