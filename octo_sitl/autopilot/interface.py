"""The seam inside the fake autopilot: typed messages between the vehicle core (estimator,
commander, flight control: no MAVLink) and the MAVLink endpoints (ground station and API
links: no physics, no control). Like uORB topics in PX4.

Units SI; NED local frame with its origin at home; PX4's custom_mode encoding (SPEC §9).
"""

from __future__ import annotations

import enum
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Protocol

# -- modes (PX4 custom_mode = main << 16 | sub << 24, SPEC §9) ---------------------------------


class FlightMode(enum.IntEnum):
    """PX4 custom_mode values the fake autopilot implements."""

    MANUAL = 65536
    ALTCTL = 131072
    POSCTL = 196608
    ORBIT = 16973824  # POSCTL main 3, sub-mode PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT 1
    OFFBOARD = 393216
    STABILIZED = 458752
    AUTO_READY = 17039360
    AUTO_TAKEOFF = 33816576
    AUTO_LOITER = 50593792  # "Hold"
    AUTO_MISSION = 67371008
    AUTO_RTL = 84148224
    AUTO_LAND = 100925440
    AUTO_FOLLOW_TARGET = 134479872  # AUTO main 4, sub-mode FOLLOW_TARGET 8


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class CommandResult(enum.IntEnum):
    """MAV_RESULT, what the core answers to a request."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


# -- what the core publishes -----------------------------------------------------------------


@dataclass(frozen=True)
class VehicleStatus:
    """The core's state at sim time `time_usec`, everything an endpoint streams."""

    time_usec: int
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    # estimate, local NED from home
    position: tuple[float, float, float]  # m
    velocity: tuple[float, float, float]  # m/s
    attitude: tuple[float, float, float]  # phi, theta, psi, rad
    quaternion: tuple[float, float, float, float]  # (w, x, y, z) body -> NED
    body_rates: tuple[float, float, float]  # rad/s, FRD
    # global
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float
    home: tuple[float, float, float] | None  # (lat deg, lon deg, alt AMSL m); None: not set
    # sensors
    gps_fix_type: int
    gps_satellites: int
    gps_eph_m: float
    gps_epv_m: float
    gps_latitude_deg: float
    gps_longitude_deg: float
    gps_altitude_m: float
    gps_velocity: tuple[float, float, float]  # m/s, NED
    sensors_healthy: dict[str, bool]  # gyro, accel, mag, baro, gps
    armable: bool  # pre-arm checks pass
    prearm_failure: str  # why not armable ("" when armable)
    battery_voltage: float  # V
    battery_remaining: float  # 0..1
    mission_current: int  # seq of the active item, -1 when none
    mission_count: int
    throttle: float = 0.0  # collective thrust setpoint / maximum collective thrust, 0..1


class VehicleKinematics(NamedTuple):
    """The subset of `VehicleStatus` the high-rate telemetry streams need (the same values);
    a core may offer it as `kinematics()`, much cheaper than the full status per step."""

    time_usec: int
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    attitude: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    body_rates: tuple[float, float, float]
    mission_current: int


@dataclass(frozen=True)
class StatusText:
    """A line for the operator (MAV_SEVERITY: 0 emergency .. 6 info, 7 debug)."""

    severity: int
    text: str


@dataclass(frozen=True)
class MissionReached:
    """The mission item `seq` was reached."""

    seq: int


# -- what endpoints send to the core ---------------------------------------------------------


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (x, y in degE7 for global frames)."""

    seq: int
    frame: int  # MAV_FRAME
    command: int  # MAV_CMD
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = math.nan
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: bool = True


@dataclass(frozen=True)
class PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED, decoded: None components are ignored by type_mask."""

    time_usec: int
    position: tuple[float, float, float] | None  # m, NED
    velocity: tuple[float, float, float] | None  # m/s, NED
    yaw: float | None  # rad
    yaw_rate: float | None = None  # rad/s (used when no yaw is given, as PX4)


@dataclass(frozen=True)
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET, decoded: attitude or body rates (or both) plus thrust in [0, 1]."""

    time_usec: int
    quaternion: tuple[float, float, float, float] | None  # (w, x, y, z), None: ignored
    body_rates: tuple[float, float, float] | None  # rad/s, None: ignored
    thrust: float  # normalised collective thrust, 0..1


@dataclass(frozen=True)
class ActuatorSetpoint:
    """SET_ACTUATOR_CONTROL_TARGET group 0, decoded: motors 1..8 normalised to [0, 1]."""

    time_usec: int
    motors: tuple[float, ...]


OffboardSetpoint = PositionSetpoint | AttitudeSetpoint | ActuatorSetpoint


# -- parameters ------------------------------------------------------------------------------

PARAM_REAL32 = 9  # MAV_PARAM_TYPE_REAL32
PARAM_INT32 = 6  # MAV_PARAM_TYPE_INT32


@dataclass
class Param:
    """One parameter: name (<= 16 chars, as MAVLink carries it), value and bounds."""

    name: str
    value: float
    kind: int = PARAM_REAL32
    minimum: float = -math.inf
    maximum: float = math.inf
    description: str = ""
    default: float = math.nan  # the value it was defined with (the firmware default)


SAVE_DELAY_S = 0.3  # PX4 param_autosave: a save waits 300 ms after a change ...
SAVE_INTERVAL_S = 2.0  # ... and saves at most once per 2 s (parameters.cpp)


@dataclass
class ParamStore:
    """The autopilot's parameter set in a fixed order (the index of PARAM_VALUE), persisted
    as JSON to `path` (written atomically). As PX4's param_autosave
    (src/lib/parameters/parameters.cpp) a change is saved deferred and rate-limited: `set`
    marks the store dirty and `autosave(now_s)` (called by the owner's loop, any monotonic
    clock in s) writes the file SAVE_DELAY_S after the first unsaved change, at most once per
    SAVE_INTERVAL_S; `flush()` writes what is unsaved at once (at exit). A store nobody
    autosaves (`autosave` never called) saves on every `set`, as before."""

    params: dict[str, Param] = field(default_factory=dict)
    path: Path | None = None
    deferred: bool = False  # set by the first autosave(): from then on set() only marks
    dirty_since: float | None = None  # autosave clock of the first unsaved change
    last_save: float = -math.inf  # autosave clock of the last write
    saves: int = 0  # files written
    _clock: float = 0.0  # the latest autosave() time

    def define(self, name: str, value: float, *, kind: int = PARAM_REAL32,
               minimum: float = -math.inf, maximum: float = math.inf,
               description: str = "") -> None:
        """Add a parameter with its default (a persisted value, once loaded, wins)."""
        if not 0 < len(name) <= 16:
            raise ValueError(f"parameter name {name!r} must have 1..16 characters")
        if name in self.params:
            raise ValueError(f"parameter {name} defined twice")
        self.params[name] = Param(name, float(value), kind, minimum, maximum, description,
                                  float(value))

    def index(self, name: str) -> int:
        return list(self.params).index(name)

    def by_index(self, i: int) -> Param:
        return list(self.params.values())[i]

    def get(self, name: str) -> float:
        return self.params[name].value

    def set(self, name: str, value: float) -> Param:
        """Set a parameter; ValueError (with the reason) for unknown names, NaN or out of
        bounds. Integer parameters are rounded."""
        if name not in self.params:
            raise ValueError(f"unknown parameter {name}")
        p = self.params[name]
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{name}: value must be finite")
        if p.kind == PARAM_INT32:
            v = float(round(v))
        if not p.minimum <= v <= p.maximum:
            raise ValueError(f"{name}: {v:g} outside [{p.minimum:g}, {p.maximum:g}]")
        p.value = v
        if self.deferred:
            self.dirty = True
        else:
            self.save()
        return p

    @property
    def dirty(self) -> bool:
        """Changes not written to `path` yet."""
        return self.dirty_since is not None

    @dirty.setter
    def dirty(self, value: bool) -> None:
        if not value:
            self.dirty_since = None
        elif self.dirty_since is None:
            self.dirty_since = self._clock

    def autosave(self, now_s: float) -> bool:
        """Write the file when a deferred save is due (True when written). OSError when
        writing fails (the values stay set and dirty; the next call tries again)."""
        self.deferred = True
        self._clock = now_s
        since = self.dirty_since
        if since is None or self.path is None:
            return False
        if now_s - since < SAVE_DELAY_S or now_s - self.last_save < SAVE_INTERVAL_S:
            return False
        self.last_save = now_s
        self.save()
        return True

    def flush(self) -> None:
        """Write unsaved changes now (at exit)."""
        if self.dirty_since is not None:
            self.save()

    def load(self) -> list[str]:
        """Apply the values persisted at `path`; returns warnings for entries it skipped."""
        if self.path is None or not self.path.exists():
            return []
        try:
            stored = json.loads(self.path.read_text())
        except (OSError, ValueError) as e:
            return [f"{self.path}: ignored, not readable JSON ({e})"]
        warnings = []
        if not isinstance(stored, dict):
            return [f"{self.path}: ignored, expected an object of name -> value"]
        for name, value in stored.items():
            try:
                p = self.params[name]
                v = float(value)
                if not (math.isfinite(v) and p.minimum <= v <= p.maximum):
                    raise ValueError(f"{v} out of bounds")
                p.value = v
            except (KeyError, TypeError, ValueError) as e:
                warnings.append(f"{self.path}: skipped {name}: {e}")
        return warnings

    def save(self) -> None:
        """Write every value to `path` now (atomically; OSError when that fails, the changes
        then stay unsaved)."""
        if self.path is None:
            self.dirty_since = None
            return
        data = json.dumps({n: p.value for n, p in self.params.items()}, indent=1)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".params-")
        with os.fdopen(fd, "w") as f:
            f.write(data)
        os.replace(tmp, self.path)
        self.saves += 1
        self.dirty_since = None


# -- what endpoints may ask of the core ------------------------------------------------------


class VehicleCore(Protocol):
    """The commands an endpoint forwards to the vehicle core; each returns (result, reason),
    reason "" on success or a short operator-readable text (sent as STATUSTEXT on denial)."""

    params: ParamStore

    def status(self) -> VehicleStatus:
        """The latest published state."""
        ...

    def drain_events(self) -> list[StatusText | MissionReached]:
        """Events since the last call, oldest first."""
        ...

    def arm(self, force: bool = False) -> tuple[CommandResult, str]: ...

    def disarm(self, force: bool = False) -> tuple[CommandResult, str]: ...

    def set_mode(self, custom_mode: int) -> tuple[CommandResult, str]: ...

    def takeoff(self, altitude_m: float | None = None) -> tuple[CommandResult, str]:
        """Take off to `altitude_m` above home (None: MIS_TAKEOFF_ALT), then hold."""
        ...

    def land(self) -> tuple[CommandResult, str]: ...

    def return_to_launch(self) -> tuple[CommandResult, str]: ...

    def set_mission(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        """Replace the stored mission (an empty list clears it)."""
        ...

    def mission(self) -> list[MissionItem]:
        """The stored mission (for download)."""
        ...

    def set_current_mission_item(self, seq: int) -> tuple[CommandResult, str]: ...

    def start_mission(self) -> tuple[CommandResult, str]:
        """MAV_CMD_MISSION_START: arm-state permitting, fly the mission in AUTO.MISSION."""
        ...

    def offboard_setpoint(self, setpoint: OffboardSetpoint) -> None:
        """A setpoint from the API link (the core tracks the stream rate and its loss)."""
        ...
