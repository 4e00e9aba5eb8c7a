"""The control step over lanes of vehicles (sim/swarm_step.py, control/cascade_batch.py,
control/failure_detector_batch.py): on the control steps without gain scheduling the swarm
kernel runs the PIV laws, the allocation and the failure detector's observer of 8 vehicles
per SIMD lane block. Each vehicle's log stays bitwise what it logs flown alone (`loop.fly`)
and what the per-vehicle path (lanes=False) logs. Flown at 2 kHz control (log and schedule
at 1 kHz: every second step runs over the lanes) for 2 s: cheap, and at 250 Hz (the other
tests' rate) every step schedules, so the lanes never run there."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.gain_sets import select_gain_set
from octo_sitl.physics.faults import RotorFault
from octo_sitl.physics.payload import Payload
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.batch import fly_batch
from octo_sitl.sim.formation import circle, default_circle_radius, default_min_separation
from octo_sitl.sim.loop import FlightConfig, FlightResult, fly
from octo_sitl.sim.swarm_loop import fly_swarm

RATE = 2000.0
DURATION = 2.0


def _setup():
    airframe = load_airframe()
    _, airframe, _ = select_gain_set(airframe, RATE, airframe.motor_time_constant, None)
    scenario = load_scenario().with_options(duration=DURATION)
    return airframe, scenario


def _same(a: FlightResult, b: FlightResult) -> bool:
    return (a.log.data.shape == b.log.data.shape
            and np.array_equal(a.log.data, b.log.data, equal_nan=True)
            and a.detections == b.detections and a.control_steps == b.control_steps
            and a.saturated_fraction == b.saturated_fraction and a.crash_time == b.crash_time)


def test_batch_over_lanes_is_bitwise_each_flight_alone():
    """Nine flights (two lane blocks, the second partly filled) with their own gusts, gyro
    noise, a transport delay, the roll disturbance in the command (peak inside the flight,
    per-flight amplitude), a rotor loss named by the detector and reallocated (that flight
    leaves the lanes for the per-vehicle path) and a payload picked up (the detector's
    inertia changes): each log equals its `fly` log and its lanes=False log."""
    airframe, scenario = _setup()
    base = FlightConfig.at_rate(RATE, wind_model="dryden", gust_intensity="moderate",
                                gyro_noise_density=1e-4, extra_delay_steps=2)
    flights = []
    for i in range(9):
        config = replace(base, seed=i, noise_seed=20 + i,
                         rotor_faults=(RotorFault(rotor=1 + i % 8, time=0.6 + 0.1 * i),)
                         if i % 3 == 1 else (),
                         payload=Payload(0.3, time=0.8) if i % 3 == 2 else None)
        s = scenario.with_options(disturbance=replace(
            scenario.disturbance, amplitude=0.5 + 0.2 * i, peak_time=1.0, width=0.3))
        flights.append((airframe, None, s, config))
    lanes = fly_batch(flights)
    per_vehicle = fly_batch(flights, lanes=False)
    alone = [fly(a, s, c, plant_airframe=p) for a, p, s, c in flights]
    assert sum(bool(r.detections) for r in alone) >= 2  # the reallocated path ran
    assert all(r.crash_time is None for r in alone)
    for a, x, y in zip(alone, lanes, per_vehicle, strict=True):
        assert _same(a, x) and _same(a, y)


def test_swarm_over_lanes_is_bitwise_the_per_vehicle_swarm():
    """Ten vehicles on a circle with gusts, gyro noise and a rotor loss: every vehicle's log
    over the lanes equals the per-vehicle kernel's, and vehicle 0 alone flies as `fly`."""
    airframe, scenario = _setup()
    config = FlightConfig.at_rate(RATE, wind_model="dryden", gust_intensity="light", seed=4,
                                  gyro_noise_density=1e-4, noise_seed=9,
                                  rotor_faults=(RotorFault(rotor=3, time=1.0),))
    sep = default_min_separation(airframe.hull_radius)
    formation = circle(10, default_circle_radius(10, sep), sep)
    a = fly_swarm(airframe, scenario, formation, config)
    b = fly_swarm(airframe, scenario, formation, config, lanes=False)
    assert all(v.detections for v in a.vehicles)
    for x, y in zip(a.vehicles, b.vehicles, strict=True):
        assert _same(x, y)
    one = fly_swarm(airframe, scenario, circle(1, 0.0, sep), config).vehicles[0]
    assert _same(one, fly(airframe, scenario, config))
