"""`octo-sitl plant --vehicles N`: N vehicles in one world, served by one plant process.

Vehicle i is one PlantRunner (sim/plant_runner.py, with plant_link, plant_events,
plant_readout and plant_session: its sensors, logs and lockstep session code)
listening on the base port + i (PX4's multi-instance simulator ports 4560+i with --instance 0),
with the sensor-noise seed `seed + i` and its own run subfolder `vehicle-<i>/` (log.csv,
log.ulg, events.log as a single plant writes them). The world starts when all N autopilots are
connected and then steps in lockstep: every vehicle's HIL_SENSOR of step n is sampled, then
all are written, the answers are taken as they come (each vehicle's messages touch only its
own state: still deterministic), all vehicles are stepped together, and then the hull
contacts between vehicles (physics/swarm.py) and, with --downwash,
the wake forces for the next step are applied. A vehicle-vehicle crash is a `crash` event of
both vehicles (and of the swarm's events.log); the simulation goes on. A vehicle whose link
drops, or whose --duration is over, leaves the world (its logs are written; it is no obstacle
any more); the session ends when every vehicle has left, a stall ends it with --on-stall exit.
Paced (`--speed`, real time with PX4), the world's thread runs SCHED_FIFO where allowed and
the vehicles' log rows are written in turn (docs/swarm.md: what limited 4 PX4); every
session's step timing goes to a `timing` event and lockstep_timing.json.
"""

from __future__ import annotations

import json
import select
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import TextIO

import numpy as np

from octo_sitl.errors import ConfigError
from octo_sitl.mavlink.simulator_link import LinkClosed, SimulatorConnection
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics import swarm
from octo_sitl.physics.sensors import SensorConfig
from octo_sitl.sim.lockstep_timing import LockstepTiming
from octo_sitl.sim.pacing import Pacer, realtime_thread
from octo_sitl.sim.plant_runner import (
    EXIT_OK,
    EXIT_STALL,
    EventLog,
    PlantConfig,
    PlantRunner,
    _EndSession,
    _Lockstep,
)
from octo_sitl.sim.swarm_config import (  # noqa: F401 (re-exported)
    MAX_VEHICLES,
    SwarmConfig,
    grid_positions,
    parse_vehicle_count,
)
from octo_sitl.vehicle.airframe import Airframe

AIR_DENSITY = 1.225  # kg/m^3, ISA sea level (the downwash model)
LOG_SPREAD_STEPS = 10  # paced: one vehicle's pending log rows written every this many steps
POLL_S = 0.05  # s: a lockstep wait on every link at once before waiting on one alone


class _VehicleEvents(EventLog):
    """A vehicle's events.log; echoed as 'vehicle <i>: ...' to the swarm's stream."""

    def __init__(self, path: Path | None, echo: TextIO | None, index: int) -> None:
        super().__init__(path, echo=None)
        self._vehicle_echo = echo
        self.index = index

    def emit(self, kind: str, text: str, sim_time: float | None = None) -> None:
        super().emit(kind, text, sim_time)
        if self._vehicle_echo is not None:
            sim = f" sim={sim_time:.3f}s" if sim_time is not None else ""
            print(f"vehicle {self.index}{sim} {kind}: {text}", file=self._vehicle_echo,
                  flush=True)


class SwarmPlant:
    """N PlantRunners stepped together in one world; `serve` runs sessions until stopped."""

    def __init__(self, airframe: Airframe, config: PlantConfig, swarm_config: SwarmConfig,
                 events: EventLog | None = None, echo: TextIO | None = sys.stderr) -> None:
        config.validate()
        swarm_config.validate(airframe.hull_radius)
        self.config, self.swarm = config, swarm_config
        self.events = events or EventLog(None, echo=None)
        n = swarm_config.vehicles
        spacing = swarm_config.grid_spacing(airframe.hull_radius)
        self.positions = (list(swarm_config.positions) if swarm_config.positions is not None
                          else grid_positions(n, spacing, config.initial_position))
        seed0 = SensorConfig.from_airframe(airframe).seed if config.seed is None else config.seed
        self.runners: list[PlantRunner] = []
        for i, pos in enumerate(self.positions):
            d = None if config.log_dir is None else config.log_dir / f"vehicle-{i}"
            if d is not None:
                d.mkdir(parents=True, exist_ok=True)
            cfg = replace(config, port=config.port + i if config.port else 0, seed=seed0 + i,
                          initial_position=pos, log_dir=d)
            ev = _VehicleEvents(None if d is None else d / "events.log", echo, i)
            self.runners.append(PlantRunner(airframe, cfg, ev))
        self.spacing = spacing
        self.radius = np.full(n, airframe.hull_radius)
        self.mass = np.full(n, airframe.mass)
        self.crash_speed = np.full(n, airframe.hull_crash_speed)
        self.touching = np.zeros((n, n), np.uint8)
        self._events_buf = swarm.event_buffer(n)
        self._wind0 = [r.model.params[dyn.P_WIND:dyn.P_WIND + 3].copy() for r in self.runners]
        self._stop = threading.Event()
        self.ready = threading.Event()
        self.sessions = 0
        self.crashes = 0  # vehicle-vehicle crashes (pairs) so far
        self.contacts = 0  # slower vehicle-vehicle contacts (pairs) so far
        self._states: list[_Lockstep | None] = []  # the running session's vehicles (None: left)
        self.timing: LockstepTiming | None = None  # the last session's step timing
        self._poller = select.poll()  # the links waited on at once
        self._warm_up()

    def _warm_up(self) -> None:
        """Load (after a source change: compile, tens of seconds on a loaded machine) the
        contact and wake kernels now, before any port opens: compiled at the first step, an
        autopilot's peers would time out waiting for telemetry."""
        pos = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
        two = np.ones(2)
        swarm.vehicle_contacts(0.0, pos.copy(), np.zeros((2, 3)), two, two, two,
                               np.zeros((2, 2), np.uint8), swarm.event_buffer(2))
        swarm.downwash_force(pos, two, two, AIR_DENSITY, True, np.empty((2, 3)))

    # -- lifecycle

    @property
    def ports(self) -> list[int]:
        """The TCP port of each vehicle (after `open`)."""
        return [r.port for r in self.runners]

    def open(self) -> list[int]:
        """Listen on every vehicle's port (ConfigError when one is taken)."""
        try:
            for r in self.runners:
                r.open()
        except ConfigError:
            self.close()
            raise
        start = (f"start grid {self.spacing:g} m" if self.swarm.positions is None else
                 "start poses " + " ".join(f"({p[0]:g}, {p[1]:g}, {p[2]:g})"
                                           for p in self.positions))
        self.events.emit("swarm", f"{len(self.runners)} vehicles on TCP ports "
                                  f"{', '.join(str(p) for p in self.ports)}; {start}; seeds "
                                  f"{self.runners[0].sensors.seed}..{self.runners[-1].sensors.seed}"
                                  f"; downwash {'on' if self.swarm.downwash else 'off'}")
        self.ready.set()
        return self.ports

    def stop(self) -> None:
        """Ask `serve` to return (thread-safe)."""
        self._stop.set()

    def close(self) -> None:
        """Stop listening on every port."""
        for r in self.runners:
            r.close()

    def serve(self, stop: threading.Event | None = None) -> int:
        """Wait for all N autopilots, run the world, again (or exit with `once`)."""
        stop = stop or self._stop
        self.open()
        try:
            while not (stop.is_set() or self._stop.is_set()):
                conns = self._accept_all(stop)
                if conns is None:
                    break
                reasons = self._session(conns, stop)
                if "stall" in reasons:
                    return EXIT_STALL
                if self.config.once or "stopped" in reasons:
                    break
            return EXIT_OK
        finally:
            self.close()

    def _accept_all(self, stop: threading.Event) -> list[SimulatorConnection] | None:
        """A connection on every vehicle's port (None when stopped first)."""
        conns: list[SimulatorConnection | None] = [None] * len(self.runners)
        while any(c is None for c in conns):
            if stop.is_set() or self._stop.is_set():
                for c in conns:
                    if c is not None:
                        c.close()
                return None
            for i, r in enumerate(self.runners):
                if conns[i] is None and r.server is not None:
                    c = r.server.accept(0.02)
                    if c is not None:
                        conns[i] = c
                        k = sum(x is not None for x in conns)
                        self.events.emit("connected", f"vehicle {i}: autopilot connected from "
                                                      f"{c.peer} on port {r.port} ({k} of "
                                                      f"{len(conns)})")
        return [c for c in conns if c is not None]

    # -- the world

    def _session(self, conns: list[SimulatorConnection], stop: threading.Event) -> list[str]:
        """Run the world until every vehicle has left; the vehicles' end reasons."""
        self.sessions += 1
        self.touching[:] = 0
        runners = self.runners
        walls = time.monotonic()
        states: list[_Lockstep | None] = []
        for r, conn in zip(runners, conns, strict=True):
            res, log = r._open_session(conn)
            states.append(r._start_lockstep(conn, stop, res, log))
        self._states = states
        self.events.emit("start", f"session {self.sessions}: all {len(runners)} vehicles "
                                  f"connected; the world steps in lockstep", 0.0)
        reasons: list[str] = [""] * len(runners)
        c, dt = self.config, runners[0].step
        pacer = Pacer(dt, c.speed) if c.speed > 0 else None
        restore = (realtime_thread(self.events) if pacer is not None and len(runners) > 1
                   else None)
        if pacer is not None:
            pacer.start()
        n = 0
        timing = self.timing = LockstepTiming(dt, len(runners))
        clock = time.perf_counter
        try:
            while any(s is not None for s in states):
                timing.start(clock())
                live = [i for i, s in enumerate(states) if s is not None]
                for i in live:  # sample every vehicle, then write all HIL_SENSOR at once
                    states[i].conn.hold()
                    self._guard(i, states, reasons, walls, runners[i]._send_step)
                for i in live:
                    if states[i] is not None:
                        self._guard(i, states, reasons, walls, self._flush, i)
                        timing.sent(i, clock())
                timing.all_sent(clock())
                cmds = self._receive_all(live, states, reasons, walls, timing)
                timing.all_answered(clock())
                if "stall" in reasons or "stopped" in reasons:
                    break
                live = [i for i in live if states[i] is not None]
                if self.swarm.downwash:
                    self._downwash(live)
                codes = {i: runners[i]._advance(cmds[i]) for i in live}
                self._contacts(live, (n + 1) * dt)
                timing.stepped(clock())
                for i in live:
                    st = states[i]
                    if st is not None:
                        self._guard(i, states, reasons, walls, runners[i]._finish_step, cmds[i],
                                    codes[i], st=st)
                if pacer is not None and n % LOG_SPREAD_STEPS == 0:
                    self._flush_log(live, n // LOG_SPREAD_STEPS)
                timing.finished(clock())
                n += 1
                armed = any(cmds[i].armed for i in live)
                if pacer is not None:
                    slow = pacer.pace(n, judge=armed)
                    if slow:
                        self.events.emit("realtime", slow, n * dt)
                timing.paced(clock(), armed)
        finally:
            if pacer is not None:
                self.events.emit("realtime", pacer.summary(), n * dt)
            self._report_timing(timing, n * dt)
            if restore is not None:
                restore()
            end = next((r for r in reasons if r in ("stall", "stopped")), "stopped")
            for i, st in enumerate(states):
                if st is not None:
                    self._leave(i, states, reasons, walls, end)
        self.events.emit("session", f"session {self.sessions} ended: "
                                    + ", ".join(f"vehicle {i} {r}" for i, r in
                                                enumerate(reasons))
                         + f"; vehicle crashes {self.crashes}, contacts {self.contacts}",
                         n * dt)
        return reasons

    def _receive_all(self, live: list[int], states: list, reasons: list[str], walls: float,
                     timing: LockstepTiming) -> dict:
        """Every live vehicle's answer to its HIL_SENSOR of this step, taken in the order
        they come: one poll over every link that has not answered yet, then the readable
        vehicles in vehicle order (each vehicle's messages are its own: the order changes
        no log). While a vehicle boots (no answer yet: its wait is bounded by boot_wait),
        or when no link has anything for POLL_S, the first one left is waited on alone
        (its stall and stop handling)."""
        runners = self.runners
        cmds: dict = {}
        left = [i for i in live if states[i] is not None]
        if not all(states[i].ss.lockstep for i in left):
            for i in left:
                if states[i] is not None:
                    cmds[i] = self._guard(i, states, reasons, walls, runners[i]._receive_step)
                    timing.answered(i, time.perf_counter())
            return cmds
        poller = self._poller
        fds: dict[int, int] = {}  # registered descriptor -> vehicle
        for i in left:
            fd = states[i].conn.fileno()
            if fd >= 0:
                poller.register(fd, select.POLLIN)
                fds[fd] = i
        try:
            while left:
                ready = [i for i in left if states[i].conn.has_events
                         or states[i].conn.fileno() < 0]
                if not ready:
                    got = {fds[fd] for fd, _ in poller.poll(POLL_S * 1e3) if fd in fds}
                    ready = [i for i in left if i in got] or left[:1]
                for i in ready:
                    fd = states[i].conn.fileno()
                    cmds[i] = self._guard(i, states, reasons, walls, runners[i]._receive_step)
                    timing.answered(i, time.perf_counter())
                    left.remove(i)
                    if fds.pop(fd, None) is not None:
                        poller.unregister(fd)
                if "stall" in reasons or "stopped" in reasons:
                    break
        finally:
            for fd in fds:
                poller.unregister(fd)
        return cmds

    def _flush_log(self, live: list[int], k: int) -> None:
        """Write the pending log.csv rows of one vehicle (the k-th of the live ones, in turn).
        Left to their 1000-row chunks, the vehicles (stepped together) format theirs in the
        same step: 140 ms of one 4 ms step with 4 vehicles at 250 rows/s (measured), a lag
        the pacer drops as lost sim time. The rows and files are the same."""
        if not live:
            return
        st = self._states[live[k % len(live)]]
        if st is not None and st.log is not None:
            st.log.flush()

    def _flush(self, st: _Lockstep, i: int) -> None:
        """Write vehicle i's held HIL_SENSOR (a drop ends its session)."""
        try:
            st.conn.flush()
        except LinkClosed as e:
            raise self.runners[i]._dropped(
                str(e), st.sim_t, st.t_us, "sending HIL_SENSOR") from None

    def _report_timing(self, timing: LockstepTiming, sim_t: float) -> None:
        """The session's lockstep timing: one event line, and lockstep_timing.json in the
        log folder."""
        self.events.emit("timing", timing.summary(), sim_t)
        if self.config.log_dir is not None:
            try:
                (self.config.log_dir / "lockstep_timing.json").write_text(
                    json.dumps(timing.as_dict()))
            except OSError as e:
                self.events.emit("warning", f"lockstep_timing.json not written: {e}", sim_t)

    def _guard(self, i: int, states: list, reasons: list[str], walls: float, fn, *args,
               st: _Lockstep | None = None):
        """fn(state, *args) for vehicle i; a vehicle whose session ends leaves the world."""
        try:
            return fn(states[i] if st is None else st, *args)
        except _EndSession as e:
            self._leave(i, states, reasons, walls, e.reason)
            return None

    def _leave(self, i: int, states: list, reasons: list[str], walls: float,
               reason: str) -> None:
        """Vehicle i's session ends: its logs are written and it leaves the world."""
        st, r = states[i], self.runners[i]
        states[i] = None
        st.res.reason = reasons[i] = reason
        try:
            r._end_lockstep(st)
        finally:
            r._close_session(st.conn, st.res, st.log, walls)
            r.sessions.append(st.res)
        self.events.emit("left", f"vehicle {i} left the world ({reason}) at sim "
                                 f"{st.res.sim_time:.3f} s", st.res.sim_time)

    def _downwash(self, live: list[int]) -> None:
        """The wake forces of the vehicles above, as each one's external force this step."""
        m = len(live)
        pos = np.empty((m, 3))
        thrust = np.empty(m)
        for k, i in enumerate(live):
            r = self.runners[i]
            s, p = r.plant.s, r.model.params
            pos[k] = s[dyn.POS:dyn.POS + 3]
            w = s[dyn.ROTOR:dyn.ROTOR + dyn.N_ROTORS]
            thrust[k] = p[dyn.P_CT] * float(np.dot(p[dyn.P_HEALTH:dyn.P_HEALTH + 8], w * w))
        force = np.empty((m, 3))
        swarm.downwash_force(pos, thrust, self.radius[live], AIR_DENSITY, True, force)
        for k, i in enumerate(live):
            p = self.runners[i].model.params
            p[dyn.P_WIND:dyn.P_WIND + 3] = self._wind0[i] + force[k]

    def _contacts(self, live: list[int], t: float) -> None:
        """Hull contacts between the vehicles after the step; events for new ones."""
        if len(live) < 2:
            return
        idx = np.array(live)
        pos = np.array([self.runners[i].plant.s[dyn.POS:dyn.POS + 3] for i in live])
        vel = np.array([self.runners[i].plant.s[dyn.VEL:dyn.VEL + 3] for i in live])
        touching = np.ascontiguousarray(self.touching[np.ix_(idx, idx)])
        k = swarm.vehicle_contacts(t, pos, vel, self.radius[idx], self.mass[idx],
                                   self.crash_speed[idx], touching, self._events_buf)
        self.touching[np.ix_(idx, idx)] = touching
        if k == 0 and not touching.any():
            return
        for j, i in enumerate(live):
            s = self.runners[i].plant.s
            s[dyn.POS:dyn.POS + 3] = pos[j]
            s[dyn.VEL:dyn.VEL + 3] = vel[j]
        for row in self._events_buf[:k]:
            self._report(live[int(row[swarm.EV_I])], live[int(row[swarm.EV_J])],
                         float(row[swarm.EV_SPEED]), int(row[swarm.EV_KIND]),
                         live[int(row[swarm.EV_STRIKER])], t)

    def _report(self, a: int, b: int, speed: float, kind: int, striker: int, t: float) -> None:
        """A new contact of vehicles a and b: events of both and of the swarm."""
        limit = float(min(self.crash_speed[a], self.crash_speed[b]))
        if kind == swarm.HIT_CRASH:
            self.crashes += 1
            self.events.emit("crash", f"vehicles {a} and {b} collided at {speed:.2f} m/s "
                                      f"closing (crash of both above {limit:g} m/s); vehicle "
                                      f"{striker} struck", t)
            for me, other in ((a, b), (b, a)):
                r = self.runners[me]
                ss = self._session_state(me)
                if ss is not None:
                    ss.crashes += 1
                number = ss.crashes if ss is not None else 0
                r.events.emit("crash", f"crash {number}: the hull hit vehicle {other} at "
                                       f"{speed:.2f} m/s closing (crash of both above "
                                       f"{limit:g} m/s; vehicle {striker} struck); the "
                                       f"simulation goes on", t)
        else:
            self.contacts += 1
            self.events.emit("contact", f"vehicles {a} and {b} touched at {speed:.2f} m/s "
                                        f"closing (below the crash speed {limit:g} m/s)", t)
            for me, other in ((a, b), (b, a)):
                self.runners[me].events.emit(
                    "contact", f"the hull touched vehicle {other} at {speed:.2f} m/s closing "
                               f"(below the crash speed {limit:g} m/s): pushed apart, no "
                               f"bounce", t)

    def _session_state(self, i: int):
        """Vehicle i's _SessionState in the running session (None when it has left)."""
        st = self._states[i] if i < len(self._states) else None
        return None if st is None else st.ss
