"""Benchmark (issue 16): from the paper's sets, a gain set for 250 Hz, 20 ms motor lag and 2
extra 4 ms steps of delay, searched by `octo-sitl tune`'s study within a wall-time budget.

    python tools/tune_250hz.py [--minutes 30] [--per-trial 2] [--workers 2] [--seed 0]
                               [--out DIR]

The study (run_study, TPE multivariate, seed `--seed`, worst-case RMSE over `--per-trial`
flights of the paper's 30 s scenario with mass +-10 % and inertia +-20 %, SPEC seed 1) tunes
the kp, kv, ki factors of all six systems, log-uniform, starting at trial 0 from the paper's
sets (every factor 1): attitude kp, kv in [0.005, 1.5] and ki in [0.5, 200]; x, y, z kp in
[0.3, 3], kv in [0.05, 3], ki in [0.2, 5]. The attitude schedulers read the filtered rate
error against the setpoint's rate (TUNE.yaml attitude_rate_input, docs/gain_sets.md: with the
paper's |Omega~| input no scaling holds the delayed loop out of its limit cycle).
It stops at the first trial that ends after `--minutes`, then flies the best set and
px4_250hz at the design point (the nominal paper flight: 250 Hz, 20 ms, 2 extra steps) and
prints RMSE per axis, saturation and the outcome. Wall and CPU time (driver plus workers) are
printed; the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

from octo_sitl.campaign.pool import LocalPool
from octo_sitl.campaign.spec import CampaignSpec
from octo_sitl.tune.config import parse_tune
from octo_sitl.tune.storage import (
    complete_trials,
    default_url,
    make_sampler,
    open_storage,
    open_study,
)
from octo_sitl.tune.study import (
    fly_trial,
    gain_set_doc,
    multipliers,
    resolve_base,
    run_study,
    trial_spec,
)

ATTITUDE = {"kp": [0.005, 1.5], "kv": [0.005, 1.5], "ki": [0.5, 200.0]}
POSITION = {"kp": [0.3, 3.0], "kv": [0.05, 3.0], "ki": [0.2, 5.0]}
TARGET_RMSE, TARGET_SAT = 0.01, 0.01  # m, fraction: issue 16's target, on every flight
# tune.physical (octo_sitl/tune/space.py): Z-level bandwidth rad/s, damping, integral rate 1/s.
# Wide and generic: bandwidths from well below the scenario's 2 s transitions to above the
# paper's own (attitude 102 rad/s, x/y 6.6, z 10.3), damping from nearly undamped to the
# paper's overdamped attitude (5.1), integral rates over five decades.
PHYSICAL = {
    "x+y": {"bandwidth": [0.3, 30.0], "damping": [0.05, 5.0], "integral": [1e-4, 10.0]},
    "z": {"bandwidth": [0.3, 30.0], "damping": [0.05, 5.0], "integral": [1e-4, 10.0]},
    "roll+pitch+yaw": {"bandwidth": [1.0, 300.0], "damping": [0.05, 20.0],
                       "integral": [1e-4, 30.0]},
}


def tune_doc(per_trial: int, seed: int, base: str = "paper", space: str = "physical",
             sampler: str = "cmaes", saturation_weight: float = 0.1) -> dict:
    if space == "physical":
        tune = {"physical": PHYSICAL}
    else:
        scales = {s: dict(POSITION) for s in "xyz"}
        scales.update({s: dict(ATTITUDE) for s in ("roll", "pitch", "yaw")})
        tune = {"scales": scales}
    return {"study": f"lag20_2steps_{space}_{sampler}", "base_gain_set": base,
            "name": "tuned_250hz", "control_rate_hz": 250, "motor_lag_s": 0.02,
            "extra_delay_steps": 2, "attitude_rate_input": "filtered_setpoint_rate",
            "seed": seed, "tune": tune,
            "flights": {"spec": {"seed": 1, "inputs": {
                "mass_scale": {"uniform": [0.9, 1.1]},
                "inertia_scale": {"uniform": [0.8, 1.2]}}}, "per_trial": per_trial},
            "objective": {"metrics": ["rmse"], "aggregate": "worst", "sampler": sampler,
                          "penalty": {"saturation": saturation_weight}}}


def design_point(pool, cfg, base, mult: dict) -> str:
    """The nominal paper flight with the set: RMSE per axis (cm), saturation, outcome."""
    nominal = replace(cfg, spec=CampaignSpec.from_doc({"seed": 0}), per_trial=1)
    row = fly_trial(pool, nominal, trial_spec(nominal, base, mult))[0]
    return (f"RMSE x {row['rmse_x'] * 100:.2f}, y {row['rmse_y'] * 100:.2f}, "
            f"z {row['rmse_z'] * 100:.2f} cm; saturated {row['saturated_fraction'] * 100:.2f} %; "
            f"{row['outcome']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--per-trial", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--space", choices=("physical", "scales"), default="physical")
    ap.add_argument("--sampler", choices=("cmaes", "tpe"), default="cmaes")
    ap.add_argument("--saturation-weight", type=float, default=0.1,
                    help="objective.penalty: metres added per unit of a flight's saturated "
                         "fraction (0: RMSE alone)")
    ap.add_argument("--stop-at-target", action="store_true",
                    help="stop at the first trial whose every flight is within 1 cm worst "
                         "RMSE and under 1 %% saturation")
    ap.add_argument("--out", default="tune250")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    t0, c0 = time.perf_counter(), os.times()
    cfg = parse_tune(tune_doc(a.per_trial, a.seed, "paper", a.space, a.sampler,
                              a.saturation_weight), "tune_250hz", Path("."))
    base = resolve_base(cfg)
    study = open_study(open_storage(default_url(out)), cfg.study, ["minimize"],
                       make_sampler(a.sampler, a.seed, 1))
    pool = LocalPool(a.workers)
    found = None
    try:
        while time.perf_counter() - t0 < a.minutes * 60.0:
            run_study(study, cfg, base, pool, complete_trials(study) + 1)
            t = study.trials[-1]
            b = study.best_trial
            now = time.perf_counter() - t0
            w = t.user_attrs["worst"]
            print(f"trial {t.number}: {t.value:.4g} (worst RMSE {w['rmse']:.4g} m, saturated "
                  f"{w['saturation'] * 100:.3g} %); best {b.value:.4g} (trial {b.number}); "
                  f"{now:.0f} s; load {os.getloadavg()[0]:.1f}", flush=True)
            if found is None and w["rmse"] < TARGET_RMSE and w["saturation"] < TARGET_SAT:
                found = (t.number, now)
                print(f"target met by trial {t.number} at {now:.0f} s", flush=True)
                if a.stop_at_target:
                    break
        wall = time.perf_counter() - t0
        best = study.best_trial
        first = next(t for t in study.trials if t.value is not None)  # the start (enqueued)
        print(f"study: {complete_trials(study)} trials x {a.per_trial} flights in {wall:.0f} s; "
              f"worst RMSE start {first.value:.4g} m -> {best.value:.4g} m "
              f"(trial {best.number})" + (f"; target first met by trial {found[0]} at "
                                          f"{found[1]:.0f} s" if found else "; target not met"))
        print("  params: " + ", ".join(f"{k} {v:.4g}" for k, v in sorted(best.params.items())))
        mult = multipliers(cfg, base, dict(best.params))
        doc = gain_set_doc(base, mult, "tuned")
        print("  factors x the paper's: " + "; ".join(
            f"{s} " + ", ".join(f"{o} {v:.4g}" for o, v in f.items())
            for s, f in doc["scale"].items()))
        (out / "best.json").write_text(json.dumps(
            {"trial": best.number, "value": best.value, "params": best.params,
             "scale": doc["scale"], "wall_s": wall}, indent=1) + "\n")
        print(f"  design point, tuned:     {design_point(pool, cfg, base, mult)}")
        paper = parse_tune(tune_doc(1, a.seed, "paper", "scales"), "paper", Path("."))
        print(f"  design point, paper:     {design_point(pool, paper, resolve_base(paper), {})}")
        hand = parse_tune(tune_doc(1, a.seed, "px4_250hz", "scales"), "px4_250hz", Path("."))
        hb = resolve_base(hand)
        print(f"  design point, px4_250hz: {design_point(pool, hand, hb, {})}")
    finally:
        pool.close()
    c1 = os.times()
    cpu = (c1.children_user + c1.children_system + c1.user + c1.system
           - c0.children_user - c0.children_system - c0.user - c0.system)
    print(f"study wall {wall:.0f} s; total wall {time.perf_counter() - t0:.0f} s, CPU {cpu:.0f} s "
          f"(driver and workers); load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
