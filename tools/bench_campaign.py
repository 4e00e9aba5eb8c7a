"""Benchmark: campaign throughput with the local engine, paper flights (the default scenario:
30 s at 10 kHz control and physics, fuzzy at 1 kHz), one worker and two.

    python tools/bench_campaign.py [--flights 12] [--workers 1 2]

Prints, per worker count, the flights per hour over the whole run (process pool start-up,
kernel loading and writing results.csv included) and from the flights' own wall times
(steady state), the 1 -> 2 worker speed-up, and the machine load (`os.getloadavg`) before and
after: the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

from octo_sitl.campaign.campaign import run_campaign
from octo_sitl.campaign.results import read_results
from octo_sitl.campaign.spec import CampaignSpec

PAPER = {"seed": 0, "inputs": {}}  # every input at its default: the paper's flight


def bench(flights: int, workers: int) -> tuple[float, float]:
    """(flights/h over the run, flights/h from the per-flight wall times x workers)."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "c"
        run = run_campaign(CampaignSpec.from_doc(PAPER), flights, out, engine="local",
                           workers=workers, plots=False, progress=False)
        walls = [float(r["wall_s"]) for r in read_results(out)]
        bad = [r["outcome"] for r in read_results(out) if r["outcome"] != "ok"]
    if bad:
        raise SystemExit(f"paper flights did not all fly: {bad}")
    overall = run.summary["flights_per_s"] * 3600
    steady = workers / statistics.median(walls) * 3600
    return overall, steady


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=12)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    print(f"cores available: {len(os.sched_getaffinity(0))}; load average before: "
          f"{'/'.join(f'{x:.2f}' for x in os.getloadavg())}")
    bench(2, 1)  # compile / load the kernels once
    rates = {}
    for w in args.workers:
        overall, steady = bench(args.flights, w)
        rates[w] = overall
        print(f"{w} worker(s), {args.flights} paper flights: {overall:,.0f} flights/h overall "
              f"(start-up included), {steady:,.0f} flights/h steady state "
              f"(load now {os.getloadavg()[0]:.2f})")
    if 1 in rates and 2 in rates:
        print(f"speed-up 1 -> 2 workers: {rates[2] / rates[1]:.2f}x")
    print(f"load average after: {'/'.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
