"""Options of `octo-sitl autopilot` (AutopilotConfig: ports, ids, wall-clock durations in s),
its exit codes, the lockstep step (us) and what the runner needs of the GCS/API endpoints."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from octo_sitl.mavlink.autopilot_link import PX4_SIM_PORT

EXIT_OK = 0
EXIT_NO_SIMULATOR = 2
EXIT_LOST_ARMED = 3
STEP_US = 4000


class Endpoints(Protocol):
    """What the runner needs of the GCS/API endpoints (optional too, looked up with getattr:
    `companion_sample_usec()`, `on_report`, `logs`)."""

    def sockets(self) -> list: ...

    def service(self, time_usec: int) -> None: ...

    def heartbeat_now(self) -> None: ...

    def close(self) -> None: ...


@dataclass
class AutopilotConfig:
    """Options of `octo-sitl autopilot` (wall-clock durations in s)."""

    host: str = "127.0.0.1"
    port: int = PX4_SIM_PORT  # simulator TCP port (4560 + instance)
    airframe: Path | None = None  # None: the repository's octo_mini
    param_file: Path | None = None  # parameters persisted here (None: not persisted)
    gcs_port: int = 14550
    api_port: int = 14540
    gcs_local_port: int = 18570  # our end of the GCS link (PX4 SITL's)
    api_local_port: int = 14580  # our end of the API link (PX4 SITL's)
    gcs_host: str = "127.0.0.1"
    system_id: int = 1  # MAV_SYS_ID (PX4 SITL instance N: N + 1)
    signing_key: bytes | None = None
    endpoints: bool = True  # create the GCS/API endpoints (False: none)
    deterministic: bool = False
    sync_timeout: float = 5.0  # wall s to wait for the companion's setpoint per step
    sync_lag_steps: int = 0  # deterministic mode waits for a setpoint stamped >= t - lag
    first_sync_timeout: float = 120.0  # wall s to wait for the companion's first setpoint
    connect_timeout: float | None = None  # None: retry forever (as PX4)
    on_drop: str = "exit"  # exit | reconnect
    stall_timeout: float = 10.0  # wall s without HIL_SENSOR before a warning
    log_dir: Path | None = None  # events.log, estimate.csv, log/*/*.ulg (None: no files)
    estimate_log_rate: float = 50.0  # Hz of estimate.csv rows
    quiet: bool = False  # no events on stderr

    def validate(self) -> None:
        from octo_sitl.errors import ConfigError
        if self.on_drop not in ("exit", "reconnect"):
            raise ConfigError(f"--on-drop must be exit or reconnect, got {self.on_drop!r}")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port must be in [0, 65535], got {self.port}")
        if not 1 <= self.system_id <= 255:
            raise ConfigError(f"system id must be in [1, 255], got {self.system_id}")
        if not self.sync_timeout > 0:
            raise ConfigError(f"--sync-timeout must be > 0 s, got {self.sync_timeout}")
        if not 0 <= self.sync_lag_steps <= 250:
            raise ConfigError(f"--sync-lag-steps must be in [0, 250], got {self.sync_lag_steps}")
