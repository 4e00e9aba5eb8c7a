"""Write a run folder (log.csv, log.ulg, metrics.json, figures) and print its summary: one
function for every command that flies (`fly`, `companion`, `stack`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from octo_sitl.flight_ulog import write_flight_ulog
from octo_sitl.log import FlightLog
from octo_sitl.physics.world import World
from octo_sitl.report.metrics import FlightOutcome, compute_metrics, write_metrics
from octo_sitl.report.table import format_comparison, paper_comparison
from octo_sitl.scenario import Scenario
from octo_sitl.vehicle.airframe import Airframe


def write_run_folder(out: Path, log: FlightLog, scenario: Scenario, airframe: Airframe,
                     outcome: FlightOutcome, run: dict[str, Any], *,
                     figures: bool = True, world: World | None = None
                     ) -> tuple[dict, list[Path]]:
    """log.csv, log.ulg (the same rows as PX4's topics, flight_ulog.py), metrics.json (with
    `run` under the key "run") and the figures in `out`; with a `world` that has geometry
    also world.png (report/world_figure.py). `run["command"]` (default "fly") names the
    source in the ULog; the state is the controller's feedback (an estimate's topics too)
    except for "stack", where it is the plant's truth."""
    log.write_csv(out / "log.csv")
    command = str(run.get("command", "fly"))
    t0 = time.perf_counter()
    write_flight_ulog(log, out / "log.ulg", source=f"OCTO_SITL_{command.upper()}",
                      state_is_estimate=command != "stack")
    run = dict(run, ulog_write_s=round(time.perf_counter() - t0, 4))
    metrics = compute_metrics(
        log, scenario,
        rotor_speed_min=airframe.rotor_speed_min, rotor_speed_max=airframe.rotor_speed_max,
        mass=airframe.mass, gravity=airframe.gravity,
        thrust_coefficient=airframe.thrust_coefficient, outcome=outcome,
    )
    metrics["run"] = run
    write_metrics(metrics, out / "metrics.json")
    if not figures:
        return metrics, []
    from octo_sitl.report.figures import write_figures  # matplotlib: 0.7 s to import

    paths = write_figures(log, scenario, out, rotor_speed_min=airframe.rotor_speed_min,
                          rotor_speed_max=airframe.rotor_speed_max, outcome=outcome)
    if world is not None and world.has_geometry:
        from octo_sitl.report.world_figure import WORLD_FIGURE, write_world_figure

        paths.append(write_world_figure(
            log, world, out / WORLD_FIGURE, hull_radius=airframe.hull_radius,
            crash_time=outcome.crash_time if outcome.crashed else None))
    return metrics, paths


def print_summary(metrics: dict, outcome: FlightOutcome, *, saturated_fraction: float,
                  simulated: float, wall_time: float, n_figures: int, out: Path) -> None:
    """The measured-vs-paper table and the flight's headline figures."""
    print(format_comparison(paper_comparison(metrics)))
    rmse = metrics.get("rmse_m", {})
    print("position RMSE: " + ", ".join(
        f"{a} {rmse[a] * 100:.2f} cm" if rmse.get(a) is not None else f"{a} n/a" for a in "xyz"))
    print(f"rotors saturated {saturated_fraction * 100:.2f} % of the time; "
          f"max tilt {metrics.get('max_tilt_deg') or float('nan'):.1f} deg")
    if outcome.flipped:
        print(f"FLIPPED at t = {outcome.flip_time:.3f} s")
    if outcome.crashed:
        print(f"CRASHED at t = {outcome.crash_time:.3f} s: {outcome.crash_reason}")
    print(f"simulated {simulated:.2f} s in {wall_time:.2f} s; wrote log.csv, log.ulg, "
          f"metrics.json and {n_figures} figures to {out}")
