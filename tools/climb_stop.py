"""How fast a ~2 m/s climb stops, from a plant truth log (log.csv of `octo-sitl plant` or
`octo-sitl px4`, as tools/mavsdk_examples.py keeps them per example):

    python tools/climb_stop.py RUN/offboard_velocity_ned/px4/px4/log.csv

prints, from the last sample at >= 1.9 m/s climb to the first at <= 0.05 m/s, the time and
the height gained, the top and the final height (plant truth, m above the start)."""

from __future__ import annotations

import csv
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) != 1 or not Path(argv[0]).is_file():
        print("usage: climb_stop.py LOG_CSV", file=sys.stderr)
        return 2
    with open(argv[0], newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        t = [float(r["t"]) for r in rows]
        h = [-float(r["z"]) for r in rows]
        up = [-float(r["vz"]) for r in rows]
        first = next(i for i, u in enumerate(up) if u >= 1.9)
        stop = next(i for i in range(first, len(t)) if up[i] <= 0.05)
    except (KeyError, ValueError, StopIteration):
        print("error: no t/z/vz columns or no 2 m/s climb that stops in this log",
              file=sys.stderr)
        return 2
    last = max(i for i in range(first, stop) if up[i] >= 1.9)
    print(f"climb >= 1.9 m/s until t={t[last]:.2f} s at {h[last]:.2f} m; <= 0.05 m/s "
          f"{t[stop] - t[last]:.2f} s later at {h[stop]:.2f} m (+{h[stop] - h[last]:.2f}); "
          f"top {max(h):.2f} m; final {h[-1]:.2f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
