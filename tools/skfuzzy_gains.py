"""Check a flight's logged attitude gains against an independent scikit-fuzzy evaluation.

Reads RUN/log.csv (SPEC §11 columns) and the airframe YAML's fuzzy tables (read with PyYAML,
not octo-sitl's parser), builds one `skfuzzy.control` Mamdani system per attitude axis as
SPEC §5 describes it (AND = min, clip implication, max aggregation, centroid over
[0, max of the output's terms]; inputs clipped to their universe) and evaluates it at the
logged |phi~| = |phi_ref - phi| and |p~| = |p| (roll; pitch: theta, q), the paper's inputs
with Omega_d = 0. Prints the largest |logged - skfuzzy| over the checked rows as a fraction
of each gain's range, and exits 1 when one exceeds --tol.

    python tools/skfuzzy_gains.py runs/<time> [--airframe airframe/octo_mini.yaml]

skfuzzy integrates the centroid on its universe grid: a uniform grid of --grid points plus
every term vertex (and vertex +-1e-9 of the range), so that fuzzification is exact and the
remaining error (clip-level crossings between grid points) falls as 1/grid^2.
"""

from __future__ import annotations

import argparse
import csv
import sys
import warnings
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
TERMS = ("Z", "SP", "BP")
GAINS = ("kp", "kv", "ki")
# system in the YAML -> (error column, reference column, rate column, log suffix)
AXES = {"roll": ("phi", "phi_ref", "p", "phi"), "pitch": ("theta", "theta_ref", "q", "theta")}


def _universe(points: np.ndarray, vmax: float, n: int) -> np.ndarray:
    eps = 1e-9 * vmax
    v = points.ravel()
    extra = np.clip(np.concatenate([v - eps, v, v + eps]), 0.0, vmax)
    return np.union1d(np.linspace(0.0, vmax, n), extra)


def skfuzzy_system(system: dict, rules: list[list[str]], grid: int):
    """A ControlSystemSimulation of one system of the YAML's fuzzy.systems (SPEC §5)."""
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    def terms(var: str) -> np.ndarray:
        return np.array([system[var][t] for t in TERMS], dtype=float)

    def mf(u: np.ndarray, p: np.ndarray) -> np.ndarray:
        return fuzz.trimf(u, [p[0], p[1], p[3]]) if p[1] == p[2] else fuzz.trapmf(u, p)

    variables = {}
    for var in ("error", "rate_error", *GAINS):
        t = terms(var)
        u = _universe(t, float(t.max()), grid)
        v = (ctrl.Antecedent(u, var) if var in ("error", "rate_error")
             else ctrl.Consequent(u, var, defuzzify_method="centroid"))
        for k, name in enumerate(TERMS):
            v[name] = mf(u, t[k])
        variables[var] = v
    e, r = variables["error"], variables["rate_error"]
    rule_list = [ctrl.Rule(e[TERMS[i]] & r[TERMS[j]],
                           [variables[g][rules[i][j]] for g in GAINS], and_func=np.fmin)
                 for i in range(3) for j in range(3)]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rule_list), clip_to_bounds=True,
                                        cache=False)


def read_log(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = np.array([[float(x) for x in row] for row in reader])
    return {name: rows[:, i] for i, name in enumerate(header)}


def check_log(log, fuzzy_doc: dict, rows: np.ndarray, *, grid: int = 2001,
              chunk: int = 200) -> dict[str, float]:
    """Largest |logged - skfuzzy| / range per `<gain>_<axis>` over `rows` of `log` (a mapping
    of SPEC §11 column names to arrays); `fuzzy_doc` the YAML's fuzzy section."""
    out = {}
    for system, (angle, ref, rate, suffix) in AXES.items():
        sysdoc = fuzzy_doc["systems"][system]
        sim = skfuzzy_system(sysdoc, fuzzy_doc["rules"], grid)
        e = np.abs(np.asarray(log[ref])[rows] - np.asarray(log[angle])[rows])
        r = np.abs(np.asarray(log[rate])[rows])
        # clipped to the input universes (SPEC §5; clip_to_bounds does it too)
        e = np.minimum(e, max(max(v) for v in sysdoc["error"].values()))
        r = np.minimum(r, max(max(v) for v in sysdoc["rate_error"].values()))
        reference = {g: np.empty(rows.size) for g in GAINS}
        for a in range(0, rows.size, chunk):
            with warnings.catch_warnings():  # a shorter last chunk: both inputs are replaced
                warnings.filterwarnings("ignore", "Input array is shape", UserWarning)
                sim.input["error"] = e[a:a + chunk]
                sim.input["rate_error"] = r[a:a + chunk]
            sim.compute()
            for g in GAINS:
                reference[g][a:a + chunk] = sim.output[g]
        for g in GAINS:
            span = max(max(v) for v in sysdoc[g].values())
            logged = np.asarray(log[f"{g}_{suffix}"])[rows]
            out[f"{g}_{suffix}"] = float(np.max(np.abs(logged - reference[g])) / span)
    return out


def check(run: Path, airframe: Path, *, grid: int = 2001, every: int = 1) -> dict[str, float]:
    """check_log of RUN/log.csv over every `every`-th row, tables from `airframe`."""
    doc = yaml.safe_load(airframe.read_text())["fuzzy"]
    log = read_log(run / "log.csv")
    return check_log(log, doc, np.arange(0, len(log["t"]), every), grid=grid)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="run folder with log.csv")
    ap.add_argument("--airframe", type=Path, default=ROOT / "airframe" / "octo_mini.yaml")
    ap.add_argument("--grid", type=int, default=2001, help="uniform universe points")
    ap.add_argument("--every", type=int, default=1, help="check every N-th row")
    ap.add_argument("--tol", type=float, default=1e-6, help="fraction of the gain range")
    args = ap.parse_args()
    worst = check(args.run, args.airframe, grid=args.grid, every=args.every)
    for name, v in worst.items():
        print(f"{name}: max |logged - skfuzzy| / range = {v:.3g}")
    top = max(worst.values())
    print(f"max over roll and pitch: {top:.3g} ({'within' if top <= args.tol else 'above'} "
          f"{args.tol:g})")
    return 0 if top <= args.tol else 1


if __name__ == "__main__":
    sys.exit(main())
