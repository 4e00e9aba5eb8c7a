"""Run a campaign: sample and check every flight's inputs, fly the missing flights on an
engine, write each row as its flight ends, then summary.json and the plots."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from octo_sitl.campaign import engines
from octo_sitl.campaign.results import (
    SUMMARY,
    ResultsWriter,
    claim_folder,
    read_results,
    summarize,
    write_plots,
)
from octo_sitl.campaign.spec import CampaignSpec
from octo_sitl.errors import ConfigError


class FlightProgress:
    """`campaign  37/100 flights [#####.....] 2.4 flights/s, 26 s left` on a TTY."""

    def __init__(self, total: int, stream: TextIO | None = None,
                 enabled: bool | None = None) -> None:
        self.total = total
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self.done = 0

    def step(self) -> None:
        self.done += 1
        if not self.enabled:
            return
        el = time.perf_counter() - self.start
        rate = self.done / el if el > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        self.stream.write(f"\rcampaign  {self.done}/{self.total} flights [{bar}] "
                          f"{rate:.2f} flights/s, {left:.0f} s left ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.done:
            self.stream.write("\n")
            self.stream.flush()


@dataclass(frozen=True)
class CampaignRun:
    """What a run did: the summary written and the plot files."""

    summary: dict
    plots: list[Path]


def run_campaign(spec: CampaignSpec, flights: int, out: Path, *, engine: str = "local",
                 workers: int | None = None, address: str | None = None,
                 plots: bool = True, progress: bool | None = None) -> CampaignRun:
    """Fly flights 0..flights-1 of `spec` into `out` (only those without a row there)."""
    if not (isinstance(flights, int) and flights >= 1):
        raise ConfigError(f"--flights must be an integer >= 1, got {flights!r}")
    if engine not in engines.ENGINES:
        raise ConfigError(f"--engine must be one of {engines.ENGINES}, got {engine!r}")
    for f in range(flights):  # every draw checked before anything flies
        spec.sample(f)
    workers = workers or engines.default_workers()
    claim_folder(out, spec.document, flights)
    done = {int(r["flight"]) for r in read_results(out)}
    todo = [f for f in range(flights) if f not in done]
    spec_json = json.dumps(spec.document, sort_keys=True)
    writer = ResultsWriter(out)
    bar = FlightProgress(len(todo), enabled=progress)
    start = time.perf_counter()

    def on_result(row: dict) -> None:
        writer.write(row)
        bar.step()

    try:
        engines.run(engine, spec_json, todo, workers, on_result, address)
    finally:
        writer.close()
        bar.close()
    wall = time.perf_counter() - start
    rows = [r for r in read_results(out) if int(r["flight"]) < flights]
    summary = summarize(rows, flights, wall, len(todo))
    summary.update({"engine": engine, "workers": workers, "address": address,
                    "seed": spec.seed})
    (out / SUMMARY).write_text(json.dumps(summary, indent=2) + "\n")
    paths = write_plots(out, rows, spec.varying()) if plots else []
    return CampaignRun(summary, paths)
