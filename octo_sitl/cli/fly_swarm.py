"""`octo-sitl fly --vehicles N [--formation FILE]`: the in-process swarm's part of `fly`
(sim/swarm_loop.py): formation, planner check, flight, per-vehicle run folders, swarm.json,
swarm.png and swarm.gif (docs/swarm.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

MAX_VEHICLES = 64


def vehicles(text: str) -> int:
    """argparse type: an integer number of vehicles, 1..MAX_VEHICLES."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 1 <= n <= MAX_VEHICLES:
        raise argparse.ArgumentTypeError(f"must be 1..{MAX_VEHICLES}, got {text!r}")
    return n


def add_swarm_options(p: argparse.ArgumentParser) -> None:
    """The swarm options of `fly`."""
    p.add_argument("--vehicles", type=vehicles, default=1, metavar="N",
                   help=f"fly N vehicles (1..{MAX_VEHICLES}) in one compiled kernel, each a "
                        "slot of the formation (default: the built-in circle around the "
                        "scenario's reference point); vehicle i's seed is seed + i")
    p.add_argument("--formation", metavar="FILE",
                   help="formation YAML (docs/swarm.md): slots as offsets, per-slot altitude "
                        "and offset changes, min_separation_m")
    p.add_argument("--no-separation-check", action="store_true",
                   help="fly a formation whose slots come closer than its minimum separation "
                        "(the vehicles' hulls then meet: contacts and crashes are reported)")
    p.add_argument("--downwash", action="store_true",
                   help="rotor downwash on a vehicle below another (a simple momentum-theory "
                        "wake, physics/swarm.py; no anchor validates it)")


def is_swarm(args: argparse.Namespace) -> bool:
    """True when `fly` flies the swarm path (one vehicle without a formation is today's
    `fly`, unchanged)."""
    return args.vehicles > 1 or args.formation is not None


def plan(args: argparse.Namespace, airframe, scenario):
    """(formation, closest planned approach): the formation for args.vehicles and the
    planner check; ConfigError (one line) when it is refused."""
    from octo_sitl.sim.formation import (
        check_separation,
        circle,
        default_circle_radius,
        default_min_separation,
        load_formation,
    )

    n = args.vehicles
    if args.formation is not None:
        formation = load_formation(args.formation, n, airframe.hull_radius)
    else:
        sep = default_min_separation(airframe.hull_radius)
        formation = circle(n, default_circle_radius(n, sep), sep)
    if args.no_separation_check:
        return formation, None
    return formation, check_separation(formation, scenario)


def fly_swarm_run(args: argparse.Namespace, airframe, scenario, config, formation, planned,
                  out: Path, run: dict, world) -> int:
    """Fly the swarm and write its run folder; prints the summary; returns 0."""
    from octo_sitl.progress import Progress
    from octo_sitl.report.metrics import FlightOutcome
    from octo_sitl.report.run_folder import write_run_folder
    from octo_sitl.report.swarm_report import (
        SWARM_ANIMATION,
        SWARM_FIGURE,
        SWARM_JSON,
        swarm_metrics,
        write_swarm_animation,
        write_swarm_figure,
        write_swarm_json,
    )
    from octo_sitl.sim.swarm_loop import fly_swarm

    n = formation.n
    print(f"swarm: {n} vehicles in formation '{formation.name}' (minimum separation "
          f"{formation.min_separation:.2f} m"
          + ("; separation check off" if planned is None else
             f"; planned closest {planned.distance:.2f} m") + ")")
    progress = Progress("flying")
    try:
        result = fly_swarm(airframe, scenario, formation, config, progress=progress,
                           downwash=args.downwash)
    finally:
        progress.close()
    logs = [r.log for r in result.vehicles]
    for i, r in enumerate(result.vehicles):
        outcome = FlightOutcome(crashed=r.crash_time is not None, crash_time=r.crash_time,
                                crash_reason=r.crash_reason, flipped=r.flip_time is not None,
                                flip_time=r.flip_time)
        vdir = out / f"vehicle-{i}"
        vdir.mkdir(parents=True, exist_ok=True)
        write_run_folder(vdir, r.log, scenario, airframe, outcome,
                         dict(run, vehicle=i, seed=args.seed + i,
                              control_steps=r.control_steps,
                              rotor_saturated_step_fraction=r.saturated_fraction),
                         figures=False, world=world)
    swarm_run = dict(run, vehicles=n, formation=formation.name,
                     formation_source=formation.source, downwash=args.downwash,
                     separation_check=planned is not None,
                     planned_closest_m=None if planned is None else planned.distance,
                     wall_time_s=result.wall_time,
                     vehicle_steps=sum(r.control_steps for r in result.vehicles))
    metrics = swarm_metrics(logs, result.vehicles, result.contacts, result.n_contacts,
                            formation.min_separation, swarm_run)
    write_swarm_json(metrics, out / SWARM_JSON)
    figures = []
    if not args.no_figures:
        figures.append(write_swarm_figure(logs, out / SWARM_FIGURE,
                                          hull_radius=airframe.hull_radius, world=world))
        gif = write_swarm_animation(logs, out / SWARM_ANIMATION,
                                    hull_radius=airframe.hull_radius, world=world)
        if gif is None:
            print("octo-sitl fly: no animation: Pillow is not installed", file=sys.stderr)
        else:
            figures.append(gif)
    _print_summary(metrics, result, out, len(figures))
    return 0


def _print_summary(metrics: dict, result, out: Path, n_figures: int) -> None:
    from octo_sitl.report.swarm_report import summary_lines

    for line in summary_lines(metrics, "slot RMSE"):
        print(line)
    steps = metrics["run"]["vehicle_steps"]
    print(f"{steps} vehicle-steps in {result.wall_time:.2f} s "
          f"({steps / max(result.wall_time, 1e-9):,.0f}/s); {metrics['contacts']} contact(s); "
          f"wrote vehicle-*/ (log.csv, log.ulg, metrics.json), swarm.json and {n_figures} "
          f"figure(s) to {out}")

