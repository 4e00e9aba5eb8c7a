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

This module is the runner (set-up, listening, sessions, the lockstep loop); its parts:
plant_config (options), event_log, plant_session (clock, session state), plant_link (the
autopilot's messages), plant_events (session events), plant_readout (truth, state, log rows).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from octo_sitl.actuators import ActuatorMap, Actuators, RotorCommand
from octo_sitl.errors import ConfigError
from octo_sitl.mavlink.simulator_link import (
    ESTIMATOR_TYPES,
    LinkClosed,
    SimulatorConnection,
    SimulatorServer,
)
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.environment import earth_field
from octo_sitl.physics.mocap import MocapSensor
from octo_sitl.physics.optical_flow import OpticalFlowSensor
from octo_sitl.physics.plant import PhysicsModel, Plant, initial_state
from octo_sitl.physics.rangefinder import RangeFinders
from octo_sitl.physics.sensors import SensorConfig, SensorSuite
from octo_sitl.physics.turbulence import AirStream
from octo_sitl.sim.event_log import EventLog
from octo_sitl.sim.pacing import Pacer
from octo_sitl.sim.plant_config import (  # noqa: F401 (re-exported)
    EXIT_OK,
    EXIT_STALL,
    PlantConfig,
    default_log_dir,
)
from octo_sitl.sim.plant_events import PlantEventsMixin
from octo_sitl.sim.plant_link import PlantLinkMixin
from octo_sitl.sim.plant_log import (  # noqa: F401 (EXTRA_LOG_COLUMNS, ROW_FORMAT: re-exported)
    EXTRA_LOG_COLUMNS,
    PLANT_LOG_COLUMNS,
    ROW_FORMAT,
)
from octo_sitl.sim.plant_log import CsvLog as _CsvLog
from octo_sitl.sim.plant_log import LogRow as _Row
from octo_sitl.sim.plant_readout import PlantReadoutMixin
from octo_sitl.sim.plant_session import (  # noqa: F401 (classify_clock: re-exported)
    SessionResult,
    _EndSession,
    _Lockstep,
    _SessionState,
    classify_clock,
    sample_time_us,
)
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import effectiveness


class PlantRunner(PlantLinkMixin, PlantEventsMixin, PlantReadoutMixin):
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

    def _advance(self, cmd: RotorCommand) -> int:
        """One lockstep step of physics (`_n_sub` RK4 substeps of Plant.step)."""
        if self._air is not None:
            self.model.params[dyn.P_AIR : dyn.P_AIR + 3] = self._air.next()
        return self.plant.step(cmd.rotor_speed, self.step)
