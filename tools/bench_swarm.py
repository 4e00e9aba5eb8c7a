"""Benchmark: vehicle-steps per second of the in-process swarm (sim/swarm_loop.py, N vehicles in
one compiled kernel with vehicle contacts) at N = 1, 8, 64, and today's single-vehicle loop
(sim/loop.py) in the same run, on the paper's scenario with the built-in circle formation.

    python tools/bench_swarm.py [--duration 3] [--control-rate 10000] [--repeat 3] [-n 1 8 64]

A vehicle-step is one control step of one vehicle (with its physics steps). Prints the best
of --repeat runs for each and the ratio to the single-vehicle loop's steps/s (issue 15's goal:
>= 3x at N = 64), by wall time of the flight loop and by this process's CPU time over the
whole call (set-up included; the kernel runs in one thread, so on a loaded machine the CPU
figure is the steadier one). Kernels are loaded (or compiled) by a short flight first.
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0, help="flight duration, s")
    ap.add_argument("--control-rate", type=float, default=10_000.0, help="Hz")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("-n", type=int, nargs="+", default=[1, 8, 64], help="swarm sizes")
    args = ap.parse_args()

    from octo_sitl.control.gain_sets import select_gain_set
    from octo_sitl.scenario import load_scenario
    from octo_sitl.sim.formation import circle, default_circle_radius, default_min_separation
    from octo_sitl.sim.loop import FlightConfig, fly
    from octo_sitl.sim.swarm_loop import fly_swarm
    from octo_sitl.vehicle.airframe import load_airframe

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
          f"physics {config.physics_rate:g} Hz, best of {args.repeat}")

    def timed(run):
        """(result, best wall s, best CPU s) over --repeat runs."""
        best = None
        cpu = float("inf")
        for _ in range(args.repeat):
            c0 = time.process_time()
            r = run()
            cpu = min(cpu, time.process_time() - c0)
            if best is None or r.wall_time < best.wall_time:
                best = r
        return best, best.wall_time, cpu

    res, wall, cpu = timed(lambda: fly(airframe, scenario, config))
    single, single_cpu = res.control_steps / wall, res.control_steps / cpu
    print(f"single-vehicle loop (sim/loop.py fly): {res.control_steps:,} steps in "
          f"{wall:.3f} s wall = {single:,.0f} steps/s; {cpu:.3f} s CPU = "
          f"{single_cpu:,.0f} steps/s")
    for n in args.n:
        res, wall, cpu = timed(lambda n=n: fly_swarm(airframe, scenario, formations[n], config))
        steps = sum(v.control_steps for v in res.vehicles)
        crashed = sum(v.crash_time is not None for v in res.vehicles)
        print(f"swarm N = {n:3d}: {steps:,} vehicle-steps in {wall:.3f} s wall = "
              f"{steps / wall:,.0f}/s = {steps / wall / single:.2f}x; {cpu:.3f} s CPU = "
              f"{steps / cpu:,.0f}/s = {steps / cpu / single_cpu:.2f}x the single loop"
              + (f" ({crashed} crashed)" if crashed else ""))


if __name__ == "__main__":
    main()
