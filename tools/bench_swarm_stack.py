"""Benchmark `octo-sitl stack --vehicles N`: N vehicles, each its own autopilot and companion.

Runs `octo-sitl stack --vehicles N [--autopilot octo|px4] --out <dir> [extra]` once per run
and prints, per run: the exit code, the whole command's wall time, the flight's sim time (the
scenario from the common arming to its end, as the longest vehicle's log shows it; the
landing after it is not counted), the real-time factor (that sim time / the whole wall
time: start-up, the 5 s to the common start, the landing and the logs included), each
vehicle's truth RMSE to its slot (3-D), the minimum separation against the formation's limit,
collisions and whether every vehicle landed and disarmed; with two runs and our autopilot,
whether the two runs logged identical per-vehicle truth (same seed).

    .venv/bin/python tools/bench_swarm_stack.py [--vehicles 8] [--runs 2] [--autopilot octo]
        [--keep DIR] [-- extra stack options, e.g. --world room --seed 3]

With --autopilot px4 pass --px4-build PATH (real time: the real-time factor is then how well
the host kept up, and `--world room` the issue's motion-capture target).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_once(out: Path, vehicles: int, autopilot: str, extra: list[str]) -> dict:
    """One stack run into `out`; its figures from swarm.json and the companions' metrics."""
    cmd = [sys.executable, "-m", "octo_sitl.cli", "stack", "--vehicles", str(vehicles),
           "--autopilot", autopilot, "--no-figures", "--out", str(out), *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    fig = {"code": res.returncode, "wall_s": wall, "tail": res.stdout[-2000:] + res.stderr[-2000:]}
    try:
        sw = json.loads((out / "swarm.json").read_text())
    except (OSError, ValueError):
        return fig
    landed = []
    for i in range(vehicles):
        comp = json.loads((out / f"vehicle-{i}" / "companion" / "metrics.json").read_text())
        landed.append(bool(comp["run"]["landed"]) and not comp["run"]["failure"])
    sim = max(v["simulated_s"] for v in sw["per_vehicle"])
    fig.update(rmse_cm=[round(v["slot_rmse_m"]["3d"] * 100, 2) for v in sw["per_vehicle"]],
               min_sep_m=sw["min_separation"]["distance_m"],
               limit_m=sw["min_separation_limit_m"], collisions=len(sw["collisions"]),
               contacts=sw["contacts"], landed=all(landed), flight_sim_s=sim,
               realtime_factor=sim / wall)
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=8)
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--autopilot", choices=("octo", "px4"), default="octo")
    p.add_argument("--keep", metavar="DIR", help="keep the run folders here")
    p.add_argument("extra", nargs="*", help="extra stack options (after --)")
    a = p.parse_args(argv)
    root = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_swarm_stack-"))
    outs = []
    for k in range(a.runs):
        out = root / f"run{k}"
        f = run_once(out, a.vehicles, a.autopilot, a.extra)
        outs.append(out)
        if "rmse_cm" not in f:
            print(f"run {k}: exit {f['code']} after {f['wall_s']:.1f} s wall, no swarm.json:\n"
                  f"{f['tail']}")
            continue
        print(f"run {k}: exit {f['code']}, {a.vehicles} vehicles ({a.autopilot}), whole command "
              f"{f['wall_s']:.1f} s wall for {f['flight_sim_s']:.1f} s of flight (sim) = "
              f"real-time factor {f['realtime_factor']:.2f}; slot RMSE 3-D (cm) {f['rmse_cm']} "
              f"(max {max(f['rmse_cm']):.2f}); minimum separation {f['min_sep_m']:.3f} m "
              f"(limit {f['limit_m']:.3f}); collisions {f['collisions']}, contacts "
              f"{f['contacts']}; all landed and disarmed: {f['landed']}", flush=True)
    if a.autopilot == "octo" and len(outs) >= 2:
        same = all((outs[0] / f"vehicle-{i}" / "log.csv").is_file() and
                   (outs[0] / f"vehicle-{i}" / "log.csv").read_bytes() ==
                   (o / f"vehicle-{i}" / "log.csv").read_bytes()
                   for o in outs[1:] for i in range(a.vehicles))
        print(f"identical per-vehicle truth logs across the {len(outs)} runs: {same}")
    print(f"run folders in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
