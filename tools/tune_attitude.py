"""Benchmark (issue 16): the attitude-level companion's navigation/altitude set tuned over the
PX4 model in process, then flown through real PX4 against px4_attitude.

    python tools/tune_attitude.py [--trials 30] [--workers 2] [--out DIR] [--systems xy]
                                  [--px4-build DIR] [--latency 0.02] [--repeat 1]

1. An Optuna study (TPE multivariate, seed 0, DIR/study.db: rerun to resume) tunes
   multipliers in [0.5, 2] (log-uniform) on px4_attitude's kp, kv, ki factors of `--systems`
   (default x, y, z; the model has no PX4 take-off or land detector, so z tuned on it may
   land worse through real PX4: `--systems xy` keeps px4_attitude's z); trial 0
   is px4_attitude itself. Each trial flies the paper's scenario in process over the PX4 model
   (`sim/over_px4.py`: the companion's navigation and altitude layers with the acceleration
   feedforward, PX4 v1.15's attitude and rate control with the airframe file's MC_* values,
   250 Hz telemetry, the plant's 20 ms motor lag) with 0 and `--latency` s of extra setpoint
   latency, clean. Value: the worst per-axis truth RMSE over the two flights (m), plus 1 per
   crash, per tilt-limit engagement and for motors at 0/1 in >= 1 % of the steps.
2. DIR/airframe.yaml: the airframe with the best set added as `px4_attitude_tuned` (layer
   attitude).
3. With `--px4-build`: `octo-sitl stack --autopilot px4 --no-noise --extra-latency LATENCY`
   through real PX4 (an instance locked by mavlink_tests/real_px4.px4_instance) with each set,
   and prints the plant-truth RMSE per axis from each run's metrics.json; `--repeat N` flies
   each set N times, alternating (the landing through PX4 varies from run to run). A rerun
   with the same DIR resumes the finished study and only flies the stacks again.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.fuzzy import OUTPUTS, SYSTEMS
from octo_sitl.control.gain_sets import apply_gain_set, load_gain_sets
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.over_px4 import OverPx4Config, fly_over_px4
from octo_sitl.tune.result import _set_text
from octo_sitl.tune.storage import complete_trials
from octo_sitl.vehicle.airframe import DEFAULT_AIRFRAME

REPO = Path(__file__).resolve().parents[1]
BASE, TUNED = "px4_attitude", "px4_attitude_tuned"


def scale_of(mult: dict[str, float]) -> np.ndarray:
    """px4_attitude's (6, 3) factors times the multipliers."""
    scale = np.array(load_gain_sets(load_airframe())[BASE].scale, dtype=float)
    for key, m in mult.items():
        s, o = key.split(".")
        scale[SYSTEMS.index(s), OUTPUTS.index(o)] *= m
    return scale


def flight(args: tuple[dict[str, float], float]) -> tuple[list[float], float, int, bool]:
    """(truth RMSE x, y, z in m, saturated fraction, tilt-limit switches, crashed)."""
    mult, latency = args
    af = load_airframe()
    gs = load_gain_sets(af)[BASE]
    gs = replace(gs, scale=scale_of(mult))
    r = fly_over_px4(apply_gain_set(af, gs), load_scenario(),
                     OverPx4Config(extra_latency=latency))
    return ([float(v) for v in r.rmse], float(r.saturated), r.tilt_limit_switches(),
            r.crash_time is not None)


def value(results) -> float:
    v = 0.0
    for rmse, *_ in results:
        v = max(v, max(rmse) if all(math.isfinite(x) for x in rmse) else 10.0)
    return v + sum(float(c) + float(s > 0) + float(sat >= 0.01) for _, sat, s, c in results)


def write_airframe(out: Path, mult: dict[str, float], text: str) -> Path:
    src = DEFAULT_AIRFRAME.read_text(encoding="utf-8")
    gs = load_gain_sets(load_airframe())[BASE]
    scale = scale_of(mult)
    doc = {"description": text, "control_rate_hz": float(gs.control_rate),
           "motor_time_constant_s": float(gs.motor_time_constant),
           "attitude_rate_input": gs.attitude_rate_input, "layer": "attitude",
           "scale": {s: {o: float(f"{scale[i, j]:.6g}") for j, o in enumerate(OUTPUTS)}
                     for i, s in enumerate(SYSTEMS)}}
    block = "".join(f"  {line}\n" for line in _set_text(TUNED, doc).splitlines())
    path = out / "airframe.yaml"
    path.write_text(src.rstrip("\n") + "\n" + block, encoding="utf-8")
    if TUNED not in load_gain_sets(load_airframe(path)):
        raise RuntimeError(f"{path}: {TUNED} did not load back")
    return path


def through_px4(build: str, airframe: Path, name: str, run: Path, latency: float) -> str:
    sys.path.insert(0, str(REPO / "mavlink_tests"))
    from real_px4 import px4_instance

    t0 = time.perf_counter()
    with px4_instance() as n:
        res = subprocess.run(
            [sys.executable, "-m", "octo_sitl.cli", "stack", "--autopilot", "px4",
             "--px4-build", build, "--instance", str(n), "--no-noise", "--no-figures",
             "--extra-latency", str(latency), "--airframe", str(airframe), "--gain-set", name,
             "--out", str(run)], capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        return f"exit {res.returncode}: {(res.stderr or res.stdout).strip().splitlines()[-1:]}"
    m = json.loads((run / "metrics.json").read_text())
    rmse = m["rmse_m"]
    sat = 100.0 * m["rotor_saturated_fraction"]
    return (f"truth RMSE x {rmse['x'] * 100:.2f}, y {rmse['y'] * 100:.2f}, "
            f"z {rmse['z'] * 100:.2f} cm (rotors saturated {sat:.2f} %); instance {n}, "
            f"{wall:.0f} s wall, {run}")


def main() -> None:
    import optuna

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="tune_attitude")
    ap.add_argument("--px4-build", metavar="DIR")
    ap.add_argument("--latency", type=float, default=0.02)
    ap.add_argument("--systems", default="xyz", help="which of x, y, z are tuned")
    ap.add_argument("--repeat", type=int, default=1, help="real-PX4 flights per set")
    a = ap.parse_args()
    params = [f"{s}.{o}" for s in "xyz" if s in a.systems for o in OUTPUTS]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name="attitude", storage=f"sqlite:///{out.resolve() / 'study.db'}",
        load_if_exists=True, direction="minimize",
        sampler=optuna.samplers.TPESampler(seed=0, n_startup_trials=5, multivariate=True))
    if not study.trials:
        study.enqueue_trial({p: 1.0 for p in params})
    t0 = time.perf_counter()
    cases = (0.0, a.latency)
    with ProcessPoolExecutor(a.workers) as pool:
        while complete_trials(study) < a.trials:
            trial = study.ask()
            mult = {p: trial.suggest_float(p, 0.5, 2.0, log=True) for p in params}
            results = list(pool.map(flight, [(mult, lat) for lat in cases]))
            v = value(results)
            trial.set_user_attr("rmse", [r[0] for r in results])
            study.tell(trial, v)
            b = study.best_trial
            cm = ", ".join(f"{x * 100:.2f}" for r in results for x in r[0])
            print(f"trial {trial.number}: {v:.4g} ({cm} cm); best {b.value:.4g} "
                  f"(trial {b.number}); {time.perf_counter() - t0:.0f} s", flush=True)
    best = study.best_trial
    base = study.trials[0]
    print(f"study: {a.trials} trials x {len(cases)} flights in {time.perf_counter() - t0:.0f} s;"
          f" worst RMSE {BASE} {base.value * 100:.2f} cm -> {best.value * 100:.2f} cm "
          f"(trial {best.number})")
    print("  multipliers on px4_attitude: " + ", ".join(f"{k} {v:.3g}" for k, v in
                                                       sorted(best.params.items())))
    for name, t in ((BASE, base), (TUNED, best)):
        for lat, rmse in zip(cases, t.user_attrs["rmse"], strict=True):
            print(f"  in process, {name}, extra latency {lat * 1e3:g} ms: RMSE x "
                  f"{rmse[0] * 100:.2f}, y {rmse[1] * 100:.2f}, z {rmse[2] * 100:.2f} cm")
    text = (f"Navigation and altitude layers tuned over the PX4 model in process "
            f"(tools/tune_attitude.py, study {out / 'study.db'}, trial {best.number}): "
            f"multipliers on px4_attitude's {'/'.join(a.systems)} factors; worst in-process "
            f"truth RMSE at 0 and {a.latency * 1e3:g} ms extra latency {best.value * 100:.2f} cm "
            f"(px4_attitude: {base.value * 100:.2f} cm).")
    path = write_airframe(out, dict(best.params), text)
    print(f"  wrote {path} (gain set {TUNED})")
    if a.px4_build:
        for i in range(a.repeat):
            for name in (BASE, TUNED):
                run = out / (f"stack-{name}" if i == 0 else f"stack-{name}-{i}")
                if (run / "metrics.json").exists():
                    continue
                print(f"  real PX4, {name}: "
                      f"{through_px4(a.px4_build, path, name, run, a.latency)}", flush=True)


if __name__ == "__main__":
    main()
