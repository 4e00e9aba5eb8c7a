"""Benchmark: campaign throughput with the local engine, paper flights (the default scenario:
30 s at 10 kHz control and physics, fuzzy at 1 kHz), one worker and two, each flight alone
(batch 1) and batched (a worker flies up to --batch flights together in the swarm kernel).

    python tools/bench_campaign.py [--flights 12] [--workers 1 2] [--batch 1 8]

Prints, per worker count and batch size, the flights per hour over the whole run (process
pool start-up,
kernel loading and writing results.csv included) and from the flights' own wall times
(steady state), the 1 -> 2 worker speed-up, and the machine load (`os.getloadavg`) before and
after: the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
from pathlib import Path

from octo_sitl.campaign.campaign import run_campaign
from octo_sitl.campaign.results import read_results
from octo_sitl.campaign.spec import CampaignSpec

PAPER = {"seed": 0, "inputs": {}}  # every input at its default: the paper's flight


def bench(flights: int, workers: int, batch: int = 1) -> tuple[float, float, float]:
    """(flights/h over the run, flights/h from the per-flight wall times x workers, flights
    per CPU-hour of the workers and this process: the steadier figure on a loaded machine)."""
    c0 = _cpu()
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "c"
        run = run_campaign(CampaignSpec.from_doc(PAPER), flights, out, engine="local",
                           workers=workers, plots=False, progress=False, batch=batch)
        walls = [float(r["wall_s"]) for r in read_results(out)]
        bad = [r["outcome"] for r in read_results(out) if r["outcome"] != "ok"]
    if bad:
        raise SystemExit(f"paper flights did not all fly: {bad}")
    overall = run.summary["flights_per_s"] * 3600
    steady = workers / statistics.median(walls) * 3600
    return overall, steady, flights / (_cpu() - c0) * 3600


def _warm_kernels() -> None:
    """Load (or compile) the one-by-one and the batched flight kernels in this process."""
    from octo_sitl.campaign.runner import fly_batch, fly_one

    payload = CampaignSpec.from_doc({**PAPER, "duration_s": 0.05}).with_files(Path.cwd()).payload()
    fly_one(payload, 0)
    fly_batch(payload, [0, 1])


def _cpu() -> float:
    """CPU seconds of this process and its ended children (the pool's workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=12)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--warm-parent", action="store_true",
                    help="load the flight kernels in this process first (the local pool now "
                    "does it itself before it forks its workers, runner.load_kernels: this "
                    "only matters for an older version)")
    args = ap.parse_args()
    print(f"cores available: {len(os.sched_getaffinity(0))}; load average before: "
          f"{'/'.join(f'{x:.2f}' for x in os.getloadavg())}")
    bench(2, 1)  # compile / load the kernels once
    bench(2, 1, 2)
    if args.warm_parent:
        _warm_kernels()
    rates, cpus = {}, {}
    for w in args.workers:
        for b in args.batch:
            overall, steady, cpu = bench(args.flights, w, b)
            rates[w, b] = overall
            cpus[w, b] = cpu
            print(f"{w} worker(s), batch {b}, {args.flights} paper flights: {overall:,.0f} "
                  f"flights/h overall (start-up included), {steady:,.0f} flights/h steady "
                  f"state, {cpu:,.0f} flights per CPU-hour ({3600 / cpu:.3f} s of CPU per "
                  f"flight; load now "
                  f"{os.getloadavg()[0]:.2f})")
    b0 = args.batch[0]
    if (1, b0) in rates and (2, b0) in rates:
        print(f"speed-up 1 -> 2 workers (batch {b0}): {rates[2, b0] / rates[1, b0]:.2f}x")
    for w in args.workers:
        for b in args.batch[1:]:
            print(f"{w} worker(s): batch {b} / batch {b0}: "
                  f"{rates[w, b] / rates[w, b0]:.2f}x by wall time, "
                  f"{cpus[w, b] / cpus[w, b0]:.2f}x by CPU time")
    print(f"load average after: {'/'.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
