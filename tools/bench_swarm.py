"""Benchmark: vehicle-steps per second of the in-process swarm (sim/swarm_loop.py, N vehicles in
one compiled kernel with vehicle contacts) at N = 1, 8, 64, and today's single-vehicle loop
(sim/loop.py) in the same run, on the paper's scenario with the built-in circle formation.

    python tools/bench_swarm.py [--duration 3] [--control-rate 10000] [--repeat 3] [-n 1 8 64]
                                [--per-vehicle]

A vehicle-step is one control step of one vehicle (with its physics steps). Prints the best
of --repeat runs for each and the ratio to the single-vehicle loop's steps/s (issue 15's goal:
>= 3x at N = 64), by wall time and by this process's CPU time of the flight loop (the kernel
runs in one thread, so on a loaded machine the CPU figure is the steadier one), and the CPU
ratio of each swarm to the single loop flown in the same round (rounds interleave the single
loop and the swarms: this machine's speed drifts over minutes). Kernels are loaded (or
compiled) by a short flight first. Then, to show where a step's time goes, the CPU time of
the physics part alone (one RK4 step of `dyn.physics_steps` at the control rate, 100,000
steps hovering 1 m up, best of 5): the rest of a single-loop step is the control step
(detector, PIV laws, fuzzy scheduling, reference, log row), and of the swarm's batched
physics (physics/dynamics_batch.py, the RK4 vectorised across the vehicles, N = the largest
-n) per vehicle-step.
"""

from __future__ import annotations

import argparse
import math
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0, help="flight duration, s")
    ap.add_argument("--control-rate", type=float, default=10_000.0, help="Hz")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("-n", type=int, nargs="+", default=[1, 8, 64], help="swarm sizes")
    ap.add_argument("--per-vehicle", action="store_true",
                    help="also fly each swarm with lanes=False (every control step per vehicle, "
                    "the kernel before the lane-batched control step) in the same run")
    args = ap.parse_args()

    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.control.gain_sets import select_gain_set
    from octo_sitl.scenario import load_scenario
    from octo_sitl.sim.formation import circle, default_circle_radius, default_min_separation
    from octo_sitl.sim.loop import FlightConfig, fly
    from octo_sitl.sim.swarm_loop import fly_swarm

    airframe = load_airframe()
    _, airframe, _ = select_gain_set(airframe, args.control_rate, airframe.motor_time_constant,
                                     None)
    scenario = load_scenario().with_options(duration=args.duration)
    config = FlightConfig.at_rate(args.control_rate)
    sep = default_min_separation(airframe.hull_radius)
    formations = {n: circle(n, default_circle_radius(n, sep), sep) for n in args.n}
    t0 = time.perf_counter()
    short = scenario.with_options(duration=0.05)
    fly(airframe, short, config)
    fly_swarm(airframe, short, formations[args.n[0]], config)
    print(f"kernel load/compile: {time.perf_counter() - t0:.2f} s")
    print(f"{args.duration:g} s of the paper's scenario, control {config.control_rate:g} Hz, "
          f"physics {config.physics_rate:g} Hz, {args.repeat} interleaved rounds")

    # Interleaved rounds: each round flies the single loop, then every swarm, so that each
    # swarm's ratio is taken against the single loop flown next to it (this machine's speed
    # drifts over minutes); the best of the rounds is printed too. Both figures are the
    # flight loop's own (FlightResult/SwarmResult wall_time and cpu_time: the set-up and the
    # results, e.g. 64 vehicles' logs allocated and cut, are counted in neither).
    variants = [(n, lanes, label) for n in args.n
                for lanes, label in [(True, "")] + ([(False, " per vehicle")]
                                                    if args.per_vehicle else [])]
    rounds = []
    for _ in range(args.repeat):
        single_r = fly(airframe, scenario, config)
        rounds.append((single_r, [fly_swarm(airframe, scenario, formations[n], config,
                                            lanes=lanes) for n, lanes, _ in variants]))
    steps1 = rounds[0][0].control_steps
    wall1 = min(r[0].wall_time for r in rounds)
    cpu1 = min(r[0].cpu_time for r in rounds)
    single, single_cpu = steps1 / wall1, steps1 / cpu1
    print(f"single-vehicle loop (sim/loop.py fly): {steps1:,} steps in {wall1:.3f} s wall = "
          f"{single:,.0f} steps/s; {cpu1:.3f} s CPU = {single_cpu:,.0f} steps/s (best)")
    for k, (n, _, label) in enumerate(variants):
        res = rounds[0][1][k]
        steps = sum(v.control_steps for v in res.vehicles)
        wall = min(r[1][k].wall_time for r in rounds)
        cpu = min(r[1][k].cpu_time for r in rounds)
        per_round = sorted((r[0].cpu_time / r[0].control_steps) / (r[1][k].cpu_time / steps)
                           for r in rounds)
        crashed = sum(v.crash_time is not None for v in res.vehicles)
        print(f"swarm N = {n:3d}{label}: {steps:,} vehicle-steps in {wall:.3f} s wall = "
              f"{steps / wall:,.0f}/s = {steps / wall / single:.2f}x; {cpu:.3f} s CPU = "
              f"{steps / cpu:,.0f}/s = {steps / cpu / single_cpu:.2f}x the single loop (best "
              f"of each); CPU ratio to the single loop of the same round: median "
              f"{per_round[len(per_round) // 2]:.2f}x, range {per_round[0]:.2f}-"
              f"{per_round[-1]:.2f}x" + (f" ({crashed} crashed)" if crashed else ""))
    physics = physics_step_cpu(airframe, scenario, 1.0 / config.physics_rate)
    print(f"physics alone (one RK4 step): {physics * 1e9:,.0f} ns CPU per step = "
          f"{physics * single_cpu:.0%} of a single-loop step ({1e9 / single_cpu:,.0f} ns)")
    n_batch = max(args.n)
    batched = physics_batch_cpu(airframe, scenario, 1.0 / config.physics_rate, n_batch)
    print(f"batched physics (physics/dynamics_batch.py, {n_batch} vehicles): "
          f"{batched * 1e9:,.0f} ns CPU per vehicle-step = {physics / batched:.1f}x faster "
          f"than the scalar step")


def physics_step_cpu(airframe, scenario, dt: float, steps: int = 100_000) -> float:
    """CPU seconds per physics step (dyn.physics_steps, one step of dt s), best of 5."""
    import numba as nb
    import numpy as np

    from octo_sitl.physics import dynamics as dyn
    from octo_sitl.physics.plant import PhysicsModel, initial_state

    @nb.njit
    def run(n, s, w, pp, inertia, inertia_inv, torque_map, work, u_mean, u_sum, world, dt):
        for i in range(n):
            dyn.physics_steps(i * dt, s, w, dt, 1, pp, inertia, inertia_inv, torque_map,
                              work, u_mean, u_sum, world)

    pm = PhysicsModel.build(airframe, disturbance=scenario.disturbance)
    s = initial_state((0.0, 0.0, -1.0), yaw=0.0)
    w = np.full(8, math.sqrt(airframe.mass * 9.81 / (8 * pm.params[dyn.P_CT])))
    args = (s, w, pm.params, pm.inertia, pm.inertia_inv, pm.torque_map,
            np.zeros((6, dyn.N_STATE)), np.zeros(8), np.zeros(8), pm.world, dt)
    run(10, *args)
    best = math.inf
    for _ in range(5):
        s[:] = initial_state((0.0, 0.0, -1.0), yaw=0.0)
        c0 = time.process_time()
        run(steps, *args)
        best = min(best, time.process_time() - c0)
    return best / steps


def physics_batch_cpu(airframe, scenario, dt: float, n: int, steps: int = 5_000) -> float:
    """CPU seconds per vehicle-step of dynamics_batch.physics_batch for n vehicles hovering
    1 m up (one batched step of dt s), best of 5."""
    import numba as nb
    import numpy as np

    from octo_sitl.physics import dynamics as dyn
    from octo_sitl.physics import dynamics_batch as db
    from octo_sitl.physics.plant import PhysicsModel, initial_state

    @nb.njit
    def run(k, s, w, pp, inertia, inertia_inv, torque_map, u_sum, world, codes, idx, blocks,
            dt):
        for i in range(k):
            db.physics_batch(i * dt, idx, idx.shape[0], s, w, dt, pp, inertia, inertia_inv,
                             torque_map, u_sum, world, codes, blocks)

    pm = PhysicsModel.build(airframe, disturbance=scenario.disturbance)
    s = np.stack([initial_state((0.0, 0.0, -1.0), yaw=0.0) for _ in range(n)])
    w = np.full((n, 8), math.sqrt(airframe.mass * 9.81 / (8 * pm.params[dyn.P_CT])))
    args = (s, w, np.stack([pm.params] * n), np.stack([pm.inertia] * n),
            np.stack([pm.inertia_inv] * n), np.stack([pm.torque_map] * n), np.zeros((n, 8)),
            pm.world, np.zeros(n, dtype=np.int64), np.arange(n), db.scratch(n), dt)
    run(2, *args)
    best = math.inf
    for _ in range(5):
        s[:] = initial_state((0.0, 0.0, -1.0), yaw=0.0)
        c0 = time.process_time()
        run(steps, *args)
        best = min(best, time.process_time() - c0)
    return best / steps / n


if __name__ == "__main__":
    main()
