"""Options of `octo-sitl plant` (PlantConfig: SI units, positions and winds NED, wall-clock
durations in s), its exit codes and the default log directory."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from octo_sitl.errors import ConfigError
from octo_sitl.mavlink.simulator_link import PX4_SIM_PORT
from octo_sitl.physics.environment import PX4_HOME, Home, MagneticField
from octo_sitl.physics.faults import RotorFault
from octo_sitl.physics.mocap import MocapConfig
from octo_sitl.physics.payload import Payload
from octo_sitl.physics.world import World

EXIT_OK = 0
EXIT_STALL = 3


@dataclass
class PlantConfig:
    """Options of `octo-sitl plant` (SI; wall-clock durations in s)."""

    host: str = "127.0.0.1"
    port: int = PX4_SIM_PORT  # 0: any free port
    step_us: int = 4000  # lockstep period (250 Hz IMU)
    speed: float = 0.0  # 0: as fast as lockstep allows; 1: wall clock; k: k x real time
    physics_rate: float = 1000.0  # Hz, substeps inside each lockstep step
    motor_time_constant: float | None = None  # s; None: actuators.motor_time_constant_s
    noise: bool = True
    seed: int | None = None  # None: sensors.seed of the YAML
    home: Home = PX4_HOME
    mag_field: MagneticField | None = None  # None: sensors.magnetometer.field of the YAML
    stall_timeout: float = 5.0  # wall s without the lockstep answer before reporting a stall
    on_stall: str = "wait"  # wait | exit
    boot_wait: float | None = None  # wall s per HIL_SENSOR before the first actuator message
    boot_warn_after: float = 60.0  # wall s without any actuator message -> warning
    log_dir: Path | None = None  # None: no files (events still go to `echo`)
    write_log: bool = True
    log_rate: float | None = None  # Hz; None: one row per lockstep step
    once: bool = False  # exit after the first session instead of waiting for a new one
    duration: float | None = None  # sim s per session, then the plant closes the connection
    initial_position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, NED
    initial_rotor_speed: float | None = None  # rad/s (e.g. hover when spawned in the air)
    rotor_faults: tuple[RotorFault, ...] = ()  # injected at their sim times (physics/faults.py)
    payload: Payload | None = None  # heavy cargo picked up or dropped (physics/payload.py)
    wind_model: str = "constant"  # constant: wind_force; dryden: drag, mean wind + gusts
    wind_force: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N, NED (constant model)
    mean_wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s, NED (dryden)
    gust_intensity: str = "none"  # none | light | moderate | severe (dryden)
    world: World | None = None  # walls, pipes, ceiling (physics/world.py); None: outdoor
    mocap: MocapConfig = field(default_factory=MocapConfig)  # served where the world has mocap
    gps_always: bool = False  # HIL_GPS fixes even where the world has no GPS (our autopilot)

    def validate(self) -> None:
        """ConfigError for inconsistent options."""
        if not (self.speed >= 0 and math.isfinite(self.speed)):
            raise ConfigError(f"--speed must be >= 0 (0 = as fast as possible), got {self.speed}")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port must be in [0, 65535], got {self.port}")
        if self.step_us <= 0:
            raise ConfigError(f"step must be > 0 us, got {self.step_us}")
        if not (self.physics_rate > 0 and math.isfinite(self.physics_rate)):
            raise ConfigError(f"--physics-rate must be > 0 Hz, got {self.physics_rate}")
        if self.physics_rate * self.step_us * 1e-6 > 1000:
            raise ConfigError("--physics-rate is more than 1000 substeps per lockstep step")
        if self.motor_time_constant is not None and not (
                self.motor_time_constant >= 0 and math.isfinite(self.motor_time_constant)):
            raise ConfigError(f"--motor-tau must be >= 0 s, got {self.motor_time_constant}")
        if not self.stall_timeout > 0:
            raise ConfigError(f"--stall-timeout must be > 0 s, got {self.stall_timeout}")
        if self.on_stall not in ("wait", "exit"):
            raise ConfigError(f"--on-stall must be wait or exit, got {self.on_stall!r}")
        if self.boot_wait is not None and not self.boot_wait > 0:
            raise ConfigError(f"boot wait must be > 0 s, got {self.boot_wait}")
        if self.duration is not None and not self.duration > 0:
            raise ConfigError(f"--duration must be > 0 s, got {self.duration}")
        if self.log_rate is not None and not self.log_rate > 0:
            raise ConfigError(f"--log-rate must be > 0 Hz, got {self.log_rate}")
        if self.wind_model not in ("constant", "dryden"):
            raise ConfigError(f"--wind-model must be constant or dryden, got {self.wind_model!r}")
        self.mocap.validate()


def default_log_dir(root: Path = Path("runs")) -> Path:
    """runs/plant-YYYYmmdd-HHMMSS (a fresh directory per run), absolute (`root` relative to
    the current directory)."""
    return Path(root).absolute() / datetime.now().strftime("plant-%Y%m%d-%H%M%S")
