"""Benchmark: heavy cargo, the paper's sets against a set tuned for it (issue 16).

    python tools/payload_table.py [--flights 20] [--trials 12] [--per-trial 4] [--workers 2]

1. Tunes the paper's sets (10 kHz, no motor lag) for the airframe carrying 0.9 kg (+51 %
   mass): x/y kp, kv and z kp, kv, ki factors, TPE (seed 0), worst-case RMSE over `--per-trial`
   flights of the tuning SPEC (seed 11: the default campaign's uncertainty, README
   "Campaigns", but the motor lag, which the tuner holds at the paper's 0; plus the payload).
2. Judges the paper's sets and the tuned one on the same `--flights` flights of another seed
   (seed 0, so the tuning flights are not among them) in three cases: no payload, 0.9 kg
   carried from the start, 0.5 kg carried and dropped at 12 s. Prints per case and set the
   mean and worst RMSE (largest of x, y, z per flight), the mean saturated fraction and the
   crashes (crash, flip or error rows).
3. Flies the drop on the nominal vehicle (no uncertainty, the paper's disturbance) with each
   set and prints the climb above the altitude reference after 12 s.

The machine may be shared: the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from octo_sitl.campaign.pool import LocalPool
from octo_sitl.campaign.runner import flight_setup
from octo_sitl.campaign.spec import DEFAULT_SPEC, CampaignSpec
from octo_sitl.tune.config import parse_tune
from octo_sitl.tune.storage import default_url, make_sampler, open_storage, open_study
from octo_sitl.tune.study import flight_value, resolve_base, run_study, trial_spec

CASES = {
    "no payload": {},
    "0.9 kg carried": {"payload_kg": 0.9},
    "0.5 kg dropped at 12 s": {"payload_kg": 0.5, "payload_t_s": 12.0, "payload_drop": True},
}


# The default campaign's uncertainty but the motor lag (the tuner fixes it: 0, the paper's).
UNCERTAIN = {k: v for k, v in DEFAULT_SPEC["inputs"].items() if k != "motor_lag_s"}


def tune_doc(per_trial: int) -> dict:
    inputs = {**UNCERTAIN, "payload_kg": 0.9}
    return {"study": "payload", "base_gain_set": "paper", "name": "payload_900g",
            "control_rate_hz": 10_000, "motor_lag_s": 0.0, "seed": 0,
            "tune": {"scales": {"x": {"kp": [0.5, 2.0], "kv": [0.5, 2.0]},
                                "y": {"kp": [0.5, 2.0], "kv": [0.5, 2.0]},
                                "z": {"kp": [0.5, 3.0], "kv": [0.5, 3.0],
                                      "ki": [0.5, 4.0]}}},
            "flights": {"spec": {"seed": 11, "inputs": inputs}, "per_trial": per_trial},
            "objective": {"metrics": ["rmse"], "aggregate": "worst", "sampler": "tpe"}}


def case_spec(case: dict, seed: int = 0) -> CampaignSpec:
    doc = {"seed": seed, "inputs": {**UNCERTAIN, **case}}
    return CampaignSpec.from_doc(doc, "payload table")


def summary(rows: list[dict]) -> str:
    rmse = np.array([flight_value(r, "rmse") for r in rows])
    sat = np.array([flight_value(r, "saturation") for r in rows])
    crashes = int(sum(flight_value(r, "crashes") for r in rows))
    return (f"RMSE mean {rmse.mean() * 100:6.2f} cm, worst {rmse.max() * 100:6.2f} cm; "
            f"saturated {sat.mean() * 100:5.2f} %; crashes {crashes}/{len(rows)}")


def climb_after_drop(cfg, base, params: dict) -> tuple[float, float]:
    """(cm risen above the altitude held in the second before, cm above the altitude
    reference), the most in 12..18 s of the nominal flight with a 0.5 kg drop at 12 s."""
    from octo_sitl.sim.loop import fly

    nominal = {"payload_kg": 0.5, "payload_t_s": 12.0, "payload_drop": True}
    spec = trial_spec(replace(cfg, spec=CampaignSpec.from_doc({"seed": 0, "inputs": nominal})),
                      base, params)
    inputs = {**spec.sample(0), "_flight": 0}
    airframe, plant, scenario, config = flight_setup(spec, inputs)
    log = fly(airframe, scenario, config, plant_airframe=plant).log
    t, z = log["t"], log["z"]
    held = float(np.mean(z[(t >= 11.0) & (t < 12.0)]))
    w = (t >= 12.0) & (t < 18.0)
    # NED: up is -z
    return (held - float(np.min(z[w]))) * 100.0, float(np.max(log["z_ref"][w] - z[w])) * 100.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=20)
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--per-trial", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    load0 = os.getloadavg()
    start = time.perf_counter()
    cfg = parse_tune(tune_doc(a.per_trial), "payload table", Path("."))
    base = resolve_base(cfg)
    pool = LocalPool(a.workers)
    try:
        with tempfile.TemporaryDirectory() as d:
            study = open_study(open_storage(default_url(Path(d))), "payload", ["minimize"],
                               make_sampler("tpe", 0, 1))
            run_study(study, cfg, base, pool, a.trials)
            best = study.best_trial
            base_value = study.trials[0].value
        tuned_s = time.perf_counter() - start
        params = {"paper": {}, "tuned": dict(best.params)}
        print(f"payload table: tuned on {a.trials} trials x {a.per_trial} flights (seed 11, "
              f"0.9 kg) in {tuned_s:.0f} s: worst RMSE paper {base_value * 100:.2f} cm -> "
              f"tuned {best.value * 100:.2f} cm (trial {best.number})")
        print("  tuned factors (x the paper's): " + ", ".join(
            f"{k} {v:.3g}" for k, v in sorted(best.params.items())))
        print(f"judged on flights 0..{a.flights - 1} of seed 0 (the default campaign's "
              f"uncertainty, rotor failures included), 10 kHz:")
        for case, inputs in CASES.items():
            for name, mult in params.items():
                spec = trial_spec(replace(cfg, spec=case_spec(inputs)), base, mult)
                rows: list[dict] = []
                pool.run(spec.payload(), range(a.flights), rows.append)
                print(f"  {case:24s} {name:6s} {summary(rows)}")
    finally:
        pool.close()
    for name, mult in params.items():
        rise, above = climb_after_drop(cfg, base, mult)
        print(f"nominal flight, 0.5 kg dropped at 12 s, {name}: rises {rise:.2f} cm within "
              f"6 s, at most {above:.2f} cm above the altitude reference")
    print(f"total {time.perf_counter() - start:.0f} s; load {load0[0]:.1f} -> "
          f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
