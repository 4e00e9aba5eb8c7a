"""Benchmark `octo-sitl plant --vehicles N`: lockstep world steps per second against N null
autopilots (tools/bench_plant.py's, each in its own process), for several N in one run.

N = 1 is today's single plant (PlantRunner); N > 1 the swarm plant (sim/swarm_plant.py: the
N vehicles' sessions stepped together, vehicle contacts after every step, --downwash with
`--downwash`). Prints per N: world steps/s, vehicle-steps/s, the real-time factor (sim s per
wall s) and the plant process's CPU per world step (including the wait for the connections).
The machine's other load counts: run it on an idle machine for figures to compare.

    .venv/bin/python tools/bench_swarm_plant.py [--vehicles 1,2,4,8] [--steps 2500]
        [--downwash]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def run_once(n: int, steps: int, downwash: bool) -> tuple[float, float, float]:
    """One session of n vehicles: (world steps/s, wall s, plant CPU s per world step)."""
    from bench_plant import null_autopilot

    from octo_sitl.actuators import ActuatorMap
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.sim.plant_runner import EventLog, PlantConfig, PlantRunner
    from octo_sitl.sim.swarm_plant import SwarmConfig, SwarmPlant

    af = load_airframe()
    hover = ActuatorMap.from_airframe(af).control(af.hover_rotor_speed)
    cfg = PlantConfig(port=0, once=True, duration=steps * 0.004, boot_wait=10.0,
                      write_log=False)
    if n == 1:
        plant = PlantRunner(af, cfg, EventLog(None, echo=None))
        ports = [plant.open()]
    else:
        plant = SwarmPlant(af, cfg, SwarmConfig(vehicles=n, downwash=downwash),
                           EventLog(None, echo=None), echo=None)
        ports = plant.open()
    ctx = mp.get_context("spawn")
    procs, readies = [], []  # the events must outlive the children's start (spawn)
    for port in ports:
        readies.append(ctx.Event())
        p = ctx.Process(target=null_autopilot, args=(port, hover, readies[-1]), daemon=True)
        p.start()
        procs.append(p)
    cpu0 = time.process_time()
    try:
        plant.serve()
    finally:
        plant.close()
    cpu = time.process_time() - cpu0
    for p in procs:
        p.join(30)
        if p.is_alive():
            p.terminate()
    runners = [plant] if n == 1 else plant.runners
    res = runners[0].sessions[0]  # wall time from the (last) connection to the session's end
    return res.steps / res.wall_time, res.wall_time, cpu / max(res.steps, 1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", default="1,2,4,8", help="comma-separated N (default 1,2,4,8)")
    ap.add_argument("--steps", type=int, default=2500, help="world steps (4 ms each)")
    ap.add_argument("--downwash", action="store_true", help="the wake forces on (N > 1)")
    args = ap.parse_args()
    counts = [int(v) for v in args.vehicles.split(",")]
    run_once(2, 50, args.downwash)  # load the compiled kernels (numba cache) before measuring
    print(f"{'N':>3} {'world steps/s':>14} {'vehicle-steps/s':>16} {'real time x':>12} "
          f"{'plant CPU/step':>15}")
    for n in counts:
        rate, _, cpu = run_once(n, args.steps, args.downwash)
        print(f"{n:>3} {rate:>14.0f} {rate * n:>16.0f} {rate * 0.004:>12.2f} "
              f"{cpu * 1e6:>12.0f} us", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
