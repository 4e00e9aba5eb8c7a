"""A campaign's results: results.csv (one row per flight, appended as each flight ends) and
summary.json (the whole campaign: every run into the folder). campaign.json and the lock:
folder.py; the plots: plots.py.

results.csv: the `runner.COLUMNS`, numbers with 17 significant digits (round-trip exact, so
that engines can be compared row by row), NaN for a value that does not apply. A row is
written and flushed as its flight ends; an interrupted write leaves at most a partial last
line, which the next run drops. A rerun into the same folder with the same SPEC flies only
the flights that have no row, and those whose row is an error (`drop_error_rows`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl.campaign.folder import CAMPAIGN, write_atomic
from octo_sitl.campaign.runner import COLUMNS, OUTCOMES
from octo_sitl.errors import ConfigError

RESULTS = "results.csv"
SUMMARY = "summary.json"
__all__ = ["CAMPAIGN", "RESULTS", "SUMMARY", "ResultsWriter", "drop_error_rows",
           "read_results", "read_summary", "summarize"]


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float | np.floating):
        return "nan" if math.isnan(v) else f"{float(v):.17g}"
    return str(v).replace("\n", " ")


def read_results(out: Path) -> list[dict[str, str]]:
    """The complete rows of results.csv (a partial last line is dropped from the file)."""
    path = out / RESULTS
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        path.write_text(text)
    rows = list(csv.DictReader(text.splitlines()))
    if rows and tuple(rows[0].keys()) != COLUMNS:
        raise ConfigError(f"{path}: columns differ from this version's; use a new --out")
    return [r for r in rows if r.get("error") is not None]


def drop_error_rows(out: Path) -> int:
    """Remove the error rows from results.csv (so that a rerun flies those flights again);
    how many there were."""
    rows = read_results(out)
    keep = [r for r in rows if r["outcome"] != "error"]
    if len(keep) == len(rows):
        return 0
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\r\n")
    w.writeheader()
    w.writerows(keep)
    write_atomic(out / RESULTS, buf.getvalue())
    return len(rows) - len(keep)


class ResultsWriter:
    """Appends rows to results.csv, one flushed line per flight (the file and its header are
    created with the first row)."""

    def __init__(self, out: Path) -> None:
        self._path = out / RESULTS
        self._f: Any = None
        self._w: Any = None

    def write(self, row: dict[str, Any]) -> None:
        if self._f is None:
            new = not self._path.exists() or self._path.stat().st_size == 0
            self._f = open(self._path, "a", newline="")  # noqa: SIM115 - closed in close()
            self._w = csv.writer(self._f)
            if new:
                self._w.writerow(COLUMNS)
        self._w.writerow([_cell(row.get(c, "")) for c in COLUMNS])
        self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


def read_summary(out: Path) -> dict[str, Any] | None:
    """summary.json as written, or None (absent or unreadable)."""
    try:
        doc = json.loads((out / SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def summarize(rows: list[dict[str, str]], flights: int,
              runs: list[dict[str, Any]]) -> dict[str, Any]:
    """summary.json: counts over every row in the folder; `runs`: each run into the folder
    that flew something (engine, address, workers as the cluster reported them, flights
    flown, wall time, how it ended); `wall_s` and `flights_per_s` over all of them."""
    counts = Counter(r["outcome"] for r in rows)
    failed = counts.get("error", 0)
    flown = sum(int(r.get("flown", 0)) for r in runs)
    wall = sum(float(r.get("wall_s", 0.0)) for r in runs)
    last = runs[-1] if runs else {}
    return {
        "flights": flights,
        "completed": len(rows) - failed,
        "failed": failed,
        "missing": max(0, flights - len(rows)),
        "outcomes": {k: counts.get(k, 0) for k in OUTCOMES},
        "flown": flown,
        "wall_s": wall,
        "flights_per_s": flown / wall if wall > 0 else None,
        "runs": runs,
        "engine": last.get("engine"),
        "address": last.get("address"),
        "workers": last.get("workers"),
    }
