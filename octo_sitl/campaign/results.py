"""A campaign's folder: results.csv (one row per flight, appended as each flight ends),
campaign.json (the SPEC and flight count it belongs to), summary.json and the plots.

results.csv: the `runner.COLUMNS`, numbers with 17 significant digits (round-trip exact, so
that engines can be compared row by row), NaN for a value that does not apply. A row is
written and flushed as its flight ends; an interrupted write leaves at most a partial last
line, which the next run drops. A rerun into the same folder with the same SPEC flies only
the flights that have no row.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl.campaign.runner import COLUMNS, OUTCOMES
from octo_sitl.errors import ConfigError

RESULTS = "results.csv"
CAMPAIGN = "campaign.json"
SUMMARY = "summary.json"


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float | np.floating):
        return "nan" if math.isnan(v) else f"{float(v):.17g}"
    return str(v).replace("\n", " ")


def claim_folder(out: Path, spec_doc: dict, flights: int) -> None:
    """Create `out` for this campaign, or check that it holds the same SPEC."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{out}: cannot create the campaign folder: {e.strerror}") from None
    meta = out / CAMPAIGN
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"{meta}: unreadable; use a new --out") from None
        if old.get("spec") != spec_doc:
            raise ConfigError(f"{out} holds a campaign with another SPEC; use a new --out")
    meta.write_text(json.dumps({"spec": spec_doc, "flights": flights}, indent=2) + "\n")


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


class ResultsWriter:
    """Appends rows to results.csv, one flushed line per flight."""

    def __init__(self, out: Path) -> None:
        path = out / RESULTS
        new = not path.exists() or path.stat().st_size == 0
        self._f = open(path, "a", newline="")
        self._w = csv.writer(self._f)
        if new:
            self._w.writerow(COLUMNS)
            self._f.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow([_cell(row.get(c, "")) for c in COLUMNS])
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def summarize(rows: list[dict[str, str]], flights: int, wall_s: float,
              flown: int) -> dict[str, Any]:
    """summary.json: counts over every row in the folder, speed of this run."""
    counts = Counter(r["outcome"] for r in rows)
    failed = counts.get("error", 0)
    return {
        "flights": flights,
        "completed": len(rows) - failed,
        "failed": failed,
        "missing": max(0, flights - len(rows)),
        "flown_this_run": flown,
        "wall_s": wall_s,
        "flights_per_s": flown / wall_s if wall_s > 0 else None,
        "outcomes": {k: counts.get(k, 0) for k in OUTCOMES},
    }


def _floats(rows: list[dict[str, str]], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows])


def write_plots(out: Path, rows: list[dict[str, str]], varying: list[str]) -> list[Path]:
    """Crash rate against each varying numeric input (binned), and the outcomes over the
    first two varying numeric inputs. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r["outcome"] != "error"]
    numeric = []
    for k in varying:
        try:
            v = _floats(rows, k)
        except ValueError:
            continue
        if len(np.unique(v)) > 1:
            numeric.append(k)
    paths = []
    if not rows:
        return paths
    bad = np.array([r["outcome"] in ("crash", "flip") for r in rows])
    for k in numeric:
        v = _floats(rows, k)
        edges = np.unique(np.quantile(v, np.linspace(0, 1, min(10, len(v)) + 1)))
        if len(edges) < 2:
            continue
        idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, len(edges) - 2)
        mid = 0.5 * (edges[:-1] + edges[1:])
        rate = [bad[idx == i].mean() if np.any(idx == i) else np.nan for i in range(len(mid))]
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(mid, 100 * np.array(rate), "o-")
        ax.set_xlabel(k)
        ax.set_ylabel("crash or flip, % of flights")
        ax.set_title(f"crash rate against {k} ({len(rows)} flights)")
        ax.grid(True)
        p = out / f"crash_rate_vs_{k}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    if len(numeric) >= 2:
        a, b = numeric[0], numeric[1]
        for pair in (("disturbance_amplitude_N_m", "failure_time_s"),):
            if all(k in numeric for k in pair):
                a, b = pair
        fig, ax = plt.subplots(figsize=(6, 5))
        outcomes = np.array([r["outcome"] for r in rows])
        for name, color in zip(OUTCOMES[:-1], ("tab:green", "tab:orange", "tab:purple",
                                                "tab:red"), strict=True):
            sel = outcomes == name
            if np.any(sel):
                ax.scatter(_floats(rows, a)[sel], _floats(rows, b)[sel], s=12, c=color,
                           label=f"{name} ({sel.sum()})")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.legend()
        ax.set_title("outcome of each flight")
        p = out / "outcomes.png"
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths
