"""`octo-sitl fly`: the paper's scenario in process, with log, metrics and figures."""

from __future__ import annotations

import argparse
import math
import sys

from octo_sitl import __version__
from octo_sitl.cli.common import add_world_option, finite, nonneg, positive
from octo_sitl.errors import ConfigError


def register(sub) -> None:
    """Add `fly` to an argparse subparsers object."""
    p = sub.add_parser(
        "fly",
        help="fly the paper's scenario in process and write log, metrics and figures",
        description="Fly a scenario (the paper's -Z, X, Y, -X, Z flight by default) with the "
                    "fuzzy gain-scheduled PIV cascade, in process, and write runs/<time>/ with "
                    "log.csv, metrics.json and the paper's figures.",
    )
    p.add_argument("--airframe", metavar="FILE",
                   help="airframe YAML (default: airframe/octo_mini.yaml)")
    p.add_argument("--scenario", metavar="FILE", help="scenario YAML (default: the paper's)")
    p.add_argument("--out", metavar="DIR", help="run folder (default: runs/<timestamp>)")
    p.add_argument("--steps", action="store_true",
                   help="step references instead of smooth quintic transitions")
    p.add_argument("--disturbance", choices=("command", "body", "off"),
                   help="roll disturbance placement (default: the scenario's, 'command' for "
                        "the paper as Fig. 15a shows; 'body' as Eq. 4 is written)")
    p.add_argument("--amplitude", type=finite, metavar="NM",
                   help="disturbance peak a, N m (paper: 4)")
    p.add_argument("--fixed-gains", action="store_true",
                   help="fixed PIV gains from the airframe instead of fuzzy scheduling")
    p.add_argument("--gain-set", metavar="NAME",
                   help="gain set from the airframe's gain_sets ('paper' for Tables 2-5 as "
                        "printed); default: the paper's where its loops are stable at the "
                        "control rate, else the set designed for that rate (e.g. px4_250hz)")
    p.add_argument("--control-rate", type=positive(), default=10_000.0, metavar="HZ",
                   help="controller rate (default 10000; the paper's gains need ~10 kHz)")
    p.add_argument("--physics-rate", type=positive(), metavar="HZ",
                   help="physics rate, a multiple of the control rate (default: the control "
                        "rate, at least 1000 Hz)")
    p.add_argument("--log-rate", type=positive(), metavar="HZ",
                   help="log rows per second (default 1000, or the control rate if lower)")
    p.add_argument("--schedule-rate", type=positive(), metavar="HZ",
                   help="fuzzy scheduling rate (default: the log rate)")
    p.add_argument("--tilt-limit", type=positive(), metavar="DEG",
                   help="bound on the roll and pitch references (default: airframe, 20)")
    p.add_argument("--motor-lag", type=nonneg, metavar="S",
                   help="first-order motor time constant, s (default: airframe, 0 = ideal)")
    p.add_argument("--wind", type=finite, nargs=3, metavar=("N", "E", "D"),
                   help="constant wind force, N, NED; with --wind-model dryden the mean "
                        "wind velocity, m/s, NED")
    p.add_argument("--duration", type=positive(), metavar="S",
                   help="flight duration, s (default: the scenario's, 30)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed, recorded in metrics.json: it seeds the Dryden gusts; "
                        "otherwise the in-process loop feeds back the true state and draws "
                        "no random numbers")
    p.add_argument("--printed-eq26", action="store_true",
                   help="use the paper's printed Eq. (26) signs (diverges in NED; SPEC §4)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_world_option(p)
    # Rotor faults, reconfiguration and the wind model (octo_sitl/sim/fault_wind_options.py).
    from octo_sitl.cli.fault_wind import add_fault_wind_options

    add_fault_wind_options(p)
    # Several vehicles in one kernel (octo_sitl/cli/fly_swarm.py, docs/swarm.md).
    from octo_sitl.cli.fly_swarm import add_swarm_options

    add_swarm_options(p)
    p.set_defaults(func=cmd_fly)


def cmd_fly(args: argparse.Namespace) -> int:
    """`octo-sitl fly`."""
    # Imported here so that `octo-sitl --help` stays fast.
    from dataclasses import replace

    from octo_sitl.cli.fault_wind import (
        fault_record,
        payload_event,
        payload_option,
        payload_record,
        wind_config,
        wind_record,
    )
    from octo_sitl.cli.fly_swarm import fly_swarm_run, is_swarm, plan
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.control.gain_sets import select_gain_set
    from octo_sitl.control.stability import stability_warnings
    from octo_sitl.physics.world import load_world
    from octo_sitl.progress import Progress
    from octo_sitl.report.metrics import FlightOutcome
    from octo_sitl.report.run_folder import print_summary, write_run_folder
    from octo_sitl.run_dir import make_run_dir
    from octo_sitl.scenario import load_scenario
    from octo_sitl.sim.loop import FlightConfig, fly

    airframe = load_airframe(args.airframe)
    scenario = load_scenario(args.scenario)
    world = load_world(args.world) if args.world is not None else None
    if world is not None:  # its one-line error before anything flies
        world.check_start((scenario.initial["x"], scenario.initial["y"], 0.0),
                          airframe.hull_radius)
    changes = {}
    if args.steps:
        changes["profile"] = "step"
    if args.duration is not None:
        changes["duration"] = args.duration
    dist = scenario.disturbance
    if args.disturbance is not None or args.amplitude is not None:
        dist = replace(dist, **({"placement": args.disturbance} if args.disturbance else {}),
                       **({"amplitude": args.amplitude} if args.amplitude is not None else {}))
        changes["disturbance"] = dist
    if changes:
        scenario = scenario.with_options(**changes)

    control_rate = args.control_rate
    physics_rate = args.physics_rate or control_rate * max(1, math.ceil(1000.0 / control_rate))
    log_rate = args.log_rate or min(1000.0, control_rate)
    config = FlightConfig(
        control_rate=control_rate,
        physics_rate=physics_rate,
        log_rate=log_rate,
        schedule_rate=args.schedule_rate or log_rate,
        fuzzy=not args.fixed_gains,
        tilt_max=math.radians(args.tilt_limit) if args.tilt_limit else None,
        motor_time_constant=args.motor_lag,
        printed_eq26=args.printed_eq26,
        world=world,
        payload=payload_option(args, airframe.mass, scenario.duration),
        **_fault_config(args),
        **wind_config(args),
    )
    config.ratios()  # validate before creating anything
    motor_lag = airframe.motor_time_constant if args.motor_lag is None else args.motor_lag
    gain_set, airframe, gain_notes = select_gain_set(airframe, control_rate, motor_lag,
                                                     args.gain_set, fuzzy=config.fuzzy)
    swarm = is_swarm(args)
    if swarm and config.payload is not None:  # the swarm kernel has no payload switch yet
        raise ConfigError("--payload flies one vehicle; it is not supported with --vehicles")
    if swarm:  # the planner's refusal comes before the run folder exists
        formation, planned = plan(args, airframe, scenario)
        config = replace(config, seed=args.seed)
        if world is not None:
            for slot in formation.slots:
                world.check_start((scenario.initial["x"] + slot.north,
                                   scenario.initial["y"] + slot.east, 0.0),
                                  airframe.hull_radius)
    out = make_run_dir(args.out)
    for w in gain_notes:
        print(f"octo-sitl fly: {w}", file=sys.stderr)

    print(f"octo-sitl {__version__}: flying '{scenario.name}' ({scenario.duration:g} s, "
          f"{scenario.profile} references, disturbance {dist.placement}"
          f"{'' if dist.placement == 'off' else f' {dist.amplitude:g} N m'}, "
          f"{'fixed' if args.fixed_gains else 'fuzzy'} gains '{gain_set}', "
          f"control {control_rate:g} Hz, "
          f"physics {physics_rate:g} Hz) -> {out}")
    if swarm:
        return fly_swarm_run(args, airframe, scenario, config, formation, planned, out,
                             _swarm_run_record(args, airframe, scenario, config, gain_set,
                                               gain_notes, motor_lag), world)
    progress = Progress("flying")
    try:
        result = fly(airframe, scenario, config, progress=progress)
    finally:
        progress.close()

    outcome = FlightOutcome(
        crashed=result.crash_time is not None,
        crash_time=result.crash_time,
        crash_reason=result.crash_reason,
        flipped=result.flip_time is not None,
        flip_time=result.flip_time,
    )
    run = {
        "airframe": airframe.source,
        "scenario": scenario.name,
        "profile": scenario.profile,
        "duration_s": scenario.duration,
        "disturbance_placement": dist.placement,
        "disturbance_amplitude_N_m": dist.amplitude,
        "gains": "fixed" if args.fixed_gains else "fuzzy",
        "gain_set": gain_set,
        "gain_set_notes": gain_notes,
        "control_rate_hz": control_rate,
        "physics_rate_hz": physics_rate,
        "log_rate_hz": log_rate,
        "schedule_rate_hz": config.schedule_rate,
        "tilt_limit_deg": math.degrees(config.tilt_max or airframe.tilt_max),
        "motor_time_constant_s": motor_lag,
        "wind_force_N": list(config.wind_force),
        "printed_eq26": args.printed_eq26,
        "seed": args.seed,
        "control_steps": result.control_steps,
        "rotor_saturated_step_fraction": result.saturated_fraction,
        "wall_time_s": result.wall_time,
        "stability_warnings": stability_warnings(airframe, control_rate, config.fuzzy),
        **fault_record(config.rotor_faults, result.detections, config.reallocation),
        **wind_record(config, airframe.drag_area),
        **payload_record(config.payload, result.payload_time),
        **({} if world is None else world_record(world, airframe, result)),
    }
    metrics, figures = write_run_folder(out, result.log, scenario, airframe, outcome, run,
                                        figures=not args.no_figures, world=world)
    event = payload_event(config.payload, result.payload_time)
    if event:
        print(event)
    if result.contacts and not outcome.crashed:
        print(f"contact: the hull touched the world's geometry {result.contacts} time(s), "
              f"first at t = {result.first_contact_time:.3f} s, fastest "
              f"{result.max_contact_speed:.2f} m/s (below the crash speed "
              f"{airframe.hull_crash_speed:g} m/s)")
    print_summary(metrics, outcome, saturated_fraction=result.saturated_fraction,
                  simulated=result.log["t"][-1] if len(result.log) else 0.0,
                  wall_time=result.wall_time, n_figures=len(figures), out=out)
    return 0


def _swarm_run_record(args, airframe, scenario, config, gain_set, gain_notes,
                      motor_lag) -> dict:
    """The run entries every vehicle of a swarm shares (metrics.json "run", swarm.json)."""
    from octo_sitl.cli.fault_wind import fault_record, wind_record

    return {
        "airframe": airframe.source,
        "scenario": scenario.name,
        "profile": scenario.profile,
        "duration_s": scenario.duration,
        "disturbance_placement": scenario.disturbance.placement,
        "disturbance_amplitude_N_m": scenario.disturbance.amplitude,
        "gains": "fixed" if args.fixed_gains else "fuzzy",
        "gain_set": gain_set,
        "gain_set_notes": gain_notes,
        "control_rate_hz": config.control_rate,
        "physics_rate_hz": config.physics_rate,
        "log_rate_hz": config.log_rate,
        "schedule_rate_hz": config.schedule_rate,
        "tilt_limit_deg": math.degrees(config.tilt_max or airframe.tilt_max),
        "motor_time_constant_s": motor_lag,
        "seed": args.seed,
        **fault_record(config.rotor_faults, (), config.reallocation),
        **wind_record(config, airframe.drag_area),
    }


def world_record(world, airframe, result) -> dict:
    """metrics.json's run entries of the world and the hull's contacts with it."""
    return {
        "world": world.name,
        "world_source": world.source,
        "positioning": list(world.positioning),
        "hull_radius_m": airframe.hull_radius,
        "hull_crash_speed_m_s": airframe.hull_crash_speed,
        "world_contacts": result.contacts,
        "first_contact_time_s": result.first_contact_time,
        "max_contact_speed_m_s": result.max_contact_speed,
        "last_contact": result.last_contact,
    }


def _fault_config(args: argparse.Namespace) -> dict:
    """FlightConfig fields of the fault options (octo_sitl/sim/fault_wind_options.py)."""
    from octo_sitl.cli.fault_wind import rotor_faults

    return {"rotor_faults": rotor_faults(args), "reallocation": not args.no_reallocation}
