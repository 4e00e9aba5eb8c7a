"""Benchmark the jitted Mamdani scheduler against scikit-fuzzy (paper Sec. 4; SPEC §5).

Evaluates one system's (kp, kv, ki) for the same N random inputs with
  * ours: `octo_sitl.control.fuzzy.schedule` called from a jitted loop (as the controller
    does), after warm-up; also through the Python `FuzzyTables.evaluate` wrapper;
  * scikit-fuzzy: one `ControlSystemSimulation` with the nine Table 1 rules and three outputs,
    one input at a time (and, for information, its vectorised array mode).
The numba compile time is reported separately; by default the kernels are compiled afresh in a
temporary cache directory (`--use-cache` loads the on-disk cache instead).

Run: .venv/bin/python tools/bench_fuzzy.py [--system roll] [-n 1000]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="roll", help="x, y, z, roll, pitch or yaw (default roll)")
    ap.add_argument("-n", type=int, default=1000, help="number of random inputs (default 1000)")
    ap.add_argument("--grid", type=int, default=1001,
                    help="scikit-fuzzy universe points (plus the term vertices; default 1001)")
    ap.add_argument("--airframe", default=str(ROOT / "airframe" / "octo_mini.yaml"))
    ap.add_argument("--use-cache", action="store_true",
                    help="use numba's on-disk cache instead of timing a fresh compile")
    ap.add_argument("--seed", type=int, default=0)
    return ap.parse_args()


def main() -> int:
    args = _parse_args()
    if args.use_cache:
        return _bench(args)
    # Must precede the numba import: a fresh cache directory forces a real compile.
    cache_dir = tempfile.mkdtemp(prefix="bench_fuzzy_numba_")
    os.environ["NUMBA_CACHE_DIR"] = cache_dir
    try:
        return _bench(args)
    finally:
        shutil.rmtree(cache_dir, ignore_errors=True)


def _bench(args: argparse.Namespace) -> int:
    """Run the benchmark and print the report."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))

    import numba
    import numpy as np
    import yaml

    from octo_sitl.control.fuzzy import OUTPUTS, SYSTEMS, TERMS, parse_fuzzy, schedule

    with open(args.airframe) as f:
        ft = parse_fuzzy(yaml.safe_load(f)["fuzzy"], args.airframe)
    s = ft.system_index(args.system)
    name = SYSTEMS[s]
    rng = np.random.default_rng(args.seed)
    n = args.n
    e = rng.uniform(0.0, 1.1 * ft.input_max[s, 0], n)
    r = rng.uniform(0.0, 1.1 * ft.input_max[s, 1], n)

    @numba.njit
    def loop(inputs_s: Any, outputs_s: Any, rules: Any, imax: Any, e: Any, r: Any,
             out: Any) -> None:
        for k in range(e.shape[0]):
            schedule(inputs_s, outputs_s, rules, imax, e[k], r[k], out[k])

    args_s = (ft.inputs[s], ft.outputs[s], ft.rules, ft.input_max[s])
    out1 = np.empty(3)
    t0 = time.perf_counter()
    schedule(*args_s, 0.0, 0.0, out1)
    t_kernel = time.perf_counter() - t0
    ours = np.empty((n, 3))
    t0 = time.perf_counter()
    loop(*args_s, e[:1], r[:1], ours[:1])
    t_loop = time.perf_counter() - t0

    best = float("inf")
    for _ in range(7):
        t0 = time.perf_counter()
        loop(*args_s, e, r, ours)
        best = min(best, time.perf_counter() - t0)
    t_ours = best / n

    t0 = time.perf_counter()
    for k in range(n):
        ft.evaluate(s, e[k], r[k])
    t_py = (time.perf_counter() - t0) / n

    # scikit-fuzzy reference.
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    def universe(terms: Any, vmax: float) -> Any:
        v = terms.ravel()
        pts = np.clip(np.concatenate([v - 1e-9 * vmax, v, v + 1e-9 * vmax]), 0.0, vmax)
        return np.union1d(np.linspace(0.0, vmax, args.grid), pts)

    def mf(u: Any, p: Any) -> Any:
        return fuzz.trimf(u, [p[0], p[1], p[3]]) if p[1] == p[2] else fuzz.trapmf(u, p)

    def build() -> Any:
        a = ctrl.Antecedent(universe(ft.inputs[s, 0], ft.input_max[s, 0]), "error")
        b = ctrl.Antecedent(universe(ft.inputs[s, 1], ft.input_max[s, 1]), "rate_error")
        outs = [ctrl.Consequent(universe(ft.outputs[s, o], ft.output_max[s, o]), OUTPUTS[o],
                                defuzzify_method="centroid") for o in range(3)]
        for var, terms in [(a, ft.inputs[s, 0]), (b, ft.inputs[s, 1])] + [
            (outs[o], ft.outputs[s, o]) for o in range(3)
        ]:
            for t, tname in enumerate(TERMS):
                var[tname] = mf(var.universe, terms[t])
        rules = [ctrl.Rule(a[TERMS[i]] & b[TERMS[j]], [o[TERMS[ft.rules[i, j]]] for o in outs])
                 for i in range(3) for j in range(3)]
        return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False)

    sim = build()
    ref = np.empty((n, 3))
    t0 = time.perf_counter()
    for k in range(n):
        sim.input["error"] = e[k]
        sim.input["rate_error"] = r[k]
        sim.compute()
        ref[k] = [sim.output[o] for o in OUTPUTS]
    t_sk = (time.perf_counter() - t0) / n

    sim_arr = build()
    t0 = time.perf_counter()
    sim_arr.input["error"] = e
    sim_arr.input["rate_error"] = r
    sim_arr.compute()
    t_sk_arr = (time.perf_counter() - t0) / n
    ref_arr = np.stack([np.asarray(sim_arr.output[o]) for o in OUTPUTS], axis=1)

    dev = np.abs(ours - ref).max(axis=0) / ft.output_max[s]
    dev_arr = np.abs(ours - ref_arr).max(axis=0) / ft.output_max[s]
    print(f"system {name}: {n} random inputs (|error| up to {1.1 * ft.input_max[s, 0]:.4g}, "
          f"|rate error| up to {1.1 * ft.input_max[s, 1]:.4g}); one evaluation = kp, kv, ki")
    cache = "numba on-disk cache" if args.use_cache else "fresh compile"
    print(f"JIT ({cache}): schedule {t_kernel:.3f} s, benchmark loop {t_loop:.3f} s")
    print(f"ours, jitted loop        : {t_ours * 1e6:10.3f} us / evaluation")
    print(f"ours, FuzzyTables.evaluate: {t_py * 1e6:9.3f} us / evaluation (Python call)")
    print(f"skfuzzy ControlSystemSimulation, scalar: {t_sk * 1e3:8.3f} ms / evaluation "
          f"(universe {args.grid} points + vertices)")
    print(f"skfuzzy ControlSystemSimulation, array : {t_sk_arr * 1e3:8.3f} ms / evaluation")
    print(f"speed-up, jitted vs skfuzzy scalar: {t_sk / t_ours:10.0f}x  (goal >= 200x)")
    print(f"speed-up, jitted vs skfuzzy array : {t_sk_arr / t_ours:10.0f}x")
    print(f"speed-up, Python evaluate vs skfuzzy scalar: {t_sk / t_py:6.0f}x")
    print(f"max |ours - skfuzzy| / output range (kp, kv, ki): scalar "
          f"{', '.join(f'{v:.2e}' for v in dev)}; array {', '.join(f'{v:.2e}' for v in dev_arr)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
