"""Benchmark: closed-loop steps per second of the in-process flight (physics + control, fuzzy
scheduling at 1 kHz) on the default paper scenario.

    python tools/bench_flight.py [--repeat 3] [--cold]

Prints the warm figure (compiled kernels cached) and, with --cold, a run in a fresh process
with an empty numba cache, so the JIT compile time is included.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def warm(repeat: int) -> None:
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.scenario import load_scenario
    from octo_sitl.sim.loop import FlightConfig, fly

    airframe, scenario, config = load_airframe(), load_scenario(), FlightConfig()
    t0 = time.perf_counter()
    fly(airframe, scenario.with_options(duration=0.01), config)  # load or compile kernels
    print(f"kernel load/compile: {time.perf_counter() - t0:.2f} s")
    for i in range(repeat):
        res = fly(airframe, scenario, config)
        steps = res.control_steps
        print(f"run {i + 1}: {steps:,} control steps ({config.control_rate:g} Hz control, "
              f"{config.physics_rate:g} Hz physics, fuzzy at {config.schedule_rate:g} Hz) in "
              f"{res.wall_time:.3f} s = {steps / res.wall_time:,.0f} steps/s, "
              f"real-time factor {scenario.duration / res.wall_time:.1f}x")


def cold() -> None:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        code = ("import time; t0 = time.perf_counter();"
                "from octo_sitl.scenario import load_scenario;"
                "from octo_sitl.sim.loop import fly;"
                "from octo_sitl.control.airframe_tables import load_airframe;"
                "r = fly(load_airframe(), load_scenario());"
                "print(f'cold process (imports + JIT compile + 30 s flight): "
                "{time.perf_counter() - t0:.2f} s wall, flight kernel {r.wall_time:.2f} s')")
        subprocess.run([sys.executable, "-c", code], env=env, check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cold", action="store_true", help="also time a cold-cache process")
    args = ap.parse_args()
    warm(args.repeat)
    if args.cold:
        cold()


if __name__ == "__main__":
    main()
