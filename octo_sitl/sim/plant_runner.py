"""`octo-sitl plant`: the octorotor as a PX4 simulator (lockstep over MAVLink, SPEC §7).

One session per autopilot connection:

    send HIL_SENSOR(t) [+ HIL_GPS, HIL_STATE_QUATERNION when due]
    -> wait for the HIL_ACTUATOR_CONTROLS answering it -> step the physics 4 ms -> t += 4 ms

PX4 sends no actuator message while it boots (~50 ms of sim time after the first HIL_SENSOR),
and its startup waits in sim time, so until the first one arrives each HIL_SENSOR waits at
most `boot_wait` (default one step of wall clock: PX4 boots at real time) before the plant
advances, disarmed. From the first actuator message on the plant is in strict lockstep: it
never sends the next HIL_SENSOR before the answer to the last one.

Which HIL_SENSOR an actuator message answers is read from its time_usec. PX4 stamps it with
its lockstep clock, hrt_absolute_time() = last HIL_SENSOR time - first HIL_SENSOR time
("offset" clock); other autopilots may copy the HIL_SENSOR time ("exact" clock). The plant's
sample n has time_usec = 2000 + 4000 n (never 0, and not a multiple of 4000), so the first
non-zero actuator time tells the two apart (a multiple of 4000: offset; 2000 mod 4000: exact;
anything else: every message counts as an answer). Older answers are stale (counted,
ignored); time_usec 0 always counts as an answer. The log's t is 4 ms n.

A dropped connection is logged, the vehicle and sensors reset, and the plant waits
for a new connection (PX4 itself must be restarted). Everything noteworthy goes to the event
log (events.log and stderr); the flight goes to log.csv (log_<n>.csv for connection n >= 2).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TextIO

import numpy as np

from octo_sitl.actuators import ActuatorCommand, ActuatorMap, Actuators, RotorCommand
from octo_sitl.errors import ConfigError
from octo_sitl.mavlink.simulator_link import (
    ESTIMATOR_TYPES,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MSG_ID_HIL_STATE_QUATERNION,
    PX4_SIM_PORT,
    CommandRequest,
    Heartbeat,
    LinkClosed,
    LinkEvent,
    MessageIntervalRequest,
    OtherMessage,
    SimulatorConnection,
    SimulatorServer,
    StateSample,
)
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.environment import PX4_HOME, Home, MagneticField, earth_field
from octo_sitl.physics.faults import RotorFault, rotor_health
from octo_sitl.physics.mocap import MocapConfig, MocapSensor
from octo_sitl.physics.optical_flow import OpticalFlowSensor
from octo_sitl.physics.payload import Payload, applied_time
from octo_sitl.physics.plant import PhysicsModel, Plant, initial_state
from octo_sitl.physics.rangefinder import RangeFinders
from octo_sitl.physics.sensors import SensorConfig, SensorSuite, Truth
from octo_sitl.physics.turbulence import AirStream
from octo_sitl.physics.world import World
from octo_sitl.sim.pacing import Pacer
from octo_sitl.sim.plant_log import (  # noqa: F401 (EXTRA_LOG_COLUMNS: re-exported)
    EXTRA_LOG_COLUMNS,
    PLANT_LOG_COLUMNS,
    ROW_FORMAT,
)
from octo_sitl.sim.plant_log import CsvLog as _CsvLog
from octo_sitl.sim.plant_log import LogRow as _Row
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import effectiveness

DEFAULT_STATE_INTERVAL_US = 5000  # SET_MESSAGE_INTERVAL param2 = 0 ("default rate")


def sample_time_us(n: int, step_us: int = 4000) -> int:
    """time_usec of the plant's n-th sample: step/2 + n step (2000 + 4000 n)."""
    return step_us // 2 + n * step_us


def classify_clock(time_usec: int, step_us: int = 4000) -> str:
    """The autopilot's actuator clock from a non-zero time_usec: 'offset' (PX4: HIL_SENSOR time
    minus the first one), 'exact' (the HIL_SENSOR time itself) or 'any' (unrelated)."""
    if time_usec % step_us == 0:
        return "offset"
    if time_usec % step_us == step_us // 2:
        return "exact"
    return "any"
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


class EventLog:
    """Timestamped events to a file and/or a stream; kept in memory for tests (`records`)."""

    def __init__(self, path: Path | None = None, echo: TextIO | None = sys.stderr,
                 keep: int = 10000) -> None:
        self._file = open(path, "a", buffering=1) if path is not None else None  # noqa: SIM115
        self._echo = echo
        self.records: deque[tuple[str, str, float | None]] = deque(maxlen=keep)
        self._cond = threading.Condition()

    def emit(self, kind: str, text: str, sim_time: float | None = None) -> None:
        """Record one event of `kind` at sim time `sim_time` (s)."""
        stamp = datetime.now().isoformat(timespec="milliseconds")
        sim = f" sim={sim_time:.3f}s" if sim_time is not None else ""
        line = f"{stamp}{sim} {kind}: {text}"
        with self._cond:
            self.records.append((kind, text, sim_time))
            self._cond.notify_all()
        if self._file is not None:
            self._file.write(line + "\n")
        if self._echo is not None:
            print(line, file=self._echo, flush=True)

    def count(self, kind: str) -> int:
        """Number of recorded events of `kind`."""
        with self._cond:
            return sum(1 for k, _, _ in self.records if k == kind)

    def wait_for(self, kind: str, timeout: float, count: int = 1) -> bool:
        """Block until `count` events of `kind` were recorded (False after `timeout` s)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while sum(1 for k, _, _ in self.records if k == kind) < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def close(self) -> None:
        """Close the file."""
        if self._file is not None:
            self._file.close()
            self._file = None


@dataclass
class SessionResult:
    """How one connection went."""

    peer: str
    steps: int = 0  # physics steps (one per lockstep step)
    answered: int = 0  # steps driven by an actuator message
    sim_time: float = 0.0  # s
    reason: str = ""  # dropped | duration | stall | stopped
    stale: int = 0  # actuator messages that answered an older HIL_SENSOR
    clamped: int = 0  # channel values clamped
    stalls: int = 0
    log_path: Path | None = None
    wall_time: float = 0.0  # s from connection to the end of the session
    stats: dict = field(default_factory=dict)


class _EndSession(Exception):
    """Ends a session; `reason` is dropped | duration | stall | stopped."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass
class _SessionState:
    """Mutable state of one connection's lockstep loop."""

    wall_connect: float
    n: int = 0  # lockstep steps done
    lockstep: bool = False  # first actuator message seen
    clock: str | None = None  # the autopilot's actuator clock (classify_clock)
    state_interval: int = 0  # HIL_STATE_QUATERNION interval, us (0: off)
    next_state_us: int = 0
    heartbeat_seen: bool = False
    seen_other: set[str] = field(default_factory=set)
    boot_warned: bool = False
    last_answer_wall: float = 0.0
    reported_bad: int = 0
    last_bad_report: int = -10**9
    reported_clamped: int = 0
    last_clamp_report: int = -10**9
    crashes: int = 0  # crashes reported in this session
    contacts: int = 0  # hull contacts with the world's geometry reported in this session
    payload_reported: bool = False  # the payload's pick-up or drop is in the events


@dataclass
class _Lockstep:
    """One session's lockstep loop: its link, state and the step in flight."""

    conn: SimulatorConnection
    stop: threading.Event
    res: SessionResult
    log: _CsvLog | None
    ss: _SessionState
    row: _Row
    boot_wait: float  # wall s per HIL_SENSOR before the first answer
    rows_per_log: int
    max_steps: int | None
    t_us: int = 0  # the pending HIL_SENSOR's time
    sim_t: float = 0.0  # s, its sim time
    truth: Truth | None = None  # the truth it was sampled from
    answer: ActuatorCommand | None = None  # its answer (None: none while booting)


class PlantRunner:
    """Listens for the autopilot and runs lockstep sessions until stopped."""

    def __init__(self, airframe: Airframe, config: PlantConfig | None = None,
                 events: EventLog | None = None) -> None:
        self.config = config = config or PlantConfig()
        config.validate()
        self.airframe = airframe
        self.events = events or EventLog(None)
        self.map = ActuatorMap.from_airframe(airframe)
        self.sensor_config = SensorConfig.from_airframe(airframe)
        tau = (self.map.motor_time_constant if config.motor_time_constant is None
               else config.motor_time_constant)
        self.motor_time_constant = tau
        dryden = config.wind_model == "dryden"
        self.model = PhysicsModel.build(airframe, motor_time_constant=tau,
                                        rotor_faults=config.rotor_faults,
                                        wind_force=config.wind_force, drag=dryden,
                                        world=config.world,
                                        payload=None if config.payload is None else
                                        config.payload.check(airframe.mass, config.duration))
        if config.world is not None:
            config.world.check_start(config.initial_position, airframe.hull_radius)
        # The air the vehicle flies through, one sample per lockstep step (seeded by --seed).
        self._air = (AirStream(config.gust_intensity, config.mean_wind, config.step_us * 1e-6,
                               0 if config.seed is None else config.seed) if dryden else None)
        s0 = initial_state(position=config.initial_position)
        if config.initial_rotor_speed is not None:
            s0[dyn.ROTOR:dyn.ROTOR + dyn.N_ROTORS] = config.initial_rotor_speed
        self.plant = Plant(airframe, self.model, physics_rate=config.physics_rate, state=s0)
        self.step = config.step_us * 1e-6
        field_ = config.mag_field or self.sensor_config.mag_field
        if field_ is None:
            field_ = earth_field(config.home, self.sensor_config.wmm_year,
                                 warn=lambda t: self.events.emit("warning", t))
        self.field = field_
        self.sensors = SensorSuite(self.sensor_config, config.home, field_, step=self.step,
                                   noise=config.noise, seed=config.seed)
        w = config.world
        # Motion capture where the world has it (ODOMETRY); GPS fixes only where it has GPS.
        self.mocap = (MocapSensor(config.mocap, step=self.step, noise=config.noise,
                                  seed=self.sensors.seed)
                      if w is not None and "mocap" in w.positioning else None)
        self.send_gps = w is None or w.has_gps or config.gps_always
        self.ranges = (RangeFinders(w, noise=config.noise, seed=self.sensors.seed)
                       if w is not None and "range" in w.positioning else None)
        self.flow = (OpticalFlowSensor(w, step=self.step, noise=config.noise,
                                       seed=self.sensors.seed)
                     if w is not None and "flow" in w.positioning else None)
        self._estimator = ESTIMATOR_TYPES[config.mocap.estimator]
        self.actuators = Actuators(self.map)
        self._c_a = effectiveness(airframe)
        self._acc = np.zeros(6)
        self._f = np.zeros(3)
        self._n_sub = max(1, round(self.step * config.physics_rate))
        self.server: SimulatorServer | None = None
        self.sessions: list[SessionResult] = []
        self._stop = threading.Event()
        self.ready = threading.Event()  # set once listening

    # -- lifecycle

    @property
    def port(self) -> int:
        """The TCP port listened on (after `open`)."""
        if self.server is None:
            raise RuntimeError("plant is not listening yet")
        return self.server.port

    def open(self) -> int:
        """Start listening; returns the port. ConfigError when the port is taken."""
        if self.server is None:
            c = self.config
            try:
                self.server = SimulatorServer(c.host, c.port)
            except OSError as e:
                raise ConfigError(f"cannot listen on {c.host}:{c.port}: {e.strerror or e} "
                                  f"(another simulator running? use --instance N)") from None
            self.events.emit("listening", f"waiting for the autopilot on TCP "
                                          f"{c.host}:{self.server.port}")
            w = c.world
            if w is not None:
                n = len(w.primitive_names())
                later = w.not_flown()
                r = self.airframe.hull_radius
                self.events.emit("world", f"{w.label}: {n} primitives "
                                          f"(walls, pipes, ceiling); hull sphere {r:g} m; "
                                          f"positioning {', '.join(w.positioning)}"
                                          + self._positioning_note(later))
            self.ready.set()
        return self.server.port

    def _positioning_note(self, later: list[str]) -> str:
        """What the plant sends for the world's positioning (the `world` event)."""
        parts = []
        if self.mocap is not None:
            m = self.config.mocap
            d = m.delivered_latency(self.step)
            parts.append(f"mocap: ODOMETRY (estimator {m.estimator}) at {m.rate_hz:g} Hz, noise "
                         f"{m.position_noise_m * 1e3:g} mm / {m.attitude_noise_deg:g} deg / "
                         f"{m.velocity_noise_m_s:g} m/s, latency {d * 1e3:g} ms"
                         + "".join(f", dropout {a:g}-{b:g} s" for a, b in m.dropouts))
        if self.ranges is not None:
            rc = self.ranges.config
            parts.append(f"range: DISTANCE_SENSOR down, up, right, left at {rc.rate_hz:g} Hz, "
                         f"{rc.min_m:g}-{rc.max_m:g} m, noise {rc.noise_m * 100:g} cm")
        if self.flow is not None:
            fc = self.flow.config
            parts.append(f"flow: HIL_OPTICAL_FLOW at {fc.rate_hz:g} Hz, {fc.min_m:g}-"
                         f"{fc.max_m:g} m, noise {fc.noise_rad_s:g} rad/s")
        if not self.send_gps:
            parts.append("no GPS: HIL_GPS not sent")
        if later:
            parts.append(f"not served yet: {', '.join(later)}")
        return f" ({'; '.join(parts)})" if parts else ""

    def stop(self) -> None:
        """Ask `serve` to return (thread-safe)."""
        self._stop.set()

    def close(self) -> None:
        """Stop listening."""
        if self.server is not None:
            self.server.close()
            self.server = None

    def serve(self, stop: threading.Event | None = None) -> int:
        """Accept connections and run sessions until stopped (or after one with `once`).
        Returns the exit code (EXIT_STALL after a stall with on_stall=exit)."""
        stop = stop or self._stop
        self.open()
        assert self.server is not None
        try:
            while not (stop.is_set() or self._stop.is_set()):
                conn = self.server.accept(0.1)
                if conn is None:
                    continue
                result = self._session(conn, stop)
                self.sessions.append(result)
                if result.reason == "stall":
                    return EXIT_STALL
                if self.config.once or result.reason == "stopped":
                    break
            return EXIT_OK
        finally:
            self.close()

    # -- one connection

    def _stopping(self, stop: threading.Event) -> bool:
        return stop.is_set() or self._stop.is_set()

    def _session(self, conn: SimulatorConnection, stop: threading.Event) -> SessionResult:
        res, log = self._open_session(conn)
        wall_start = time.monotonic()
        try:
            self._lockstep(conn, stop, res, log)
        finally:
            self._close_session(conn, res, log, wall_start)
        return res

    def _open_session(self, conn: SimulatorConnection) -> tuple[SessionResult, _CsvLog | None]:
        """Reset the vehicle for a new connection; its result and log (None: no log)."""
        c = self.config
        ev = self.events
        number = len(self.sessions) + 1
        res = SessionResult(conn.peer)
        self.plant.reset()
        self.sensors.reset()
        if self.mocap is not None:
            self.mocap.reset()
        if self.ranges is not None:
            self.ranges.reset()
        if self.flow is not None:
            self.flow.reset()
        self.actuators.reset()
        ev.emit("connected", f"autopilot connected from {conn.peer} (connection {number}); "
                             f"seed {self.sensors.seed}, noise {'on' if c.noise else 'off'}, "
                             f"motor lag {self.motor_time_constant * 1e3:.0f} ms, "
                             f"magnetic field {self.field.source}", 0.0)
        log = None
        if c.log_dir is not None and c.write_log:
            c.log_dir.mkdir(parents=True, exist_ok=True)
            name = "log.csv" if number == 1 else f"log_{number}.csv"
            log = _CsvLog(c.log_dir / name, PLANT_LOG_COLUMNS, ROW_FORMAT)
            res.log_path = log.path
        return res, log

    def _close_session(self, conn: SimulatorConnection, res: SessionResult,
                       log: _CsvLog | None, wall_start: float) -> None:
        """Close the connection and the logs (log.csv, log.ulg) and report the session."""
        ev = self.events
        number = len(self.sessions) + 1
        res.wall_time = time.monotonic() - wall_start
        conn.close()
        if log is not None:
            log.close()
            try:
                dt = log.write_ulog(log.path.with_suffix(".ulg"))
                ev.emit("ulog", f"wrote {log.path.with_suffix('.ulg').name} in "
                                f"{dt:.3f} s", res.sim_time)
            except (OSError, ValueError) as e:
                ev.emit("ulog", f"could not write the ULog: {e}", res.sim_time)
        res.clamped = self.actuators.clamped_total
        st = conn.stats
        res.stats = {"bytes_received": st.bytes_received, "bytes_sent": st.bytes_sent,
                     "messages": st.messages, "bad_frames": st.bad_frames,
                     "unknown": st.unknown, "other": st.other, "resyncs": st.resyncs}
        a = self.actuators
        if self.mocap is not None:
            m = self.mocap
            ev.emit("mocap", f"{m.measured} poses measured, {m.delivered} sent as "
                             f"ODOMETRY, {m.dropped} lost in dropouts", res.sim_time)
        ev.emit("session", f"connection {number} ended ({res.reason}) after {res.steps} "
                           f"steps ({res.answered} answered), sim {res.sim_time:.3f} s; "
                           f"clamped {a.clamped_total} (NaN {a.nan_count}, inf "
                           f"{a.inf_count}, range {a.range_count}), stale {res.stale}, "
                           f"bad frames {st.bad_frames}, unknown {st.unknown}, "
                           f"resyncs {st.resyncs}", res.sim_time)
        if res.reason == "dropped":
            ev.emit("reset", "vehicle reset to its initial state; waiting for a new "
                             "connection (restart PX4: it does not reconnect)", 0.0)

    def _lockstep(self, conn: SimulatorConnection, stop: threading.Event, res: SessionResult,
                  log: _CsvLog | None) -> None:
        """Run lockstep steps until the session ends (sets `res.reason`)."""
        c = self.config
        st = self._start_lockstep(conn, stop, res, log)
        pacer = Pacer(self.step, c.speed) if c.speed > 0 else None
        if pacer is not None:
            pacer.start()
        try:
            while True:
                self._send_step(st)
                cmd = self._receive_step(st)
                code = self._advance(cmd)
                self._finish_step(st, cmd, code)
                if pacer is not None:
                    slow = pacer.pace(st.ss.n, judge=cmd.armed)
                    if slow:
                        self.events.emit("realtime", slow, res.sim_time)
        except _EndSession as end:
            res.reason = end.reason
        finally:
            if pacer is not None:
                self.events.emit("realtime", pacer.summary(), res.sim_time)
            self._end_lockstep(st)

    def _start_lockstep(self, conn: SimulatorConnection, stop: threading.Event,
                        res: SessionResult, log: _CsvLog | None) -> _Lockstep:
        """The state of a session's lockstep loop (`_send_step` ... `_finish_step`)."""
        c = self.config
        dt = self.step
        boot_wait = c.boot_wait if c.boot_wait is not None else dt / max(c.speed, 1.0)
        rows_per_log = 1 if c.log_rate is None else max(1, round(1.0 / (c.log_rate * dt)))
        max_steps = None if c.duration is None else max(1, round(c.duration / dt))
        ss = _SessionState(wall_connect=time.monotonic())
        ss.last_answer_wall = ss.wall_connect
        self._mocap_lost = False
        return _Lockstep(conn, stop, res, log, ss, _Row(), boot_wait, rows_per_log, max_steps)

    def _end_lockstep(self, st: _Lockstep) -> None:
        """Flush the last partial log row."""
        if st.log is not None and st.row.n:
            self._flush_row(st.log, st.row)

    def _send_step(self, st: _Lockstep) -> None:
        """Sample the sensors and send HIL_SENSOR (+ GPS, state, mocap, ranges) of step n."""
        ss, conn, mocap = st.ss, st.conn, self.mocap
        n = ss.n
        st.t_us = t_us = sample_time_us(n, self.config.step_us)
        st.sim_t = sim_t = n * self.step
        st.truth = truth = self._truth()
        sample = self.sensors.sample(t_us, truth)
        gps = self.sensors.gps(t_us)
        if not self.send_gps:
            gps = None
        odom = None
        if mocap is not None:
            odom = mocap.step(t_us, sim_t, truth)
            self._report_mocap(mocap, sim_t)
        rng = self.ranges.step(t_us, truth) if self.ranges is not None else None
        flow = self.flow.step(t_us, truth) if self.flow is not None else None
        state = None
        if ss.state_interval > 0 and t_us >= ss.next_state_us:
            state = self._state(t_us, truth)
            ss.next_state_us += ss.state_interval
            if ss.next_state_us <= t_us:
                ss.next_state_us = t_us + ss.state_interval
        try:
            if odom is None and not rng and flow is None:
                conn.send_step(sample, gps, state)
            else:
                conn.send_step(sample, gps, state, odom, self._estimator, rng, flow)
        except LinkClosed as e:
            raise self._dropped(str(e), sim_t, t_us, "sending HIL_SENSOR") from None

    def _receive_step(self, st: _Lockstep) -> RotorCommand:
        """Wait for the answer to the step's HIL_SENSOR; the rotor command it gives."""
        answer = self._wait_answer(st.conn, st.stop, st.res, st.ss, st.t_us, st.sim_t,
                                   st.boot_wait)
        st.answer = answer
        if answer is not None:
            st.ss.last_answer_wall = time.monotonic()
            st.res.answered += 1
            return self.actuators.apply(answer)
        return self.actuators.idle()

    def _finish_step(self, st: _Lockstep, cmd: RotorCommand, code: int) -> None:
        """After the physics step: counters, events, the log row; _EndSession at the
        session's duration."""
        c, ss, res = self.config, st.ss, st.res
        ss.n = n = ss.n + 1
        res.steps = n
        res.sim_time = n * self.step
        self._report_step(st.conn, ss, cmd, st.answer, code, st.sim_t)
        if st.log is not None:
            self._log_row(st.log, st.row, st.rows_per_log, st.truth, st.sim_t, st.t_us, cmd,
                          self._c_a)
        if st.max_steps is not None and n >= st.max_steps:
            self.events.emit("duration", f"session duration {c.duration} s reached; "
                                         f"closing the connection", res.sim_time)
            raise _EndSession("duration")

    def _report_mocap(self, mocap: MocapSensor, sim_t: float) -> None:
        """Events where a dropout begins and ends (the log shows the dropout)."""
        lost = mocap.in_dropout(sim_t)
        if lost != self._mocap_lost:
            self._mocap_lost = lost
            self.events.emit("mocap", "dropout: no motion-capture poses from now on" if lost
                             else "dropout over: motion-capture poses again", sim_t)

    def _wait_answer(self, conn: SimulatorConnection, stop: threading.Event,
                     res: SessionResult, ss: _SessionState, t_us: int, sim_t: float,
                     boot_wait: float) -> ActuatorCommand | None:
        """Handle the autopilot's messages until the HIL_ACTUATOR_CONTROLS answering the
        HIL_SENSOR at t_us (None: still booting and `boot_wait` is over)."""
        c, ev = self.config, self.events
        sent_wall = time.monotonic()
        stalled = False
        while True:
            if self._stopping(stop):
                raise _EndSession("stopped")
            if ss.lockstep:
                timeout = 0.05
            else:
                left = sent_wall + boot_wait - time.monotonic()
                if left <= 0:
                    return None
                timeout = min(left, 0.05)
            try:
                e = conn.next_event(timeout)
            except LinkClosed as err:
                raise self._dropped(str(err), sim_t, t_us,
                                    "waiting for HIL_ACTUATOR_CONTROLS") from None
            if e is None:
                now = time.monotonic()
                if ss.lockstep and not stalled and now - sent_wall >= c.stall_timeout:
                    stalled = True
                    res.stalls += 1
                    ev.emit("stall", f"no HIL_ACTUATOR_CONTROLS for {now - sent_wall:.1f} s "
                                     f"(wall) after HIL_SENSOR time_usec={t_us} (sim t = "
                                     f"{sim_t:.3f} s, step {ss.n}); last message from the "
                                     f"autopilot: {conn.last_received_name}, last answer "
                                     f"{now - ss.last_answer_wall:.1f} s ago; "
                                     + ("exiting" if c.on_stall == "exit" else "still waiting"),
                            sim_t)
                    if c.on_stall == "exit":
                        raise _EndSession("stall")
                elif (not ss.lockstep and not ss.boot_warned
                      and now - ss.wall_connect >= c.boot_warn_after):
                    ss.boot_warned = True
                    ev.emit("warning", f"no HIL_ACTUATOR_CONTROLS yet "
                                       f"{now - ss.wall_connect:.0f} s (wall) after "
                                       f"connecting; is the autopilot a lockstep PX4 SITL?",
                            sim_t)
                continue
            if isinstance(e, ActuatorCommand):
                if self._answers(e, res, ss, t_us, sim_t):
                    if stalled:
                        ev.emit("resumed", f"autopilot answered after "
                                           f"{time.monotonic() - sent_wall:.1f} s (wall)", sim_t)
                    return e
            else:
                self._on_message(conn, e, ss, t_us, sim_t)

    def _answers(self, e: ActuatorCommand, res: SessionResult, ss: _SessionState, t_us: int,
                 sim_t: float) -> bool:
        """Whether `e` answers the pending HIL_SENSOR at t_us (else it is stale)."""
        ev = self.events
        step_us = self.config.step_us
        if not ss.lockstep:
            ss.lockstep = True
            ev.emit("lockstep", f"first HIL_ACTUATOR_CONTROLS (time_usec={e.time_usec}, mode "
                                f"{e.mode}) after {ss.n + 1} HIL_SENSOR; strict lockstep from "
                                f"now on", sim_t)
        tu = e.time_usec
        if ss.clock is None and tu != 0:
            ss.clock = classify_clock(tu, step_us)
            ev.emit("clock", f"autopilot actuator clock: {ss.clock} (time_usec={tu} while "
                             f"HIL_SENSOR {t_us} pending)", sim_t)
        if tu == 0 or ss.clock == "any":
            return True
        if tu >= (t_us if ss.clock == "exact" else t_us - sample_time_us(0, step_us)):
            return True
        res.stale += 1
        if res.stale == 1:
            ev.emit("stale", f"ignored HIL_ACTUATOR_CONTROLS time_usec={tu} (answers an older "
                             f"HIL_SENSOR; pending {t_us})", sim_t)
        return False

    def _on_message(self, conn: SimulatorConnection, e: LinkEvent, ss: _SessionState,
                    t_us: int, sim_t: float) -> None:
        """Commands, heartbeats and other messages from the autopilot."""
        ev = self.events
        if isinstance(e, MessageIntervalRequest):
            interval = self._message_interval(conn, e, sim_t)
            if interval is not None:
                ss.state_interval = interval
                ss.next_state_us = t_us + self.config.step_us
        elif isinstance(e, CommandRequest):
            self._ack(conn, e.command, MAV_RESULT_UNSUPPORTED, e.source_system,
                      e.source_component)
            ev.emit("command", f"COMMAND_LONG {e.command} from {e.source_system}/"
                               f"{e.source_component}: unsupported", sim_t)
        elif isinstance(e, Heartbeat):
            if not ss.heartbeat_seen:
                ss.heartbeat_seen = True
                ev.emit("heartbeat", f"HEARTBEAT from {e.source_system}/{e.source_component} "
                                     f"(autopilot {e.autopilot}, type {e.vehicle_type})", sim_t)
        elif isinstance(e, OtherMessage) and e.name not in ss.seen_other:
            ss.seen_other.add(e.name)
            ev.emit("ignored", f"ignoring {e.name} messages from the autopilot", sim_t)

    def _report_step(self, conn: SimulatorConnection, ss: _SessionState, cmd: RotorCommand,
                     answer: ActuatorCommand | None, code: int, sim_t: float) -> None:
        """Crash, malformed input and clamped commands (rate limited: one per sim second)."""
        ev, n = self.events, ss.n
        af = self.airframe
        contacts = self.plant.contacts
        if code == dyn.STEP_CRASH and self.plant.wall_crash:
            ss.crashes += 1
            ss.contacts = contacts
            what, speed = self.plant.last_contact()
            ev.emit("crash", f"crash {ss.crashes}: the hull hit {what} at {speed:.2f} m/s "
                             f"(crash above {af.hull_crash_speed:g} m/s into a surface); the "
                             f"simulation goes on (the vehicle stays against it)",
                    sim_t + self.step)
        elif code == dyn.STEP_CRASH:  # every impact (Plant.step: once per crash)
            ss.crashes += 1
            vz, tilt = self.plant.impact
            ev.emit("crash", f"crash {ss.crashes}: the vehicle hit the ground at "
                             f"{max(vz, 0.0):.1f} m/s, tilted {math.degrees(tilt):.0f} deg "
                             f"(crash above {af.crash_speed:g} m/s or "
                             f"{math.degrees(af.crash_tilt):.0f} deg); the simulation goes on "
                             f"(the vehicle lies where it hit and can take off again)",
                    sim_t + self.step)
        if not ss.payload_reported and self.config.payload is not None:
            t_payload = applied_time(self.model.params)
            if t_payload is not None:
                ss.payload_reported = True
                pl = self.config.payload
                ev.emit("payload", f"{'dropped' if pl.drop else 'picked up'} {pl.mass:g} kg "
                                   f"at the centre of gravity: the vehicle's mass is now "
                                   f"{self.model.params[dyn.P_MASS]:g} kg", t_payload)
        if contacts > ss.contacts:  # contacts slower than the crash speed
            ss.contacts = contacts
            what, speed = self.plant.last_contact()
            ev.emit("contact", f"contact {contacts}: the hull touched {what} at {speed:.2f} m/s "
                               f"(below the crash speed {af.hull_crash_speed:g} m/s): it stops "
                               f"moving into the surface and slides along it", sim_t + self.step)
        st = conn.stats
        bad = st.bad_frames + st.unknown + st.resyncs
        if bad > ss.reported_bad and n - ss.last_bad_report >= 250:
            ev.emit("malformed", f"received {st.bad_frames} malformed frames, {st.unknown} "
                                 f"unknown messages, {st.resyncs} resyncs so far (skipped)",
                    sim_t)
            ss.reported_bad = bad
            ss.last_bad_report = n
        if cmd.clamped and n - ss.last_clamp_report >= 250:
            a = self.actuators
            ev.emit("clamped", f"clamped {a.clamped_total - ss.reported_clamped} control values "
                               f"(total NaN {a.nan_count}, inf {a.inf_count}, out of [0, 1] "
                               f"{a.range_count}); latest controls {_fmt_controls(answer)}",
                    sim_t)
            ss.reported_clamped = a.clamped_total
            ss.last_clamp_report = n

    def _advance(self, cmd: RotorCommand) -> int:
        """One lockstep step of physics (`_n_sub` RK4 substeps of Plant.step)."""
        if self._air is not None:
            self.model.params[dyn.P_AIR : dyn.P_AIR + 3] = self._air.next()
        return self.plant.step(cmd.rotor_speed, self.step)

    def _dropped(self, why: str, sim_t: float, t_us: int, doing: str) -> _EndSession:
        """Log a dropped connection; returns the exception that ends the session."""
        self.events.emit("dropped", f"connection dropped ({why}) while {doing}; last HIL_SENSOR "
                                    f"time_usec={t_us} (sim t = {sim_t:.3f} s)", sim_t)
        return _EndSession("dropped")

    def _ack(self, conn: SimulatorConnection, command: int, result: int, sysid: int,
             compid: int) -> None:
        try:
            conn.send_ack(command, result, sysid, compid)
        except LinkClosed:
            pass  # the drop is noticed by the next receive

    def _message_interval(self, conn: SimulatorConnection, e: MessageIntervalRequest,
                          sim_t: float) -> int | None:
        """Honour SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION; returns the new interval
        (us, 0 = off) or None when the request changes nothing."""
        cmd = 511
        mid, interval = e.message_id, e.interval_us
        ok = math.isfinite(mid) and mid == int(mid) and math.isfinite(interval)
        if ok and int(mid) == MSG_ID_HIL_STATE_QUATERNION and (interval > 0 or interval in
                                                               (0.0, -1.0)):
            if interval == -1.0:
                new = 0
                what = "off"
            else:
                us = DEFAULT_STATE_INTERVAL_US if interval == 0.0 else interval
                new = max(1, int(round(us)))
                what = f"every {new} us"
            self._ack(conn, cmd, MAV_RESULT_ACCEPTED, e.source_system, e.source_component)
            self.events.emit("interval", f"HIL_STATE_QUATERNION {what} (SET_MESSAGE_INTERVAL "
                                         f"from {e.source_system}/{e.source_component})", sim_t)
            return new
        self._ack(conn, cmd, MAV_RESULT_DENIED, e.source_system, e.source_component)
        self.events.emit("interval", f"denied SET_MESSAGE_INTERVAL(message {mid!r}, interval "
                                     f"{interval!r} us): only HIL_STATE_QUATERNION (115) is "
                                     f"configurable", sim_t)
        return None

    # -- state helpers

    def _truth(self) -> Truth:
        p = self.plant
        m = self.model
        dyn.specific_force(p.t, p.s, m.params, m.inertia, m.inertia_inv, m.torque_map,
                           self._acc, self._f)
        s = p.s.tolist()
        f = self._f.tolist()
        return Truth((s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], s[8], s[9]),
                     (s[10], s[11], s[12]), (f[0], f[1], f[2]))

    def _state(self, t_us: int, tr: Truth) -> StateSample:
        lat, lon, alt = self.sensors.projection.to_geodetic(*tr.position)
        qw, qx, qy, qz = tr.quaternion
        fx, fy, fz = tr.specific_force
        g = self.airframe.gravity
        # NED acceleration a = R f + g e3
        ax = ((1 - 2 * (qy * qy + qz * qz)) * fx + 2 * (qx * qy - qw * qz) * fy
              + 2 * (qx * qz + qw * qy) * fz)
        ay = (2 * (qx * qy + qw * qz) * fx + (1 - 2 * (qx * qx + qz * qz)) * fy
              + 2 * (qy * qz - qw * qx) * fz)
        az = (2 * (qx * qz - qw * qy) * fx + 2 * (qy * qz + qw * qx) * fy
              + (1 - 2 * (qx * qx + qy * qy)) * fz) + g
        v = tr.velocity
        return StateSample(t_us, tr.quaternion, tr.body_rates, lat, lon, alt, v, (ax, ay, az),
                           math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))

    def _log_row(self, log: _CsvLog, row: _Row, per_row: int, tr: Truth, sim_t: float,
                 t_us: int, cmd: RotorCommand, c_a: np.ndarray) -> None:
        """Add one lockstep step to the current row (after `_advance`)."""
        if per_row == 1:  # a row per step: the means of one step, without the accumulators
            phi, theta, psi = dyn.euler_from_quat(self.plant.s[dyn.QUAT:dyn.QUAT + 4])
            p, v, w = tr.position, tr.velocity, tr.body_rates
            wc = self.plant.rotor_command
            # as _flush_row with n = 1 (0 + x: a -0.0 control is logged as 0, as there)
            log.append((sim_t, p[0], p[1], p[2], v[0], v[1], v[2], phi, theta, psi,
                        w[0], w[1], w[2], *(self._c_a @ (wc * wc)).tolist(),
                        *np.sqrt(self.plant.mean_u).tolist(), t_us, int(cmd.armed),
                        *[0.0 + c for c in cmd.controls], cmd.clamped,
                        *rotor_health(self.model.params).tolist()))
            return
        if row.n == 0:
            phi, theta, psi = dyn.euler_from_quat(self.plant.s[dyn.QUAT:dyn.QUAT + 4])
            p, v, w = tr.position, tr.velocity, tr.body_rates
            row.start((sim_t, p[0], p[1], p[2], v[0], v[1], v[2], phi, theta, psi,
                       w[0], w[1], w[2]))
            row.head += (t_us,)
        row.u += self.plant.mean_u  # mean omega^2 over the step
        wc = self.plant.rotor_command  # the command applied (clipped to the rotor limits)
        row.w2 += wc * wc
        row.c += cmd.controls
        row.clamped += cmd.clamped
        row.armed = int(cmd.armed)
        row.n += 1
        if row.n >= per_row:
            self._flush_row(log, row)

    def _flush_row(self, log: _CsvLog, row: _Row) -> None:
        n = row.n
        w = np.sqrt(row.u / n).tolist()  # rms rotor speed over the row
        gamma = (self._c_a @ (row.w2 / n)).tolist()  # mean commanded (f_T, tau)
        h = row.head
        log.append(h[:13] + tuple(gamma) + tuple(w) + (h[13], row.armed)
                   + tuple((row.c / n).tolist()) + (row.clamped,)
                   + tuple(rotor_health(self.model.params).tolist()))
        row.n = 0


def _fmt_controls(cmd: ActuatorCommand | None) -> str:
    if cmd is None:
        return "-"
    return "[" + ", ".join(f"{u:.3g}" for u in cmd.controls[:8]) + "]"


def default_log_dir(root: Path = Path("runs")) -> Path:
    """runs/plant-YYYYmmdd-HHMMSS (a fresh directory per run), absolute (`root` relative to
    the current directory)."""
    return Path(root).absolute() / datetime.now().strftime("plant-%Y%m%d-%H%M%S")
