"""Run a campaign: sample and check every flight's inputs, lock the folder, connect the
engine, fly the missing flights (and those whose row is an error), write each row as its
flight ends, then summary.json and the plots.

Order matters for a folder that stays usable: nothing is written into it before the engine is
up (a failed start leaves no campaign.json and no results.csv), rows are whole flushed lines,
and summary.json is replaced atomically at the end of every run that flew something (also
one stopped by Ctrl-C or a lost cluster), so the same command resumes."""

from __future__ import annotations

import json
import math
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TextIO

from octo_sitl.campaign import engines
from octo_sitl.campaign.folder import CampaignFolder, write_atomic
from octo_sitl.campaign.plots import write_plots
from octo_sitl.campaign.results import (
    SUMMARY,
    ResultsWriter,
    drop_error_rows,
    read_results,
    read_summary,
    summarize,
)
from octo_sitl.campaign.runner import OUTCOMES, check_flights, error_row
from octo_sitl.campaign.spec import CampaignSpec
from octo_sitl.errors import ConfigError


class FlightProgress:
    """From the start: a bar with the outcome counts on a terminal
    (`campaign  37/100 [#####.....] ok 30 degraded 5 crash 2, 2.4 flights/s, 26 s left`),
    else a plain line every `every` flights and at the end (batch logs)."""

    def __init__(self, total: int, stream: TextIO | None = None,
                 enabled: bool | None = None, every: int | None = None) -> None:
        self.total = total
        self.stream = stream or sys.stderr
        self.enabled = True if enabled is None else enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = every or max(1, math.ceil(total / 10))
        self.start = time.perf_counter()
        self.done = 0
        self.counts: Counter[str] = Counter()

    def note(self, text: str) -> None:
        """A line of its own (the start: what flies where)."""
        if self.enabled:
            lead = "\r" if self.tty else ""
            self.stream.write(f"{lead}campaign: {text}\n")
            self.stream.flush()

    def _line(self) -> str:
        el = time.perf_counter() - self.start
        rate = self.done / el if el > 0 else 0.0
        left = f"{(self.total - self.done) / rate:.0f} s" if rate > 0 else "? s"
        counts = " ".join(f"{k} {self.counts[k]}" for k in OUTCOMES if self.counts[k])
        return (f"{self.done}/{self.total} flights{', ' + counts if counts else ''}; "
                f"{rate:.2f} flights/s, {left} left")

    def show(self) -> None:
        if not self.enabled:
            return
        if self.tty:
            frac = self.done / self.total if self.total else 1.0
            bar = "#" * int(20 * frac) + "." * (20 - int(20 * frac))
            self.stream.write(f"\rcampaign [{bar}] {self._line()} ")
            self.stream.flush()
        elif self.done % self.every == 0 or self.done == self.total:
            self.stream.write(f"campaign: {self._line()}\n")
            self.stream.flush()

    def step(self, outcome: str = "ok") -> None:
        self.done += 1
        self.counts[outcome] += 1
        self.show()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


@dataclass(frozen=True)
class CampaignRun:
    """What a run did: the summary (whole campaign), the plot files, and this run's
    flights flown and wall time."""

    summary: dict
    plots: list[Path] = field(default_factory=list)
    flown: int = 0
    wall_s: float = 0.0


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def run_campaign(spec: CampaignSpec, flights: int, out: Path, *, engine: str = "local",
                 workers: int | None = None, address: str | None = None,
                 plots: bool = True, progress: bool | None = None,
                 stream: TextIO | None = None, batch: int = 1) -> CampaignRun:
    """Fly flights 0..flights-1 of `spec` into `out` (those without a row there, or whose
    row is an error). ConfigError before anything is written for a bad input or folder;
    engines.ClusterError (the folder resumable) for a cluster unreachable or lost. `batch`:
    flights a local worker flies together in the batched kernel (pool.py)."""
    if isinstance(flights, bool) or not (isinstance(flights, int) and flights >= 1):
        raise ConfigError(f"--flights must be an integer >= 1, got {flights!r}")
    if engine not in engines.ENGINES:
        raise ConfigError(f"--engine must be one of {engines.ENGINES}, got {engine!r}")
    if engine == "local" and address:
        raise ConfigError("--address is for --engine ray or dask")
    if batch != 1 and engine != "local":
        raise ConfigError("--batch is for --engine local")
    spec = spec.with_files(Path.cwd())
    check_flights(spec, flights)  # every draw, the scenario, gain sets, rates, log size
    workers = workers or engines.default_workers()
    folder = CampaignFolder(out)
    started = False

    def undo() -> None:  # a start that cannot finish leaves no folder it created
        if not started:
            folder.release(False)

    engines.ON_EXPIRE.append(undo)
    try:
        folder.check(spec)
        rows = read_results(out)
        done = {int(r["flight"]) for r in rows if r["outcome"] != "error"}
        todo = [f for f in range(flights) if f not in done]
        old = read_summary(out) or {}
        runs = old.get("runs") if isinstance(old.get("runs"), list) else []
        if not todo:
            started = True
            summary = summarize([r for r in rows if int(r["flight"]) < flights], flights, runs)
            summary["seed"] = spec.seed
            if summary != old:
                write_atomic(out / SUMMARY, json.dumps(summary, indent=2) + "\n")
            return CampaignRun(summary)
        bar = FlightProgress(len(todo), stream, progress)
        where = f" at {address}" if address else ""
        bar.note(f"{len(todo)} flights to fly ({flights - len(todo)} of {flights} done); "
                 f"starting {engine}{where}")
        start = time.perf_counter()
        eng = engines.open_engine(engine, workers, address, batch)
        try:
            info = eng.info()
            folder.claim(spec, flights)
            started = True
            drop_error_rows(out)
            bar.note(f"{engine} up: {info['workers']} workers on {info['nodes']} node(s)"
                     + ("; the flights wait for workers to join" if not info["workers"] else ""))
            bar.show()
            run = {"started": _now(), **info, "flown": 0}
            written: set[int] = set()
            writer = ResultsWriter(out)
            payload = spec.payload()

            def on_result(row: dict) -> None:
                f = int(row["flight"])
                if f in written:  # a retried task that returned twice
                    return
                if "mass_scale" not in row:
                    row = error_row(spec, f, row["error"])
                writer.write(row)
                written.add(f)
                run["flown"] += 1
                bar.step(row["outcome"])

            run["ended"] = "interrupted"
            try:
                eng.run(payload, todo, on_result)
                run["ended"] = "complete"
                end = eng.info()  # an external cluster's workers may join after the start
                for k in ("workers", "nodes"):
                    run[k] = max(run[k], end[k])
            except engines.ClusterError as e:
                run["ended"] = f"cluster lost: {e}"
                raise engines.ClusterError(
                    f"{e}; {len(done) + len(written)} of {flights} flights are in "
                    f"{out}/results.csv, the same command resumes") from None
            finally:
                writer.close()
                bar.close()
                run["wall_s"] = time.perf_counter() - start
                if run["flown"]:
                    runs.append(run)
                rows = [r for r in read_results(out) if int(r["flight"]) < flights]
                summary = summarize(rows, flights, runs)
                summary["seed"] = spec.seed
                write_atomic(out / SUMMARY, json.dumps(summary, indent=2) + "\n")
        finally:
            eng.close()
    finally:
        engines.ON_EXPIRE.remove(undo)
        folder.release(started)
    paths = write_plots(out, rows, spec.varying_kinds()) if plots else []
    return CampaignRun(summary, paths, run["flown"], run["wall_s"])
