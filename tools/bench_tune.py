"""Benchmark: `octo-sitl tune` throughput on the local pool, a short study (no long runs).

    python tools/bench_tune.py [--trials 10] [--flights 4] [--workers 2] [--rate 250]
                               [--duration 12]

Flies a study around px4_250hz (x/y/z kp and kv factors, TPE, worst-case RMSE) with
`--flights` flights of `--duration` s at `--rate` Hz per trial, in a temporary folder, and
prints trials/hour and flights/hour over the whole study (the pool's start and the first
trial's kernel loading included) and over the trials after the first (steady state), with the
machine load before and after (the machine may be shared).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from octo_sitl.campaign.pool import LocalPool
from octo_sitl.tune.config import parse_tune
from octo_sitl.tune.storage import default_url, make_sampler, open_storage, open_study
from octo_sitl.tune.study import resolve_base, run_study


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--flights", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--duration", type=float, default=12.0)
    a = ap.parse_args()
    doc = {"base_gain_set": "px4_250hz", "control_rate_hz": a.rate, "motor_lag_s": 0.02,
           "extra_delay_steps": 2,
           "tune": {"scales": {s: {"kp": [0.5, 2.0], "kv": [0.5, 2.0]} for s in "xyz"}},
           "flights": {"spec": {"seed": 1, "duration_s": a.duration,
                                "inputs": {"mass_scale": {"uniform": [0.9, 1.1]},
                                           "inertia_scale": {"uniform": [0.8, 1.2]}}},
                       "per_trial": a.flights}}
    cfg = parse_tune(doc, "bench", Path("."))
    base = resolve_base(cfg)
    load0 = os.getloadavg()
    stamps: list[float] = []
    with tempfile.TemporaryDirectory() as d:
        storage = open_storage(default_url(Path(d)))
        study = open_study(storage, "bench", ["minimize"], make_sampler("tpe", 0, 1))
        pool = LocalPool(a.workers)
        start = time.perf_counter()
        try:
            run_study(study, cfg, base, pool, a.trials,
                      on_trial=lambda _t: stamps.append(time.perf_counter()))
        finally:
            pool.close()
        best = study.best_trial
        base_value = study.trials[0].value
    total = stamps[-1] - start
    steady = stamps[-1] - stamps[0]
    print(f"tune bench: {a.trials} trials x {a.flights} flights ({a.duration:g} s at "
          f"{a.rate:g} Hz), {a.workers} workers; load {load0[0]:.1f} -> "
          f"{os.getloadavg()[0]:.1f}")
    print(f"  whole study: {total:.1f} s = {a.trials / total * 3600:,.0f} trials/h, "
          f"{a.trials * a.flights / total * 3600:,.0f} flights/h")
    if a.trials > 1 and steady > 0:
        n = a.trials - 1
        print(f"  after the first trial: {steady:.1f} s = {n / steady * 3600:,.0f} trials/h, "
              f"{n * a.flights / steady * 3600:,.0f} flights/h")
    print(f"  objective (worst RMSE, m): base {base_value:.4g} -> best {best.value:.4g} "
          f"(trial {best.number})")


if __name__ == "__main__":
    main()
