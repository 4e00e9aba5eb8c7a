"""One tuning study: Optuna trials, each judged on the same campaign flights flown on the
campaign engine's local pool (one pool for the whole study, so a trial costs its flights).

Trial 0 of a new study is the base gain set itself (every multiplier 1; with tune.physical
its values read in those terms, tune/space.py), so the best trial is never worse than the base
set on the trial's flights. `trials` is the study's total: a rerun
with the same study name in the same storage continues the count (trials a killed run left
running are marked failed and flown again as new trials).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from octo_sitl.campaign.runner import check_flights
from octo_sitl.campaign.spec import CampaignSpec
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.fuzzy import OUTPUTS, RATE_INPUT_KEY, SYSTEMS, TERMS
from octo_sitl.control.gain_sets import PAPER, SECTION, load_gain_sets
from octo_sitl.errors import ConfigError
from octo_sitl.tune import space
from octo_sitl.tune.config import METRICS, TuneConfig, aggregate, with_inputs
from octo_sitl.vehicle.airframe import Airframe

PENALTY = 1e3  # a metric a flight could not give (crash, flip: graded by survival; error: 2x)
TRIAL_SET = "_tune_trial"  # the gain set name a trial's flights fly


@dataclass(frozen=True)
class Base:
    """What every trial starts from: the airframe, the base set's factors and the rates."""

    airframe: Airframe
    scale: np.ndarray  # (6, 3) factors of the base set (ones for the paper)
    outputs: np.ndarray  # (6, 3, 3, 4) unscaled output terms (the base set's replaced)
    control_rate: float  # Hz
    motor_lag: float  # s
    tilt_max_deg: float | None
    # what the base set's attitude schedulers read (fuzzy.ATTITUDE_RATE_INPUTS): the tuned set
    # keeps it, so trial 0 is the base set exactly
    attitude_rate_input: str = "rate_error"
    # tune.physical's inputs (tune/space.py): plant gains b (6,) and the unscaled tables'
    # Z-level gains (6, 3)
    plant_gain: np.ndarray | None = None
    z_level: np.ndarray | None = None


def resolve_base(cfg: TuneConfig) -> Base:
    """The airframe and the base set (ConfigError for an unknown set)."""
    airframe = load_airframe(cfg.airframe)
    sets = load_gain_sets(airframe)
    if cfg.base_gain_set == PAPER:
        scale, rate, lag, tilt = np.ones((len(SYSTEMS), len(OUTPUTS))), 10_000.0, 0.0, None
        rate_input = airframe.fuzzy.attitude_rate_input
    elif cfg.base_gain_set in sets:
        gs = sets[cfg.base_gain_set]
        if gs.layer != "actuators":
            raise ConfigError(f"base_gain_set: {gs.name!r} drives the {gs.layer} layer; the "
                              "tuner flies the in-process cascade (an actuators set)")
        scale, rate, lag = np.array(gs.scale), gs.control_rate, gs.motor_time_constant
        tilt = None if gs.tilt_max is None else math.degrees(gs.tilt_max)
        rate_input = gs.attitude_rate_input or airframe.fuzzy.attitude_rate_input
    else:
        raise ConfigError(f"base_gain_set: unknown gain set {cfg.base_gain_set!r} (choices: "
                          f"{', '.join([PAPER, *sets])})")
    if cfg.attitude_rate_input is not None:
        rate_input = cfg.attitude_rate_input
    outputs = np.array(airframe.fuzzy.outputs)
    if cfg.base_gain_set in sets:
        for s, o, t, points in sets[cfg.base_gain_set].terms:
            outputs[s, o, t] = points
    base = Base(airframe, scale, outputs,
                cfg.control_rate_hz if cfg.control_rate_hz is not None else rate,
                cfg.motor_lag_s if cfg.motor_lag_s is not None else lag, tilt, rate_input,
                space.plant_gains(airframe), space.z_level(airframe, outputs))
    check_order(cfg, base)
    return base


def check_order(cfg: TuneConfig, base: Base) -> None:
    """ConfigError when the bounds of a table's terms let its order Z < SP < BP break: the
    peak centre (b + c) / 2 of each term, times any multiplier its bounds allow, must stay
    below the next term's at its lowest."""
    tuned = {(b.system, b.output) for b in cfg.bounds if b.term is not None}
    for system, output in sorted(tuned):
        s, o = SYSTEMS.index(system), OUTPUTS.index(output)
        ranges = []
        for t, term in enumerate(TERMS):
            lo = hi = 1.0
            for b in cfg.bounds:
                if (b.system, b.output, b.term) == (system, output, term):
                    lo, hi = b.lo, b.hi
            p = base.outputs[s, o, t]
            centre = (p[1] + p[2]) / 2.0
            ranges.append((term, centre * lo, centre * hi))
        for (t1, _, hi1), (t2, lo2, _) in zip(ranges, ranges[1:], strict=False):
            if not hi1 < lo2:
                raise ConfigError(
                    f"tune.terms.{system}.{output}: the bounds break the table's order Z < SP "
                    f"< BP: {t1}'s peak centre reaches {hi1:.4g}, {t2}'s goes down to "
                    f"{lo2:.4g} (narrow the bounds)")


def gain_set_doc(base: Base, multipliers: dict[str, float], description: str) -> dict:
    """The gain_sets entry of base x multipliers ({"system.output": factor})."""
    scale = base.scale.copy()
    terms: dict[str, dict[str, dict[str, list[float]]]] = {}
    for key, m in multipliers.items():
        system, output, *term = key.split(".")
        s, o = SYSTEMS.index(system), OUTPUTS.index(output)
        if term:
            points = base.outputs[s, o, TERMS.index(term[0])] * m
            terms.setdefault(system, {}).setdefault(output, {})[term[0]] = \
                [float(f"{v:.6g}") for v in points]
        else:
            scale[s, o] *= m
    doc: dict[str, Any] = {
        "description": description,
        "control_rate_hz": float(base.control_rate),
        "motor_time_constant_s": float(base.motor_lag),
    }
    if base.tilt_max_deg is not None:
        doc["tilt_max_deg"] = float(base.tilt_max_deg)
    doc[RATE_INPUT_KEY] = base.attitude_rate_input
    doc["scale"] = {s: {o: float(f"{scale[i, j]:.6g}") for j, o in enumerate(OUTPUTS)}
                    for i, s in enumerate(SYSTEMS)}
    if terms:
        doc["terms"] = terms
    return doc


def multipliers(cfg: TuneConfig, base: Base, params: dict[str, float]) -> dict[str, float]:
    """A trial's Optuna params as gain_set_doc multipliers: scales and terms as they are,
    tune.physical's groups turned into their systems' kp/kv/ki multipliers."""
    out = {b.param: params[b.param] for b in cfg.bounds}
    if cfg.physical:
        out.update(space.multipliers(cfg.physical, base.plant_gain, base.z_level, base.scale,
                                     params))
    return out


def start_params(cfg: TuneConfig, base: Base) -> dict[str, float]:
    """Trial 0's params: the base set (multipliers 1; tune.physical: space.start_point)."""
    out = {b.param: 1.0 for b in cfg.bounds}
    if cfg.physical:
        out.update(space.start_point(cfg.physical, base.plant_gain, base.z_level, base.scale))
    return out


def suggest(trial, cfg: TuneConfig) -> dict[str, float]:
    """Every parameter of the study, log-uniform in its bounds (uniform when they start at 0:
    tune.physical's integral_ratio, where 0 is no integral)."""
    return {k: trial.suggest_float(k, lo, hi, log=lo > 0.0)
            for k, (lo, hi) in cfg.params.items()}


def trial_spec(cfg: TuneConfig, base: Base, multipliers: dict[str, float]) -> CampaignSpec:
    """The campaign SPEC a trial's flights fly: the configured flights at the tuned rate and
    lag, every flight on the trial's gain set (through CampaignSpec.overrides)."""
    import yaml

    doc = dict(base.airframe.document)
    doc[SECTION] = {**(doc.get(SECTION) or {}),
                    TRIAL_SET: gain_set_doc(base, multipliers, "a tuning trial")}
    spec = with_inputs(cfg.spec, control_rate_hz=float(base.control_rate),
                       motor_lag_s=float(base.motor_lag), gain_set=TRIAL_SET,
                       controller="fuzzy")
    from dataclasses import replace

    return replace(spec, overrides={"airframe_text": yaml.safe_dump(doc, sort_keys=False),
                                    "extra_delay_steps": cfg.extra_delay_steps,
                                    "step_metrics": True})


def failed_value(row: dict[str, Any]) -> float:
    """What a crash, flip or error row counts for every metric but crashes: its log ends
    early, so its RMSE and saturation would flatter it. A crash or flip at sim time t counts
    PENALTY (1 + 1 / (1 + t)), in (PENALTY, 2 PENALTY]: worse than any flight that lands,
    and a trial that stays up longer ranks better (a slope for the sampler across the cliff);
    an error row 2 PENALTY."""
    if row["outcome"] == "error":
        return 2.0 * PENALTY
    t = math.nan
    for k in ("crash_time_s", "flip_time_s", "sim_time_s"):
        v = row.get(k)
        if isinstance(v, int | float) and math.isfinite(v):
            t = float(v)
            break
    return PENALTY * (1.0 + 1.0 / (1.0 + max(0.0, t))) if math.isfinite(t) else 2.0 * PENALTY


def false_detection(row: dict[str, Any]) -> bool:
    """The failure detector named a rotor on a flight where none failed, another rotor than
    the one that failed, or the failed one before it failed: the controller's transients
    looked like a rotor loss (the cascade then reallocates around a good rotor and lands)."""
    named = int(row.get("detected_rotor") or 0)
    if named == 0:
        return False
    failed = int(row.get("failure_rotor") or 0)
    latency = row.get("detection_latency_s", math.nan)
    return failed == 0 or named != failed or (isinstance(latency, int | float)
                                              and latency < 0.0)


def flight_value(row: dict[str, Any], metric: str) -> float:
    """One flight's value of `metric` (lower is better) from its campaign row; a crash, flip
    or error row counts failed_value for every metric but crashes and false_detections (1)."""
    failed = row["outcome"] in ("crash", "flip", "error")
    if metric == "crashes":
        return 1.0 if failed else 0.0
    if metric == "false_detections":
        return 1.0 if failed or false_detection(row) else 0.0
    if failed:
        return failed_value(row)
    v = {"rmse": max(row["rmse_x"], row["rmse_y"], row["rmse_z"]),
         "overshoot": row.get("overshoot_pct", math.nan),
         "settling": row.get("settling_time_s", math.nan),
         "saturation": row["saturated_fraction"]}[metric]
    return float(v) if math.isfinite(v) else PENALTY


def penalised(cfg: TuneConfig, row: dict[str, Any], metric: str) -> float:
    """A flight's value of `metric` plus objective.penalty's weighted metrics (a failed
    flight: its failed_value alone)."""
    v = flight_value(row, metric)
    if row["outcome"] in ("crash", "flip", "error"):
        return v
    return v + sum(w * flight_value(row, k) for k, w in cfg.penalty)


def judge(cfg: TuneConfig, rows: list[dict[str, Any]]) -> list[float]:
    """The objective values of a trial's rows: each metric (plus objective.penalty)
    aggregated over the flights."""
    return [aggregate([penalised(cfg, r, m) for r in rows], cfg.aggregate, cfg.alpha)
            for m in cfg.metrics]


class Progress:
    """A plain line per trial on `stream`: trials done, this trial, best so far, ETA."""

    def __init__(self, total: int, stream: TextIO | None = None) -> None:
        self.total, self.stream = total, stream or sys.stderr
        self.last = time.monotonic()
        self.walls: list[float] = []

    def trial(self, number: int, done: int, values: list[float], best: str) -> None:
        now = time.monotonic()
        self.walls.append(now - self.last)
        self.last = now
        # The median of the last 5 trials' walls (the first one compiles the kernels).
        per = float(np.median(self.walls[-5:]))
        eta = per * max(0, self.total - done)
        vals = ", ".join(f"{v:.4g}" for v in values)
        line = (f"tune: trial {number} done ({done}/{self.total}): [{vals}]; best {best}; "
                f"{per:.1f} s/trial, ETA {eta:.0f} s")
        tty = getattr(self.stream, "isatty", lambda: False)()
        # On a terminal one line rewritten in place; elsewhere a plain line per trial.
        self.stream.write(f"\r\x1b[K{line}" if tty else f"{line}\n")
        self.stream.flush()
        self.open_line = tty

    def close(self) -> None:
        if getattr(self, "open_line", False):
            self.stream.write("\n")
            self.stream.flush()


def fly_trial(pool, cfg: TuneConfig, spec: CampaignSpec) -> list[dict[str, Any]]:
    """Fly the trial's flights 0..per_trial-1 on `pool`; the rows in flight order."""
    rows: list[dict[str, Any]] = []
    pool.run(spec.payload(), range(cfg.per_trial), rows.append)
    return sorted(rows, key=lambda r: r["flight"])


def check(cfg: TuneConfig, base: Base) -> None:
    """Refuse (ConfigError) flights that cannot fly, before anything is written."""
    check_flights(trial_spec(cfg, base, {}), cfg.per_trial)


def run_study(study, cfg: TuneConfig, base: Base, pool, trials: int,
              progress: Progress | None = None,
              on_trial: Callable[[Any], None] | None = None) -> int:
    """Run trials on `study` until it holds `trials` complete ones; the number flown."""
    import optuna

    from octo_sitl.tune.storage import complete_trials, fail_stale

    fail_stale(study)
    # not study.trials: that deep-copies every trial (about 1 s at 2,000 trials)
    if not study.get_trials(deepcopy=False):
        study.enqueue_trial(start_params(cfg, base))
    flown = 0
    while complete_trials(study) < trials:
        trial = study.ask()
        mult = multipliers(cfg, base, suggest(trial, cfg))
        rows = fly_trial(pool, cfg, trial_spec(cfg, base, mult))
        values = judge(cfg, rows)
        trial.set_user_attr("outcomes", [r["outcome"] for r in rows])
        # Each metric's worst over the flights (unpenalised), to read a trial on its own terms.
        worst = {m: max(flight_value(r, m) for r in rows) for m in METRICS}
        trial.set_user_attr("worst", worst)
        if cfg.constraints:  # <= 0 feasible: the sampler ranks feasible trials first
            over = [worst[m] - lim for m, lim in cfg.constraints]
            trial.set_user_attr("constraints", over)  # chosen(); Optuna < 5 (storage.py)
            if hasattr(trial, "set_constraint"):  # Optuna >= 5
                for (m, _), v in zip(cfg.constraints, over, strict=True):
                    trial.set_constraint(m, v)
        study.tell(trial, values if len(values) > 1 else values[0],
                   state=optuna.trial.TrialState.COMPLETE)
        flown += 1
        if progress is not None:
            progress.trial(trial.number, complete_trials(study), values, best_text(study))
        if on_trial is not None:
            on_trial(trial)
    return flown


def violation(trial) -> float:
    """How far a trial is over its objective.constraints (0: feasible or none)."""
    return float(sum(max(0.0, c) for c in trial.user_attrs.get("constraints", [])))


def best_text(study) -> str:
    """The best so far as text: trial and values (the Pareto front's size when several)."""
    if len(study.directions) > 1:
        return f"Pareto front of {len(study.best_trials)} trials"
    b = chosen(study)
    over = violation(b)
    return f"{b.value:.4g} (trial {b.number}" + (f", {over:.3g} over its constraints)"
                                                  if over else ")")


def chosen(study):
    """The trial written as the result: the best, or on a Pareto front the one with the
    lowest first objective. With objective.constraints the feasible trials come first
    (none feasible: the least violation, then the value)."""
    import optuna

    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if len(study.directions) > 1:
        front = study.best_trials  # Optuna's front: feasible trials only when constrained
        pool = front or done
        return min(pool, key=lambda t: (violation(t), t.values[0], t.number))
    return min(done, key=lambda t: (violation(t), t.value, t.number))
