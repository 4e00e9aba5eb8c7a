"""`octo-sitl autopilot`: the fake PX4's main loop (SPEC §7-§9).

    connect to the plant (TCP, retrying) -> HEARTBEAT + SET_MESSAGE_INTERVAL(115)
    per HIL_SENSOR(t): core.step -> HIL_ACTUATOR_CONTROLS(t) -> endpoints.service(t)

The endpoints object (the GCS/API MAVLink endpoints, `octo_sitl.mavlink.gcs_endpoint.
GcsEndpoints`, or anything with `.sockets()`, `.service(time_usec)`, `.heartbeat_now()`,
`.close()`) is serviced once per step, after the answer, so the plant never waits on the
ground station.

Deterministic mode (`deterministic=True`, for a companion tied to sim time):

    per HIL_SENSOR(t): core.estimate -> endpoints.service(t) (telemetry of t out)
        -> wait for the companion's setpoint stamped >= t - `sync_lag_steps` steps
        -> core.control -> HIL_ACTUATOR_CONTROLS(t)

(more exactly: for the answer to the latest state sample, ATTITUDE + LOCAL_POSITION_NED of
one step, sent on the link the setpoints come from, `endpoints.companion_sample_usec()`; a
companion at its own setpoint rate gets samples less often than every step, and the steps
without one do not wait)

so a setpoint computed from the state at t acts on [t, t + 4 ms], as in `octo-sitl fly`.
Sim time is held at the first step until the companion's first setpoint (its commands are
answered and the heartbeat repeated meanwhile, bounded by `first_sync_timeout`); from then
on every step waits (bounded by `sync_timeout` wall s; after a timeout it stops waiting
until the companion sends again, and the normal sim-time loss handling, COM_OF_LOSS_T, runs
at full speed). A companion that answers every telemetry sample exactly once then produces
identical runs whatever the wall-clock timing. Once the vehicle has left OFFBOARD (the
companion handed over, e.g. to AUTO.LAND, or a failsafe took it) the steps stop waiting
until it is in OFFBOARD again: the autopilot flies on its own then, and a companion that
only watches (as in its landing) is not asked for setpoints it does not send.

SIGINT/SIGTERM (when run in the main thread) stop the loop; sockets are closed and the logs
flushed. Exit codes: 0 stopped or the simulator left while disarmed (on_drop="exit"), 2 never
connected, 3 the simulator link was lost while armed (the vehicle is lost: `exit_reason`
says when and in which mode; a supervisor can tell it from a normal end).

This module is the runner (set-up, the lockstep step, the loop, shutdown): the process wiring
of the autopilot core (autopilot/) with its MAVLink links (mavlink/), hence in sim/. Its parts:
autopilot_config (options, exit codes), autopilot_logs (events.log, estimate.csv),
autopilot_sync (the deterministic mode's waits).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any, Literal, TextIO

from octo_sitl.autopilot.core import AutopilotCore
from octo_sitl.autopilot.flow_fusion import flow_settings
from octo_sitl.autopilot.interface import MissionReached, StatusText
from octo_sitl.autopilot.logger import AutopilotLogger, define_params
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.mavlink.autopilot_link import AutopilotLink, LinkClosed, SimStep
from octo_sitl.sim.autopilot_config import (  # noqa: F401 (STEP_US: re-exported)
    EXIT_LOST_ARMED,
    EXIT_NO_SIMULATOR,
    EXIT_OK,
    STEP_US,
    AutopilotConfig,
    Endpoints,
)
from octo_sitl.sim.autopilot_logs import EstimateLog, EventLog
from octo_sitl.sim.autopilot_sync import CompanionSync

EndpointsFactory = Callable[[AutopilotCore], Endpoints]


class AutopilotRunner:
    """The lockstep loop around an AutopilotCore; `serve()` runs it, tests may `step()`."""

    def __init__(self, config: AutopilotConfig | None = None, *, core: AutopilotCore | None = None,
                 endpoints: Endpoints | EndpointsFactory | None = None,
                 echo: TextIO | None = sys.stderr) -> None:
        self.config = c = config or AutopilotConfig()
        c.validate()
        if c.log_dir is not None:
            c.log_dir.mkdir(parents=True, exist_ok=True)
        self.log = EventLog(c.log_dir / "events.log" if c.log_dir else None,
                            None if c.quiet else echo)
        if core is None:
            af = load_airframe(c.airframe)
            core = AutopilotCore(af, param_file=c.param_file)
        self.core = core
        self._flow_rev = -1  # the parameter revision of the estimator's flow settings
        define_params(core.params)  # SDLOG_MODE, before the endpoints list the parameters
        # PX4's logger: ULog files under log_dir/log/ (served over the log protocol)
        self.ulog = AutopilotLogger(c.log_dir, core.params) if c.log_dir else None
        self.on_event: Callable[[StatusText | MissionReached], None] | None = None
        self.time_usec = 0
        core.event_hook = self._event
        self.endpoints: Endpoints | None
        try:
            self.endpoints = endpoints(core) if callable(endpoints) else endpoints
        except OSError as e:
            from octo_sitl.errors import ConfigError
            raise ConfigError(f"cannot open the MAVLink endpoints: {e} (another autopilot "
                              f"running? choose other ports or --instance)") from None
        if hasattr(self.endpoints, "on_report"):  # input over budget: events.log too
            self.endpoints.on_report = lambda text: self.log(text, self.time_usec * 1e-6)
        logs = getattr(self.endpoints, "logs", None)
        if logs is not None and self.ulog is not None:
            logs.root = self.ulog.log_dir
            logs.current = self.ulog.current
        self.link = AutopilotLink(c.host, c.port)
        self.est_log: EstimateLog | None = None
        if c.log_dir:
            self.est_log = EstimateLog(c.log_dir / "estimate.csv",
                                       round(250.0 / max(c.estimate_log_rate, 1e-3)))
        self._stop = threading.Event()
        self.truth: Any = None  # the latest HIL_STATE_QUATERNION (ground truth)
        self.time_usec = 0
        self.steps = 0
        self.connections = 0
        self.sync = CompanionSync(c, core, self.log, self._stop)  # deterministic mode's waits
        self.exit_reason = ""  # one line: why serve() returned non-zero

    # -- lifecycle

    def stop(self) -> None:
        """Ask the loop to return (thread- and signal-safe)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    @property
    def sync_waits(self) -> int:
        """Deterministic mode: steps that waited for the companion's setpoint."""
        return self.sync.waits

    @property
    def sync_wait_s(self) -> float:
        """Deterministic mode: wall s spent in those waits."""
        return self.sync.wait_s

    @property
    def sync_timeouts(self) -> int:
        """Deterministic mode: waits that ended at `sync_timeout`."""
        return self.sync.timeouts

    def connect(self, timeout: float | None = None) -> bool:
        """Connect to the plant (retrying) and send PX4's opening messages."""
        c = self.config
        self.log(f"connecting to the simulator at TCP {c.host}:{c.port}")
        if not self.link.connect(timeout, should_stop=self._stop.is_set):
            return False
        self.link.handshake()
        self.connections += 1
        self.log(f"connected to the simulator (connection {self.connections}); gain set "
                 f"{self.core.gain_set}")
        return True

    def close(self) -> None:
        """Close the link and the endpoints, flush the logs."""
        self.link.close()
        if self.endpoints is not None:
            try:
                self.endpoints.close()
            except Exception as e:  # noqa: BLE001 - shutting down anyway
                self.log(f"closing the endpoints failed: {e}")
            self.endpoints = None
        if self.est_log is not None:
            self.est_log.close()
            self.est_log = None
        if self.config.deterministic and self.steps:
            self.log(f"deterministic mode: {self.sync_waits} of {self.steps} steps waited for "
                     f"the companion's setpoint (lag allowed {self.config.sync_lag_steps} "
                     f"steps), {self.sync_wait_s:.2f} s wall in all; {self.sync_timeouts} "
                     f"timeouts")
        if self.ulog is not None:
            self.ulog.close()
            if self.ulog.write_seconds:
                self.log(f"wrote {len(self.ulog.write_seconds)} ULog file(s) in "
                         f"{sum(self.ulog.write_seconds):.3f} s")
        self.log("autopilot stopped")
        self.log.close()

    # -- one step

    def _hand_flow(self, s: SimStep) -> None:
        """The step's optical flow and downward range to the estimator (flow_fusion.py), with
        the EKF2_OF_* / EKF2_RNG_* settings when they changed and the land detector's state
        (EKF2's in_air: the flow's quality minimum)."""
        core = self.core
        est = core.estimator
        rev = core.params.revision
        if rev != self._flow_rev:
            est.flow.settings = flow_settings(core.params.get)
            self._flow_rev = rev
        est.flow.in_air = not core.commander.landed
        if s.flow is not None or s.range_down is not None:
            est.queue_flow(s.flow, s.range_down)

    def step(self, timeout: float = 10.0) -> SimStep | None:
        """Wait for one HIL_SENSOR, run the core, answer, service the endpoints. None when
        nothing arrived within `timeout` wall s. LinkClosed when the plant left."""
        s = self.link.next_step(timeout)
        if s is None:
            return None
        core = self.core
        t = s.sensor.time_usec
        self.time_usec = t
        ep = self.endpoints
        self._hand_flow(s)
        if ep is not None and self.config.deterministic:
            # Telemetry of t out, the companion's answer to it in, then the motors: the
            # setpoint computed from the state at t acts on [t, t + 4 ms], as in `fly`.
            fresh = core.estimate(s.sensor, s.gps, s.vision)
            ep.service(t)
            self.sync.sync(t, self.steps, ep)
            controls = core.control() if fresh else core.step(s.sensor, s.gps, s.vision)
            self.link.send_controls(t, controls, core.armed)
        else:
            controls = core.step(s.sensor, s.gps, s.vision)
            self.link.send_controls(t, controls, core.armed)
            if ep is not None:
                ep.service(t)
            else:
                core.drain_events()  # nobody else reads them (they were logged)
        self.steps += 1
        if s.truth is not None:
            self.truth = s.truth
        if self.est_log is not None:
            self.est_log.add(core, s.truth)
        if self.ulog is not None:
            self.ulog.update(core, s)
        return s

    def _event(self, e: StatusText | MissionReached) -> None:
        """Every core event goes to the log (and `on_event`); endpoints still get them."""
        if self.on_event is not None:
            self.on_event(e)
        sim = self.time_usec * 1e-6
        if isinstance(e, StatusText):
            self.log(f"[{e.severity}] {e.text}", sim)
            if self.ulog is not None:
                self.ulog.message(self.time_usec, e.severity, e.text)
        else:
            self.log(f"mission item {e.seq} reached", sim)

    # -- the loop

    def serve(self) -> int:
        """Connect and run until stopped (or the plant leaves, with on_drop="exit")."""
        c = self.config
        try:
            while not self._stop.is_set():
                if not self.connect(c.connect_timeout):
                    if self._stop.is_set():
                        return EXIT_OK
                    self.log(f"no simulator at TCP {c.host}:{c.port} within "
                             f"{c.connect_timeout} s")
                    return EXIT_NO_SIMULATOR
                waited = 0.0
                while not self._stop.is_set():
                    try:
                        s = self.step(timeout=0.5)
                    except LinkClosed as e:
                        self.log(f"simulator link lost: {e} (after {self.steps} steps, sim t = "
                                 f"{self.time_usec * 1e-6:.3f} s)", self.time_usec * 1e-6)
                        if self.core.armed:
                            st = self.core.status()
                            self.exit_reason = (
                                f"simulator link lost while armed ({st.mode.name}, "
                                f"{-st.position[2]:.1f} m above home, sim t = "
                                f"{self.time_usec * 1e-6:.3f} s): {e}")
                        break
                    if s is None:
                        waited += 0.5
                        if waited >= c.stall_timeout and math.isfinite(c.stall_timeout):
                            self.log(f"no HIL_SENSOR for {waited:.0f} s (wall); still waiting",
                                     self.time_usec * 1e-6)
                            waited = -math.inf
                        if self.endpoints is not None:
                            self.endpoints.service(self.time_usec)
                    else:
                        waited = 0.0
                else:
                    return EXIT_OK
                self.link.close()
                if c.on_drop == "exit":
                    if self.exit_reason:
                        self.log(f"exiting: {self.exit_reason}")
                        return EXIT_LOST_ARMED
                    return EXIT_OK
                self.exit_reason = ""
                self.core.reset_vehicle()
                self.sync.new_connection()
                self.log("vehicle state reset; reconnecting")
            return EXIT_OK
        finally:
            self.close()


def run_autopilot(config: AutopilotConfig | None = None, *,
                  endpoints: Endpoints | EndpointsFactory | Literal["default"] | None = "default",
                  core: AutopilotCore | None = None, reason: list[str] | None = None,
                  on_ready: Callable[[], None] | None = None) -> int:
    """Run the fake autopilot until SIGINT/SIGTERM (or the plant leaves). `endpoints`:
    "default" creates `GcsEndpoints` (when `config.endpoints` and the module exists), None
    runs without, or pass an object / factory(core). A non-zero exit's one-line reason is
    appended to `reason`. `on_ready` is called once the autopilot is built, before it
    connects (the CLI moves the process to its loop CPU there)."""
    c = config or AutopilotConfig()
    if endpoints == "default":
        endpoints = _default_endpoints(c) if c.endpoints else None
    runner = AutopilotRunner(c, core=core, endpoints=endpoints)
    if on_ready is not None:
        on_ready()
    if threading.current_thread() is threading.main_thread():
        def _on_signal(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001
            runner.log(f"signal {signal.Signals(signum).name}: stopping")
            runner.stop()
        old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            code = runner.serve()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    else:
        code = runner.serve()
    if code and reason is not None and runner.exit_reason:
        reason.append(runner.exit_reason)
    return code


def _default_endpoints(c: AutopilotConfig) -> EndpointsFactory:
    """A factory for the GCS/API endpoints."""
    from octo_sitl.mavlink.gcs_endpoint import GcsEndpoints

    def make(core: AutopilotCore) -> Endpoints:
        return GcsEndpoints(core, gcs_port=c.gcs_port, api_port=c.api_port, host=c.gcs_host,
                            gcs_local_port=c.gcs_local_port, api_local_port=c.api_local_port,
                            signing_key=c.signing_key, system_id=c.system_id)
    return make
