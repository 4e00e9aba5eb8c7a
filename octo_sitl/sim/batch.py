"""Independent flights flown as one batch in the swarm kernel (sim/swarm_loop.py) with the
vehicle contacts off: a campaign's flights that share the controller's tables, the rates, the
scenario's references, the wind model, the world and the link delay (`batch_key`), each with
its own plant (mass, inertia, motor lag, rotor faults, payload, disturbance), gusts and gyro
noise. Each flight's FlightResult is bitwise what `loop.fly` gives for it (the kernel runs the
same per-vehicle step); `wall_time` is the batch's loop time, shared by its flights.

With `columns` the batch keeps only those log columns (a campaign's metrics need a few of the
64): the kernel logs each 0.5 s chunk into one small reused block and the chosen columns are
copied out, the same floats. A batch of eight 30 s flights then touches about 20 MB of
memory instead of 128 MB; fresh memory is what costs in a newly forked worker (about 6 ms
of system time per MB measured on this machine's VM, docs/swarm.md 'Speed').
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import replace

import numpy as np

from octo_sitl.control import cascade as ctl
from octo_sitl.control import failsafe
from octo_sitl.control import failure_detector as fd
from octo_sitl.errors import ConfigError
from octo_sitl.log import FlightLog
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics import swarm as sw
from octo_sitl.physics.plant import PhysicsModel, initial_state
from octo_sitl.physics.turbulence import air_velocity
from octo_sitl.scenario import Scenario
from octo_sitl.sim import loop
from octo_sitl.sim.loop import COLUMNS as LOG_COLUMNS
from octo_sitl.sim.loop import N_COLUMNS, FlightConfig, FlightResult
from octo_sitl.sim.swarm_loop import _stack, _vehicle_result, run_chunks
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import effectiveness

# One flight: (controller airframe, plant airframe or None, scenario, config), as loop.fly.
Flight = tuple[Airframe, Airframe | None, Scenario, FlightConfig]


def batch_key(flight: Flight) -> Hashable:
    """Flights with equal keys can fly in one batch: what the kernel shares between vehicles
    (the fuzzy tables of the controller airframe, the rates, the reference changes and
    start, the wind model's kind, the world, the delay ring's length, the reallocation)."""
    airframe, _, scenario, config = flight
    cm = ctl.ControllerModel.build(airframe, fuzzy=config.fuzzy, tilt_max=config.tilt_max,
                                   disturbance=scenario.disturbance,
                                   printed_eq26=config.printed_eq26)
    r_axis, r_t0, r_delta, r_base = scenario.change_arrays()
    arrays = (cm.fuzzy_inputs, cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max,
              r_axis, r_t0, r_delta, r_base)
    return (tuple(a.tobytes() for a in arrays), config.ratios(), config.control_rate,
            config.log_rate, config.wind_model, id(config.world), config.extra_delay_steps,
            config.fuzzy, config.reallocation,
            airframe.rotor_speed_min, scenario.duration, scenario.transition_duration,
            config.gyro_noise_density > 0.0)


def fly_batch(flights: Sequence[Flight], chunk_seconds: float = 0.5,
              lanes: bool = True, columns: Sequence[str] | None = None) -> list[FlightResult]:
    """Fly `flights` (equal `batch_key`s, else ConfigError) together; their FlightResults in
    order, each as `loop.fly(airframe, scenario, config, plant_airframe=plant)` gives it.
    `lanes`: as swarm_loop.fly_swarm's (the control laws over lanes of flights). `columns`:
    keep only these log columns (in this order; None: all), the same values."""
    if not flights:
        return []
    keys = {batch_key(f) for f in flights}
    if len(keys) > 1:
        raise ConfigError("flights of one batch must share the controller, rates, "
                          "references, wind model, world and delay")
    n = len(flights)
    airframe0, _, scenario0, config0 = flights[0]
    phys_per_ctrl, per_row, sched_every = config0.ratios()
    keep = None if columns is None else [_column_index(c) for c in columns]
    if config0.wind_model not in loop.WIND_MODELS:
        raise ConfigError(f"wind model must be one of {loop.WIND_MODELS}, "
                          f"got {config0.wind_model!r}")
    dryden = config0.wind_model == "dryden"
    n_rows = int(round(scenario0.duration * config0.log_rate))
    pms, cms, dms, starts = [], [], [], []
    for airframe, plant, scenario, config in flights:
        pm = PhysicsModel.build(plant or airframe,
                                motor_time_constant=config.motor_time_constant,
                                wind_force=config.wind_force, disturbance=scenario.disturbance,
                                rotor_faults=config.rotor_faults, drag=dryden,
                                world=config.world, payload=config.payload)
        start = (scenario.initial["x"], scenario.initial["y"], 0.0)
        if config.world is not None:
            config.world.check_start(start, (plant or airframe).hull_radius)
        pms.append(pm)
        starts.append(initial_state(start, yaw=scenario.initial["psi"]))
        cms.append(ctl.ControllerModel.build(airframe, fuzzy=config.fuzzy,
                                             tilt_max=config.tilt_max,
                                             disturbance=scenario.disturbance,
                                             printed_eq26=config.printed_eq26))
        dms.append(fd.DetectorModel.build(airframe, pm.params[dyn.P_MOTOR_TAU],
                                          config.control_rate, config.schedule_rate))
    configs = [f[3] for f in flights]
    air = (_stack([air_velocity(c.gust_intensity, c.mean_wind, scenario0.duration,
                                1.0 / c.log_rate, c.seed)[: n_rows + 1] for c in configs])
           if dryden else np.zeros((n, 0, 3)))
    sigma = config0.gyro_noise_density * math.sqrt(config0.control_rate)
    rngs = ([np.random.default_rng(c.noise_seed) for c in configs] if sigma > 0.0 else None)
    changes = [f[2].change_arrays() for f in flights]
    cm0 = cms[0]
    pp = _stack([pm.params for pm in pms])
    ds = _stack([dm.state() for dm in dms])
    chunk = max(1, int(round(chunk_seconds * config0.log_rate)))
    log = np.full((n, n_rows if keep is None else min(chunk, n_rows), N_COLUMNS), np.nan)
    events = _stack([np.array([np.nan, np.nan, 0.0, 0.0]) for _ in range(n)])
    rows_done = np.zeros(n, dtype=np.int64)
    hull = np.zeros((n, 3))
    vehicles = [
        _stack(starts), pp, _stack([pm.inertia for pm in pms]),
        _stack([pm.inertia_inv for pm in pms]), _stack([pm.torque_map for pm in pms]),
        _stack([cm.params for cm in cms]), _stack([cm.pinv for cm in cms]),
        cm0.fuzzy_inputs, cm0.fuzzy_outputs, cm0.fuzzy_rules, cm0.fuzzy_input_max,
        np.zeros((n, ctl.N_INTEG)), _stack([cm.initial_gains() for cm in cms]),
        *(_stack([c[i] for c in changes]) for i in range(4)),
        scenario0.transition_duration, log, events, rows_done,
        _stack([np.ascontiguousarray(effectiveness(f[0])) for f in flights]),
        _stack([dm.params for dm in dms]), ds, config0.reallocation,
        _stack([failsafe.failsafe_state() for _ in range(n)]), air,
        np.full((n, config0.extra_delay_steps, 8), airframe0.rotor_speed_min)]
    world = (pms[0].world, hull, np.zeros((n, n), dtype=np.uint8), sw.event_buffer(1),
             np.zeros((1, sw.EV_FIELDS)), np.zeros(1, dtype=np.int64), False, 0.0, False)
    if keep is None:
        wall = run_chunks(n_rows, per_row, phys_per_ctrl, sched_every, config0, chunk_seconds,
                          None, scenario0.duration, rngs, sigma, tuple(vehicles), world, lanes)
    else:
        at = {id(a): i for i, a in enumerate(vehicles)}
        hook = _KeptColumns(vehicles, n_rows, keep, (at[id(log)], at[id(rows_done)],
                                                     at[id(air)]))
        wall = run_chunks(n_rows, per_row, phys_per_ctrl, sched_every, config0, chunk_seconds,
                          None, scenario0.duration, rngs, sigma, tuple(vehicles), world, lanes,
                          hook)
        kept = hook.kept
        none = np.empty((0, N_COLUMNS))
        return [replace(_vehicle_result(none, events[v], pp[v], ds[v], pms[v].world_names,
                                        wall, v, ()),
                        log=FlightLog(tuple(columns or ()), kept[v, : rows_done[v]]))
                for v in range(n)]
    return [_vehicle_result(log[v, : rows_done[v]], events[v], pp[v], ds[v],
                            pms[v].world_names, wall, v, ()) for v in range(n)]


class _KeptColumns:
    """run_chunks' hook that logs each chunk into a block reused per chunk (the kernel's log,
    N x chunk x N_COLUMNS; `where`: the positions in the kernel's arguments of the log,
    rows_done and the wind) and copies the `keep` columns out: rows row .. row + m - 1 fly as
    rows 0 .. m - 1 of the block (the kernel takes the time from the step index, the row only
    to index the log and the wind). `kept` (N, n_rows, len(keep)); rows_done counts the rows
    of the whole flight."""

    def __init__(self, vehicles: list, n_rows: int, keep: list[int],
                 where: tuple[int, int, int]) -> None:
        self.i_log, self.i_done, self.i_air = where
        self.block, self.rows_done = vehicles[self.i_log], vehicles[self.i_done]
        self.air, self.keep = vehicles[self.i_air], keep
        self.kept = np.full((self.block.shape[0], n_rows, len(keep)), np.nan)
        self.chunk_done = np.zeros(self.block.shape[0], dtype=np.int64)

    def start(self, row: int, m: int, vehicles: list) -> int:
        vehicles[self.i_done] = self.chunk_done
        vehicles[self.i_air] = np.ascontiguousarray(self.air[:, row: row + m + 1])
        self.block.fill(np.nan)
        self.chunk_done[:] = 0
        return 0

    def end(self, row: int, m: int) -> None:
        for v, done in enumerate(self.chunk_done):
            if done:
                self.rows_done[v] = row + done
                self.kept[v, row: row + done] = self.block[v, :done][:, self.keep]


def _column_index(name: str) -> int:
    if name not in LOG_COLUMNS:
        raise ConfigError(f"the flight log has no column {name!r}")
    return LOG_COLUMNS.index(name)
