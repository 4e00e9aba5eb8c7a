"""Benchmark (issue 16): from the paper's sets, a gain set for 250 Hz, 20 ms motor lag and 2
extra 4 ms steps of delay, searched by `octo-sitl tune`'s study within a wall-time budget.

    python tools/tune_250hz.py [--minutes 30] [--per-trial 2] [--workers 2] [--seed 0]
        [--sampler cmaes|tpe] [--space physical|scales]
        [--integral rate|ratio|ratio-uniform] [--cap-bandwidth] [--saturation-weight 0.1]
        [--saturation-limit F] [--stop-at-target] [--verify N] [--verify-grid K]
        [--inertia-corners] [--judge 20] [--out DIR]
    python tools/tune_250hz.py --judge-only DIR/best.json [--cap-bandwidth] [--judge 20]

The study (run_study, seed `--seed`, worst-case RMSE plus `--saturation-weight` x saturated
fraction over `--per-trial` flights of the paper's 30 s scenario with mass +-10 % and
inertia +-20 %, SPEC seed 1) starts at trial 0 from the paper's sets; nothing comes from
px4_250hz. `--space physical` (default, tune.physical): per group x+y, z, roll+pitch+yaw a
Z-level bandwidth, damping and integral, the integral as a rate w_i (`--integral rate`) or
as a part of the bandwidth r = w_i / w in [1e-4, 3] (`--integral ratio`, TUNE.yaml
integral_ratio); `--cap-bandwidth` bounds every bandwidth by 1 / (motor lag + delay + half
a step) = 33 rad/s (the attitude's bound is otherwise 300). `--space scales`: the 18 kp, kv,
ki factors. `--saturation-limit`: saturation as objective.constraints instead of a weight.
The attitude schedulers read the filtered rate error against the setpoint's rate (TUNE.yaml
attitude_rate_input, docs/gain_sets.md). It stops at the first trial that ends after
`--minutes` (or, `--stop-at-target`, at the first trial whose flights are all within 1 cm
worst RMSE and under 1 % saturated), then flies the best set, the paper's and px4_250hz at
the design point (the nominal paper flight) and prints RMSE per axis, saturation and the
outcome, and the best set and px4_250hz on `--judge` other flights (the same uncertainty,
seed 0). `--verify N`: a trial that meets the target on its flights counts as met only when
it also meets it (no crash, flip or error; every flight within 1 cm and under 1 %) on N
more flights of the same uncertainty drawn with seed 3 (neither the study's nor the
judge's); one that fails there is reported and the study goes on (and is not the result).
`--verify-grid K`: and (once those pass) on the K x K grid of mass and inertia scales over
the spread, corners included: the flights vary only in those two, and a random draw of 50
missed the heavy, stiff corner where one set's false failure detections took it to 24.8 cm.
`--inertia-corners`: the study's flights at the ends of the inertia spread (1.2 and 0.8 of
nominal) instead of drawn inside it; the verify and judge flights keep the spread.
`--no-false-detections`: a flight whose failure detector names a rotor that did not fail (a
healthy vehicle's transients read as a rotor loss: the cascade reallocates around a good
rotor and lands) counts 1 cm more, and the target, on the study's flights and in both
verifications, needs none (two seed-0 sets that met the target otherwise did this on 1 and
2 of seed 0's 50 judge flights, one of them then 22.7 cm off; the detector's model mass and
its reading of the delayed command, the causes, are fixed since, and those sets name none:
the flag stays as a guard). Wall and CPU time (driver plus workers) and the load average
are printed; the machine may be shared.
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
from octo_sitl.tune.config import parse_tune, with_inputs
from octo_sitl.tune.storage import (
    complete_trials,
    default_url,
    make_sampler,
    open_storage,
    open_study,
)
from octo_sitl.tune.study import (
    chosen,
    false_detection,
    flight_value,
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
# --no-false-detections: m added per flight whose detector named a rotor that did not fail
# (the target's 1 cm: such a flight never meets it)
FALSE_WEIGHT = 0.01
VERIFY_SEED = 3  # --verify's flights: neither the study's (seed 1) nor the judge's (seed 0)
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
# --integral ratio: the integral rate as a part of the bandwidth (w_i = r w), from negligible
# to past the Routh limit r < 2 zeta of a loop damped 1: the same loop shape at every bandwidth.
RATIO = [1e-4, 3.0]
# --integral ratio-uniform: the same ratio sampled uniformly from 0 (no integral) to the Routh
# limit of a loop damped 1 (TUNE.yaml integral_ratio: [0, 2]): on the log scale above, half
# the draws fall below 1 % (no integral), and studies that met a set without one stayed there.
RATIO_UNIFORM = [0.0, 2.0]
INERTIA = {"uniform": [0.8, 1.2]}  # the tuning, verify and judge flights' inertia scale
# --inertia-corners: the study's flights at the ends of that spread instead (seed 1: flight 0
# at 1.2, flight 1 at 0.8): the lowest inertia makes the attitude loop fastest against the same
# lag and delay (seed 0's judge flights 3 and 11, inertia 0.813 and 0.815, failed a set tuned
# on seed-1 flights at 1.08 and 1.12).
INERTIA_CORNERS = {"choice": [0.8, 1.2]}


LAG_S, DELAY_S = 0.02, 2 / 250 + 0.5 / 250  # motor lag; 2 extra steps and the sample-hold


def delay_bandwidth() -> float:
    """The loop's time constants' bound on a bandwidth, rad/s: 1 / (motor lag + transport
    delay + half a control step), where a loop's phase lag from them reaches about a radian
    (33 rad/s at this design point)."""
    return 1.0 / (LAG_S + DELAY_S)


def physical(integral: str, max_bandwidth: float | None = None) -> dict:
    """tune.physical for `--integral rate|ratio`, every bandwidth capped at max_bandwidth."""
    out = {}
    for k, v in PHYSICAL.items():
        lo, hi = v["bandwidth"]
        hi = hi if max_bandwidth is None else min(hi, max_bandwidth)
        q = {"bandwidth": [lo, hi], "damping": v["damping"]}
        q.update({"integral": v["integral"]} if integral == "rate"
                 else {"integral_ratio": RATIO if integral == "ratio" else RATIO_UNIFORM})
        out[k] = q
    return out


def tune_doc(per_trial: int, seed: int, base: str = "paper", space: str = "physical",
             sampler: str = "cmaes", saturation_weight: float = 0.1, integral: str = "rate",
             saturation_limit: float | None = None,
             max_bandwidth: float | None = None, inertia_corners: bool = False,
             false_detection_weight: float = 0.0) -> dict:
    if space == "physical":
        tune = {"physical": physical(integral, max_bandwidth)}
    else:
        scales = {s: dict(POSITION) for s in "xyz"}
        scales.update({s: dict(ATTITUDE) for s in ("roll", "pitch", "yaw")})
        tune = {"scales": scales}
    objective = {"metrics": ["rmse"], "aggregate": "worst", "sampler": sampler,
                 "penalty": {"saturation": saturation_weight}}
    if false_detection_weight > 0.0:
        objective["penalty"]["false_detections"] = false_detection_weight
    if saturation_limit is not None:
        objective["constraints"] = {"saturation": saturation_limit}
    suffix = {"ratio": "_ratio", "ratio-uniform": "_ratiou"}.get(integral, "")
    name = f"lag20_2steps_{space}_{sampler}" + suffix \
        + ("_sat" if saturation_limit is not None else "") \
        + ("_capped" if max_bandwidth is not None else "")
    return {"study": name, "base_gain_set": base,
            "name": "tuned_250hz", "control_rate_hz": 250, "motor_lag_s": 0.02,
            "extra_delay_steps": 2, "attitude_rate_input": "filtered_setpoint_rate",
            "seed": seed, "tune": tune,
            "flights": {"spec": {"seed": 1, "inputs": {
                "mass_scale": {"uniform": [0.9, 1.1]},
                "inertia_scale": INERTIA_CORNERS if inertia_corners else INERTIA}},
                "per_trial": per_trial},
            "objective": objective}


def spread(spec: CampaignSpec, seed: int) -> CampaignSpec:
    """The tuning flights' SPEC drawn with `seed` and the whole inertia spread (INERTIA,
    also after --inertia-corners), the seed in its document too (with_inputs)."""
    return with_inputs(replace(spec, seed=seed), inertia_scale=INERTIA)


def design_point(pool, cfg, base, mult: dict) -> str:
    """The nominal paper flight with the set: RMSE per axis (cm), saturation, outcome."""
    nominal = replace(cfg, spec=CampaignSpec.from_doc({"seed": 0}), per_trial=1)
    row = fly_trial(pool, nominal, trial_spec(nominal, base, mult))[0]
    return (f"RMSE x {row['rmse_x'] * 100:.2f}, y {row['rmse_y'] * 100:.2f}, "
            f"z {row['rmse_z'] * 100:.2f} cm; saturated {row['saturated_fraction'] * 100:.2f} %; "
            f"{row['outcome']}")


def judge(pool, cfg, base, mult: dict, n: int) -> str:
    """Flights 0..n-1 of the tuning flights' uncertainty drawn with seed 0 (the study's are
    seed 1): mean and worst RMSE (cm), worst saturation, false detections, outcomes."""
    c = replace(cfg, spec=spread(cfg.spec, 0), per_trial=n)
    rows = fly_trial(pool, c, trial_spec(c, base, mult))
    rmse = [max(r["rmse_x"], r["rmse_y"], r["rmse_z"]) * 100 for r in rows]
    sat = max(r["saturated_fraction"] for r in rows) * 100
    false = sum(false_detection(r) for r in rows)
    return (f"flights 0..{n - 1} (seed 0): RMSE mean {sum(rmse) / n:.2f}, worst {max(rmse):.2f}"
            f" cm; saturated worst {sat:.2f} %; {false} false detections; "
            f"{', '.join(sorted({r['outcome'] for r in rows}))}")


def flight_ok(row: dict, strict: bool) -> bool:
    """One flight within the target: under 1 cm worst RMSE and 1 % saturated, no crash
    (`strict`, --no-false-detections: and no rotor named that did not fail)."""
    return (flight_value(row, "rmse") < TARGET_RMSE and flight_value(row, "saturation")
            < TARGET_SAT and not flight_value(row, "crashes")
            and not (strict and false_detection(row)))


def verify(pool, cfg, base, mult: dict, n: int, strict: bool = False) -> tuple[bool, str]:
    """`--verify`: the set on flights 0..n-1 of the tuning flights' uncertainty drawn with
    seed 3: (all within the target and none crashed, worst RMSE / saturation text)."""
    c = replace(cfg, spec=spread(cfg.spec, VERIFY_SEED), per_trial=n)
    rows = fly_trial(pool, c, trial_spec(c, base, mult))
    rmse = max(flight_value(r, "rmse") for r in rows)
    sat = max(flight_value(r, "saturation") for r in rows)
    crashed = sum(flight_value(r, "crashes") for r in rows)
    false = sum(false_detection(r) for r in rows)
    ok = all(flight_ok(r, strict) for r in rows)
    return ok, (f"verify on {n} flights (seed {VERIFY_SEED}): worst RMSE {rmse * 100:.3g} cm, "
                f"saturated {sat * 100:.3g} %, {crashed:.0f} crashed, {false} false detections")


def grid(k: int) -> list[tuple[float, float]]:
    """--verify-grid: k x k (mass, inertia) scales spanning the uncertainty's box, corners
    included (the study's flights draw only mass and inertia: this box is all they vary)."""
    mass, inertia = [0.9, 1.1], INERTIA["uniform"]
    at = [i / (k - 1) for i in range(k)] if k > 1 else [0.5]
    return [(mass[0] + a * (mass[1] - mass[0]), inertia[0] + b * (inertia[1] - inertia[0]))
            for a in at for b in at]


def verify_grid(pool, cfg, base, mult: dict, k: int, strict: bool = False) -> tuple[bool, str]:
    """`--verify-grid`: the set on the k x k grid's flights, one constant SPEC each: (all
    within the target and none crashed, the worst point)."""
    worst = (-1.0, 0.0, 0.0, 0.0, "")
    ok, false = True, 0
    for m, j in grid(k):
        c = replace(cfg, spec=with_inputs(cfg.spec, mass_scale=m, inertia_scale=j), per_trial=1)
        row = fly_trial(pool, c, trial_spec(c, base, mult))[0]
        rmse, sat = flight_value(row, "rmse"), flight_value(row, "saturation")
        ok = ok and flight_ok(row, strict)
        false += false_detection(row)
        if rmse > worst[0]:
            worst = (rmse, sat, m, j, row["outcome"])
    rmse, sat, m, j, outcome = worst
    return ok, (f"verify on the {k} x {k} mass x inertia grid: worst RMSE {rmse * 100:.3g} cm "
                f"at mass {m:.3g}, inertia {j:.3g} ({outcome}, saturated {sat * 100:.3g} %); "
                f"{false} false detections")


def judge_only(path: Path, n: int, workers: int, cap: bool) -> None:
    """--judge-only: the best.json of a finished study (--integral ratio) and px4_250hz."""
    best = json.loads(path.read_text())
    cfg = parse_tune(tune_doc(n, 0, integral="ratio",
                              max_bandwidth=delay_bandwidth() if cap else None),
                     "tune_250hz", Path("."))
    base = resolve_base(cfg)
    hand = parse_tune(tune_doc(n, 0, "px4_250hz", "scales"), "px4_250hz", Path("."))
    pool = LocalPool(workers)
    try:
        mult = multipliers(cfg, base, best["params"])
        print(f"tuned ({path}): {judge(pool, cfg, base, mult, n)}")
        print(f"px4_250hz: {judge(pool, hand, resolve_base(hand), {}, n)}")
    finally:
        pool.close()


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
    ap.add_argument("--integral", choices=("rate", "ratio", "ratio-uniform"), default="rate",
                    help="tune.physical's integral: a rate w_i in [1e-4, 10|30] 1/s, "
                         "integral_ratio w_i / w in [1e-4, 3] (log), or in [0, 2] (uniform)")
    ap.add_argument("--saturation-limit", type=float, default=None,
                    help="objective.constraints: every flight's saturated fraction at most "
                         "this (TPE: feasible trials first)")
    ap.add_argument("--cap-bandwidth", action="store_true",
                    help="every group's bandwidth at most 1 / (motor lag + delay + half a "
                         "step), 33 rad/s here (the attitude's bound is 300 without it)")
    ap.add_argument("--stop-at-target", action="store_true",
                    help="stop at the first trial whose every flight is within 1 cm worst "
                         "RMSE and under 1 %% saturation")
    ap.add_argument("--verify", type=int, default=0, metavar="N",
                    help="a trial meeting the target counts only if it also meets it on N "
                         "more flights (seed 3); else the study goes on")
    ap.add_argument("--verify-grid", type=int, default=0, metavar="K",
                    help="and on a K x K grid of mass x inertia scales over the spread, "
                         "corners included (after --verify passes)")
    ap.add_argument("--no-false-detections", action="store_true",
                    help="a flight whose failure detector names a rotor that did not fail "
                         "counts 1 cm more (objective.penalty false_detections), and the "
                         "target (study, --verify, --verify-grid) needs none")
    ap.add_argument("--inertia-corners", action="store_true",
                    help="the study's flights at inertia 1.2 and 0.8 of nominal (the spread's "
                         "ends; verify and judge flights keep the spread)")
    ap.add_argument("--judge", type=int, default=20,
                    help="then fly the best set and px4_250hz on this many other flights")
    ap.add_argument("--judge-only", metavar="BEST_JSON",
                    help="only judge a finished study's DIR/best.json (--integral ratio)")
    ap.add_argument("--out", default="tune250")
    a = ap.parse_args()
    if a.judge_only:
        judge_only(Path(a.judge_only), a.judge, a.workers, a.cap_bandwidth)
        return
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    t0, c0 = time.perf_counter(), os.times()
    cfg = parse_tune(tune_doc(a.per_trial, a.seed, "paper", a.space, a.sampler,
                              a.saturation_weight, a.integral, a.saturation_limit,
                              delay_bandwidth() if a.cap_bandwidth else None,
                              a.inertia_corners, FALSE_WEIGHT if a.no_false_detections else 0.0),
                     "tune_250hz", Path("."))
    base = resolve_base(cfg)
    study = open_study(open_storage(default_url(out)), cfg.study, ["minimize"],
                       make_sampler(a.sampler, a.seed, 1, bool(cfg.constraints)))
    pool = LocalPool(a.workers)
    found = None
    strict = a.no_false_detections
    try:
        while time.perf_counter() - t0 < a.minutes * 60.0:
            run_study(study, cfg, base, pool, complete_trials(study) + 1)
            t = study.get_trials(deepcopy=False)[-1]  # study.trials copies them all
            b = chosen(study)
            now = time.perf_counter() - t0
            w = t.user_attrs["worst"]
            print(f"trial {t.number}: {t.value:.4g} (worst RMSE {w['rmse']:.4g} m, saturated "
                  f"{w['saturation'] * 100:.3g} %); best {b.value:.4g} (trial {b.number}); "
                  f"{now:.0f} s; load {os.getloadavg()[0]:.1f}", flush=True)
            if (found is None and w["rmse"] < TARGET_RMSE and w["saturation"] < TARGET_SAT
                    and not (strict and w.get("false_detections", 0.0))):
                if a.verify or a.verify_grid:
                    mult_t = multipliers(cfg, base, dict(t.params))
                    ok, checks = True, []
                    if a.verify:
                        ok, line = verify(pool, cfg, base, mult_t, a.verify, strict)
                        checks.append(line)
                    if ok and a.verify_grid:
                        ok, line = verify_grid(pool, cfg, base, mult_t, a.verify_grid, strict)
                        checks.append(line)
                    text = "; ".join(checks)
                    print(f"trial {t.number} meets the target on its flights; {text}: "
                          f"{'passed' if ok else 'failed'}; "
                          f"{time.perf_counter() - t0:.0f} s", flush=True)
                    if not ok:
                        continue
                    now = time.perf_counter() - t0
                found = (t.number, now)
                print(f"target met by trial {t.number} at {now:.0f} s", flush=True)
                if a.stop_at_target:
                    break
        wall = time.perf_counter() - t0
        # the result: the (verified) trial that met the target, else the study's best
        best = study.get_trials(deepcopy=False)[found[0]] if found else chosen(study)
        # the start (enqueued)
        first = next(t for t in study.get_trials(deepcopy=False) if t.value is not None)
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
        if a.judge:
            print(f"  tuned:     {judge(pool, cfg, base, mult, a.judge)}")
            print(f"  px4_250hz: {judge(pool, hand, hb, {}, a.judge)}")
    finally:
        pool.close()
    c1 = os.times()
    cpu = (c1.children_user + c1.children_system + c1.user + c1.system
           - c0.children_user - c0.children_system - c0.user - c0.system)
    print(f"study wall {wall:.0f} s; total wall {time.perf_counter() - t0:.0f} s, CPU {cpu:.0f} s "
          f"(driver and workers); load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
