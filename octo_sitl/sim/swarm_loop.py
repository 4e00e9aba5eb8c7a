"""The in-process swarm: N vehicles with the paper's controller in one compiled kernel.

`swarm_rows` runs `sim/loop.py`'s per-vehicle control step (`vehicle_step`, the body of
`fly_rows`) for each vehicle inside each control step, on per-vehicle rows of stacked arrays,
and one batched physics step of all flying vehicles (physics/dynamics_batch.py: RK4 across
vehicles, bitwise `physics_steps` per vehicle), so one vehicle logs bitwise what `fly` logs;
after each step the hull contacts (physics/swarm.py) act on every pair still flying. A
crashed vehicle stops: its log ends at the crash row, the others fly on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

import numba as nb
import numpy as np

from octo_sitl.control import cascade as ctl
from octo_sitl.control import failsafe
from octo_sitl.control import failure_detector as fd
from octo_sitl.control import fuzzy_batch as fzb
from octo_sitl.errors import ConfigError
from octo_sitl.log import FlightLog
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics import dynamics_batch as db
from octo_sitl.physics import swarm as sw
from octo_sitl.physics.payload import applied_time
from octo_sitl.physics.plant import PhysicsModel, initial_state
from octo_sitl.physics.turbulence import air_velocity
from octo_sitl.scenario import Scenario
from octo_sitl.sim import loop
from octo_sitl.sim import swarm_step as ss
from octo_sitl.sim.formation import Formation, SlotReference, slot_reference
from octo_sitl.sim.loop import (
    COLUMNS,
    E_CRASH,
    E_FLIP,
    E_SAT_STEPS,
    E_STEPS,
    N_COLUMNS,
    FlightConfig,
    FlightResult,
    crash_reason,
    last_hit_name,
)
from octo_sitl.sim.references import N_REF
from octo_sitl.sim.swarm_hulls import (
    MAX_EVENTS,
    _can_meet,
    _contacts,
    _downwash,
)
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import effectiveness


@nb.njit(cache=True, nogil=True)
def swarm_rows(step0, row0, n_rows, per_row, phys_per_ctrl, sched_every, dt_c,
               s, pp, inertia, inertia_inv, torque_map,
               cp, pinv, fz_in, fz_out, rules, in_max, integ, gains,
               r_axis, r_t0, r_delta, r_base, r_duration, log, events, rows_done,
               c_a, dp, ds, realloc, fs, air, w_delay, gyro_noise, world, hull, touching,
               ev_buf, ev_log, n_ev, downwash, wind_down, contacts, bound, lanes):
    """Fly log rows row0 .. row0 + n_rows - 1 of every vehicle (the first index of each
    stacked array) still flying; `rows_done[v]` counts vehicle v's rows (it stops growing at
    its crash). Arguments as loop.fly_rows, per vehicle: s (N, N_STATE), pp (N, N_PARAMS),
    inertia, inertia_inv (N, 3, 3), torque_map (N, 3, 8), cp, pinv, integ, gains, the
    reference arrays (N, n_changes) and (N, 4), log (N, rows, N_COLUMNS), events (N, 4), c_a,
    dp, ds, fs, air (N, rows, 3), w_delay (N, n, 8), gyro_noise (N, m, 3). `contacts`: vehicle
    contacts after every physics step (False: independent vehicles, a campaign's batch);
    `bound` (N + 1, 3) keeps the positions of the last full pair test and, in its last row,
    the smallest gap between hulls then (`_can_meet`). `hull` (N, 3) radius m,
    mass kg, crash speed m/s; `touching` (N, N) uint8 their state; `ev_buf` a
    physics/swarm.py event buffer; `ev_log` (K, EV_FIELDS) and `n_ev` (1,) the contacts so far
    (a crash stops both vehicles at its time). `downwash`: the wake model on (physics/swarm.py)
    adds to the constant down force `wind_down` (N). `lanes`: the control steps (with
    and without scheduling) run over lanes of vehicles (sim/swarm_step.py, bitwise the same;
    False: every step per vehicle). Returns the number of vehicles still flying."""
    nv = s.shape[0]
    meas = np.zeros(12)
    ref = np.zeros(N_REF)
    att_sp = np.zeros(ctl.N_ATT_SP)
    gamma = np.zeros(4)
    w_cmd = np.zeros((nv, 8))
    w_apply = np.zeros((nv, 8))
    aux = np.zeros(4)
    idx = np.zeros(nv, dtype=np.int64)
    codes = np.zeros(nv, dtype=np.int64)
    blocks = np.zeros(((nv + db.LANES - 1) // db.LANES, db.BLOCK))
    u_sum = np.zeros((nv, 8))
    g_sum = np.zeros((nv, 4))
    n_sat_max = np.zeros(nv)
    done = np.zeros(nv, dtype=np.int64)
    flying = np.zeros(nv, dtype=np.bool_)
    active = np.zeros(nv, dtype=np.bool_)
    detected = np.zeros(nv)
    dt_p = dt_c / phys_per_ctrl
    fuzzy = (fz_in, fz_out, rules, in_max)
    ev_work = np.zeros(sw.EV_FIELDS)
    thrust = np.zeros(nv)
    force = np.zeros((nv, 3))
    use = np.zeros(nv, dtype=np.bool_)
    n_sat_v = np.zeros(nv)
    lane_blocks = np.zeros(((nv + ss.LANES - 1) // ss.LANES, ss.BLOCK))
    packed = False  # the lanes hold the integ, gains and detector of the vehicles in `use`
    ds_save = np.zeros(fd.N_DSTATE)
    fz_work = np.zeros(fzb.N_WORK)
    for v in range(nv):
        flying[v] = math.isnan(events[v, E_CRASH])
        for m in range(8):
            if ds[v, fd.S_NAMED + m] == ds[v, fd.S_LAST_T]:
                detected[v] = m + 1.0
    for i in range(n_rows):
        row = row0 + i
        for v in range(nv):
            if air.shape[1] > row:
                for a in range(3):
                    pp[v, dyn.P_AIR + a] = air[v, row, a]
            u_sum[v, :] = 0.0
            g_sum[v, :] = 0.0
            n_sat_max[v] = 0.0
            done[v] = per_row
        for j in range(per_row):
            k = step0 + i * per_row + j
            t = k * dt_c
            sched = k % sched_every == 0
            if lanes:
                if not packed:
                    ss.uses_lanes(flying, cp, use)
                    ss.pack_state(use, integ, gains, cp, pinv, w_apply, ds, c_a, dp, lane_blocks)
                    packed = True
                for v in range(nv):
                    if use[v] and not flying[v]:  # crashed: its state as it was then
                        ss.unpack_vehicle(v, integ, gains, ds, lane_blocks)
                        use[v] = False
                if sched:
                    ss.sched_vector_step(k, j == 0, row, dt_c, i * per_row + j, use, s, pp, cp,
                                         fuzzy, (r_axis, r_t0, r_delta, r_base, r_duration),
                                         log, events, (c_a, inertia, dp, ds), realloc, fs,
                                         gyro_noise, w_delay, w_cmd, w_apply, g_sum, n_sat_v,
                                         detected, integ, gains, meas, ref, ds_save, fz_work,
                                         lane_blocks)
                else:
                    ss.vector_step(k, dt_c, i * per_row + j, use, s, cp, r_axis, r_t0, r_delta,
                                   r_base, r_duration, events, c_a, inertia, dp, ds, realloc,
                                   fs, gyro_noise, w_delay, w_cmd, w_apply, g_sum, n_sat_v,
                                   meas, ref, lane_blocks)
                for v in range(nv):
                    if use[v] and n_sat_v[v] > n_sat_max[v]:
                        n_sat_max[v] = n_sat_v[v]
            for v in range(nv):
                if not flying[v] or (lanes and use[v]):
                    continue
                detected[v], n_sat = loop.vehicle_step(
                    k, row, j == 0, dt_c, sched, s[v], pp[v], cp[v], pinv[v], fuzzy,
                    integ[v], gains[v], (r_axis[v], r_t0[v], r_delta[v], r_base[v], r_duration),
                    log[v], events[v], (c_a[v], inertia[v], dp[v], ds[v]), realloc, fs[v],
                    gyro_noise[v], i * per_row + j, detected[v], w_delay[v], meas, ref, att_sp,
                    gamma, aux, w_cmd[v], w_apply[v], g_sum[v])
                if n_sat > n_sat_max[v]:
                    n_sat_max[v] = n_sat
            for v in range(nv):
                active[v] = flying[v]
            if downwash:
                _downwash(s, pp, w_apply, flying, hull, wind_down, thrust, force)
            for q in range(phys_per_ctrl):
                tq = t + q * dt_p
                m = 0
                for v in range(nv):
                    if flying[v]:
                        idx[m] = v
                        m += 1
                db.physics_batch(tq, idx, m, s, w_apply, dt_p, pp, inertia, inertia_inv,
                                 torque_map, u_sum, world, codes, blocks)
                for c in range(m):
                    v = idx[c]
                    if codes[c] == dyn.STEP_CRASH:
                        events[v, E_CRASH] = t + dt_c
                        flying[v] = False
                        done[v] = j + 1
                        loop.finish_row(row, j + 1, phys_per_ctrl, log[v], g_sum[v], u_sum[v],
                                        n_sat_max[v])
                        rows_done[v] = i + 1 + row0
                if not contacts or not _can_meet(s, flying, hull, bound):
                    continue
                new = _contacts(tq + dt_p, s, flying, hull, touching, ev_work, ev_buf, ev_log,
                                n_ev)
                for e in range(new):
                    if ev_buf[e, sw.EV_KIND] != sw.HIT_CRASH:
                        continue
                    for v in (int(ev_buf[e, sw.EV_I]), int(ev_buf[e, sw.EV_J])):
                        if flying[v]:
                            events[v, E_CRASH] = tq + dt_p
                            flying[v] = False
                            done[v] = j + 1
                            loop.finish_row(row, j + 1, phys_per_ctrl, log[v], g_sum[v],
                                            u_sum[v], n_sat_max[v])
                            rows_done[v] = row + 1
            for v in range(nv):
                if not active[v]:
                    continue
                qx, qy = s[v, dyn.QUAT + 1], s[v, dyn.QUAT + 2]
                if math.isnan(events[v, E_FLIP]) and 1.0 - 2.0 * (qx * qx + qy * qy) < 0.0:
                    events[v, E_FLIP] = t + dt_c
        n_flying = 0
        for v in range(nv):
            if flying[v]:
                loop.finish_row(row, per_row, phys_per_ctrl, log[v], g_sum[v], u_sum[v],
                                n_sat_max[v])
                rows_done[v] = row + 1
                n_flying += 1
        if n_flying == 0:
            break
    if packed:
        ss.unpack_state(use, integ, gains, ds, lane_blocks)
    n_flying = 0
    for v in range(nv):
        if flying[v]:
            n_flying += 1
    return n_flying


@dataclass(frozen=True)
class VehicleContact:
    """Hulls of vehicles i < j met at `t` s closing at `speed` m/s; `striker` moved faster
    toward the other; `crash`: faster than the lower crash speed (a crash of both)."""

    t: float
    i: int
    j: int
    speed: float
    crash: bool
    striker: int


@dataclass(frozen=True)
class SwarmResult:
    """What a swarm flight produced: one FlightResult per vehicle (its own log, truth state as
    the controller feeds it back) and the vehicle-vehicle collisions."""

    vehicles: tuple[FlightResult, ...]
    slot_references: tuple[SlotReference, ...]
    contacts: tuple[VehicleContact, ...]  # vehicle-vehicle contacts started, in time order
    n_contacts: int  # all of them (contacts keeps the first MAX_EVENTS)
    wall_time: float  # s
    control_steps: int  # per vehicle flown to the end (the longest)
    cpu_time: float = math.nan  # s of this process's CPU over the flight loop (benchmarks)

    @property
    def collisions(self) -> tuple[VehicleContact, ...]:
        """The contacts that were crashes (of both vehicles)."""
        return tuple(c for c in self.contacts if c.crash)


def _stack(arrays: list[np.ndarray]) -> np.ndarray:
    return np.ascontiguousarray(np.stack(arrays))


def _padded_references(refs: list[SlotReference]) -> tuple[np.ndarray, ...]:
    """(N, m) axis, t0, delta and (N, 4) base; shorter change lists padded with changes of 0
    (x += 0 at t 0: the same reference)."""
    m = max(len(r.axis) for r in refs)

    def pad(a: np.ndarray, dtype) -> np.ndarray:
        return np.concatenate([a, np.zeros(m - len(a), dtype=dtype)])

    return (_stack([pad(r.axis, np.int64) for r in refs]),
            _stack([pad(r.t0, np.float64) for r in refs]),
            _stack([pad(r.delta, np.float64) for r in refs]),
            _stack([r.base for r in refs]))


def fly_swarm(
    airframe: Airframe,
    scenario: Scenario,
    formation: Formation,
    config: FlightConfig | None = None,
    progress: Callable[[float, float], None] | None = None,
    chunk_seconds: float = 0.5,
    downwash: bool = False,
    lanes: bool = True,
) -> SwarmResult:
    """Fly `formation` (one vehicle per slot) along `scenario`'s reference in process, all
    vehicles in one compiled kernel. Vehicle i draws its gusts from seed `config.seed + i`
    and its gyro noise from `config.noise_seed + i`; it starts on the ground under its slot's
    first reference. `downwash`: the wake of vehicles above pushes down (physics/swarm.py, a
    model no anchor validates). One vehicle gives bitwise `loop.fly`'s log. `lanes`: the
    control steps run over lanes of vehicles (sim/swarm_step.py; False: per vehicle, the same
    bits)."""
    config = config or FlightConfig()
    phys_per_ctrl, per_row, sched_every = config.ratios()
    if config.wind_model not in loop.WIND_MODELS:
        raise ConfigError(f"wind model must be one of {loop.WIND_MODELS}, "
                          f"got {config.wind_model!r}")
    n = formation.n
    if n < 1:
        raise ConfigError("a swarm needs at least one vehicle")
    dryden = config.wind_model == "dryden"
    refs = [slot_reference(scenario, slot) for slot in formation.slots]
    starts = [(float(r.base[0]), float(r.base[1]), 0.0) for r in refs]
    if config.world is not None:
        for p in starts:
            config.world.check_start(p, airframe.hull_radius)
    pm = PhysicsModel.build(airframe, motor_time_constant=config.motor_time_constant,
                            wind_force=config.wind_force, disturbance=scenario.disturbance,
                            rotor_faults=config.rotor_faults, drag=dryden, world=config.world)
    cm = ctl.ControllerModel.build(airframe, fuzzy=config.fuzzy, tilt_max=config.tilt_max,
                                   disturbance=scenario.disturbance,
                                   printed_eq26=config.printed_eq26)
    dm = fd.DetectorModel.build(airframe, pm.params[dyn.P_MOTOR_TAU], config.control_rate,
                                config.schedule_rate)
    n_rows = int(round(scenario.duration * config.log_rate))
    configs = [replace(config, seed=config.seed + i, noise_seed=config.noise_seed + i)
               for i in range(n)]
    air = (_stack([air_velocity(c.gust_intensity, c.mean_wind, scenario.duration,
                                1.0 / c.log_rate, c.seed)[: n_rows + 1] for c in configs])
           if dryden else np.zeros((n, 0, 3)))
    s = _stack([initial_state(p, yaw=scenario.initial["psi"]) for p in starts])
    pp = _stack([pm.params.copy() for _ in range(n)])
    cp = _stack([cm.params.copy() for _ in range(n)])
    pinv = _stack([cm.pinv.copy() for _ in range(n)])
    integ = np.zeros((n, ctl.N_INTEG))
    gains = _stack([cm.initial_gains() for _ in range(n)])
    c_a = _stack([np.ascontiguousarray(effectiveness(airframe)) for _ in range(n)])
    ds = _stack([dm.state() for _ in range(n)])
    fs = _stack([failsafe.failsafe_state() for _ in range(n)])
    r_axis, r_t0, r_delta, r_base = _padded_references(refs)
    log = np.full((n, n_rows, N_COLUMNS), np.nan)
    events = _stack([np.array([np.nan, np.nan, 0.0, 0.0]) for _ in range(n)])
    rows_done = np.zeros(n, dtype=np.int64)
    w_delay = np.full((n, config.extra_delay_steps, 8), airframe.rotor_speed_min)
    sigma = config.gyro_noise_density * math.sqrt(config.control_rate)
    rngs = ([np.random.default_rng(c.noise_seed) for c in configs] if sigma > 0.0 else None)
    hull = _stack([np.array([airframe.hull_radius, airframe.mass, airframe.hull_crash_speed])
                   for _ in range(n)])
    touching = np.zeros((n, n), dtype=np.uint8)
    ev_buf = sw.event_buffer(n)
    ev_log = np.zeros((MAX_EVENTS, sw.EV_FIELDS))
    n_ev = np.zeros(1, dtype=np.int64)
    wind_down = float(pm.params[dyn.P_WIND + 2])
    cpu0 = time.process_time()
    wall = run_chunks(
        n_rows, per_row, phys_per_ctrl, sched_every, config, chunk_seconds, progress,
        scenario.duration, rngs, sigma,
        (s, pp, _stack([pm.inertia.copy() for _ in range(n)]),
         _stack([pm.inertia_inv.copy() for _ in range(n)]),
         _stack([pm.torque_map.copy() for _ in range(n)]),
         cp, pinv, cm.fuzzy_inputs, cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max,
         integ, gains, r_axis, r_t0, r_delta, r_base, scenario.transition_duration,
         log, events, rows_done, c_a, _stack([dm.params for _ in range(n)]), ds,
         config.reallocation, fs, air, w_delay),
        (pm.world, hull, touching, ev_buf, ev_log, n_ev, downwash, wind_down, True), lanes)
    cpu = time.process_time() - cpu0
    contacts = tuple(VehicleContact(float(e[sw.EV_T]), int(e[sw.EV_I]), int(e[sw.EV_J]),
                                    float(e[sw.EV_SPEED]), int(e[sw.EV_KIND]) == sw.HIT_CRASH,
                                    int(e[sw.EV_STRIKER]))
                     for e in ev_log[: min(int(n_ev[0]), MAX_EVENTS)])
    results = tuple(_vehicle_result(log[v, : rows_done[v]], events[v], pp[v], ds[v],
                                    pm.world_names, wall, v, contacts) for v in range(n))
    return SwarmResult(results, tuple(refs), contacts, int(n_ev[0]), wall,
                       max(r.control_steps for r in results), cpu)


class ChunkHook(Protocol):
    """What a caller of run_chunks does around each chunk (sim/batch.py's kept columns)."""

    def start(self, row: int, m: int, vehicles: list) -> int:
        """Before rows row .. row + m - 1 fly: may replace entries of `vehicles` (swarm_rows'
        s .. w_delay); returns the log row the chunk's first row is written to."""
        ...

    def end(self, row: int, m: int) -> None:
        """After the chunk has flown."""
        ...


def run_chunks(n_rows: int, per_row: int, phys_per_ctrl: int, sched_every: int,
               config: FlightConfig, chunk_seconds: float,
               progress: Callable[[float, float], None] | None, duration: float,
               rngs: list | None, sigma: float, vehicles: tuple, world: tuple,
               lanes: bool = True, hook: ChunkHook | None = None) -> float:
    """Drive `swarm_rows` over the flight in chunks of `chunk_seconds` (gyro noise drawn per
    chunk from each vehicle's generator in `rngs`); `vehicles`: its arguments s .. w_delay,
    `world`: world .. contacts; `lanes` as swarm_rows'; `hook` around each chunk (without
    one each chunk is logged at its own rows). Returns the wall time of the loop, s."""
    args = list(vehicles)
    n = args[0].shape[0]
    dt_c = 1.0 / config.control_rate
    bound = np.zeros((n + 1, 3))
    bound[n, 0] = -math.inf  # the first physics step runs the full pair test
    chunk = max(1, int(round(chunk_seconds * config.log_rate)))
    start = time.perf_counter()
    row = 0
    while row < n_rows:
        m = min(chunk, n_rows - row)
        noise = (np.zeros((n, 0, 3)) if rngs is None
                 else _stack([g.normal(0.0, sigma, (m * per_row, 3)) for g in rngs]))
        log_row = row if hook is None else hook.start(row, m, args)
        flying = swarm_rows(row * per_row, log_row, m, per_row, phys_per_ctrl, sched_every,
                            dt_c, *args, noise, *world, bound, lanes)
        if hook is not None:
            hook.end(row, m)
        row += m
        if progress is not None:
            progress(row / config.log_rate, duration)
        if flying == 0:
            break
    return time.perf_counter() - start


def _vehicle_result(log: np.ndarray, events: np.ndarray, pp: np.ndarray, ds: np.ndarray,
                    world_names: tuple[str, ...], wall: float, v: int,
                    contacts: tuple[VehicleContact, ...]) -> FlightResult:
    """Vehicle v's FlightResult, as loop.fly builds it; a crash into another vehicle names
    it."""
    crash_t = None if math.isnan(events[E_CRASH]) else float(events[E_CRASH])
    flip_t = None if math.isnan(events[E_FLIP]) else float(events[E_FLIP])
    n_contacts = int(pp[dyn.P_CONTACTS])
    last_hit = last_hit_name(pp, world_names)
    hit = [c for c in contacts if c.crash and v in (c.i, c.j) and c.t == crash_t]
    if hit:
        c = hit[0]
        reason = (f"collided with vehicle {c.j if v == c.i else c.i} at {c.speed:.2f} m/s "
                  f"(crash above the lower hull crash speed)")
    else:
        reason = crash_reason(pp, last_hit, crash_t, flip_t)
    steps = int(events[E_STEPS])
    return FlightResult(
        log=FlightLog(COLUMNS, log),
        flip_time=flip_t, crash_time=crash_t, crash_reason=reason,
        saturated_fraction=events[E_SAT_STEPS] / steps if steps else 0.0,
        control_steps=steps, wall_time=wall, detections=tuple(fd.named_rotors(ds)),
        contacts=n_contacts,
        first_contact_time=float(pp[dyn.P_FIRST_CONTACT_T]) if n_contacts else None,
        max_contact_speed=float(pp[dyn.P_MAX_HIT_SPEED]), last_contact=last_hit,
        payload_time=applied_time(pp),
    )
