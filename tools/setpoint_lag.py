"""How late the companion's motor commands were applied in an actuator-level `stack` run.

For every plant step of the flight, the companion row whose motor controls equal the controls
the plant applied (its log's c1..c8, within 1e-4) tells which sample the command answered; the
lag is the step's time minus that sample's time (0 in lockstep; 4-8 ms in real time on a quiet
host). Prints the distribution, and per 2 s of the scenario the lag and the rotor saturation.

    .venv/bin/python tools/setpoint_lag.py RUN_FOLDER   # runs/stack-<time>
"""

from __future__ import annotations

import json
import sys
from bisect import bisect_right
from pathlib import Path

import numpy as np

from octo_sitl.actuators import ActuatorMap
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.log import FlightLog


def lags(run: Path) -> tuple[np.ndarray, np.ndarray, FlightLog]:
    """(step times on the companion's clock, lags in s, the companion's log); NaN lag where
    no companion row matches."""
    comp = FlightLog.read_csv(run / "companion" / "log.csv")
    plant = FlightLog.read_csv(run / "plant" / "log.csv")
    t0 = json.loads((run / "companion" / "metrics.json").read_text())["run"]["start_time_usec"]
    amap = ActuatorMap.from_airframe(load_airframe(None))
    w = np.column_stack([comp[f"w{k}"] for k in range(1, 9)])
    controls = np.array([amap.controls(row) for row in w])
    tc = comp["t"]
    applied = np.column_stack([plant[f"c{k}"] for k in range(1, 9)])
    tp = (plant["time_usec"] - t0) * 1e-6
    keep = (tp >= 0.1) & (tp <= tc[-1])
    out = []
    for i in np.flatnonzero(keep):
        hi = bisect_right(tc, tp[i] + 1e-6)
        lo = max(0, hi - 100)
        dist = np.abs(controls[lo:hi] - applied[i]).max(axis=1)
        k = int(np.argmin(dist))
        out.append(tp[i] - tc[lo + k] if dist[k] < 1e-4 else np.nan)
    return tp[keep], np.array(out), comp


def main() -> int:
    if len(sys.argv) != 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__.strip(), file=sys.stderr)
        return 0 if sys.argv[1:] in (["-h"], ["--help"]) else 2
    run = Path(sys.argv[1])
    if not (run / "companion" / "log.csv").is_file():
        print(f"setpoint_lag: {run} is not a stack run folder (no companion/log.csv)",
              file=sys.stderr)
        return 2
    t, lag, comp = lags(run)
    ms = lag * 1e3
    ok = ms[np.isfinite(ms)]
    print(f"{len(ms)} steps, {len(ok)} matched; lag ms: median {np.median(ok):.1f}, p90 "
          f"{np.percentile(ok, 90):.1f}, p99 {np.percentile(ok, 99):.1f}, max {ok.max():.1f}; "
          f"steps > 8 ms late: {(ok > 8.5).sum()}, > 40 ms: {(ok > 40.5).sum()}")
    sat, tc = comp["saturated"] > 0, comp["t"]
    for s in range(0, int(tc[-1]) + 1, 2):
        m, mc = (t >= s) & (t < s + 2), (tc >= s) & (tc < s + 2)
        if not m.any() or not mc.any():
            continue
        lm = ms[m]
        print(f"t {s:2d}-{s + 2:2d} s: saturated {100 * sat[mc].mean():5.1f} % of rows, lag "
              f"p50 {np.nanmedian(lm):5.1f} p99 {np.nanpercentile(lm, 99):6.1f} max "
              f"{np.nanmax(lm):6.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
