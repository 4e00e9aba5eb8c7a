"""`octo-sitl companion`: the fuzzy-PIV controller as an offboard MAVLink process."""

from __future__ import annotations

import argparse
import sys
import time

from octo_sitl.cli.common import (
    EXIT_FLIGHT,
    EXIT_LINK,
    add_flight_options,
    leave_loop,
    load_flight,
    parse_signing_key,
    settle_for_loop,
)
from octo_sitl.cli.fly_swarm import vehicles as vehicle_count
from octo_sitl.errors import ConfigError

SAMPLE_RATE_HZ = 250.0  # the lockstep step rate (4 ms)


def register(subparsers) -> None:
    """Add `companion` to an argparse subparsers object."""
    c = subparsers.add_parser(
        "companion", help="the fuzzy-PIV controller as an offboard MAVLink process",
        description="Connect to an autopilot, wait for health, stream setpoints, switch to "
        "OFFBOARD, arm, fly a scenario (the paper's), land, and write log.csv and figures.")
    c.add_argument("--connect", default="udpin:0.0.0.0:14540",
                   help="mavutil or MAVSDK connection string (default udpin:0.0.0.0:14540)")
    c.add_argument("--output", choices=("actuators", "attitude"), default="actuators",
                   help="actuators: SET_ACTUATOR_CONTROL_TARGET (whole cascade here; octo-sitl's "
                   "autopilot); attitude: SET_ATTITUDE_TARGET (real PX4 >= 1.14)")
    c.add_argument("--no-feedforward", action="store_true",
                   help="attitude level: no reference-acceleration feedforward on tilt and "
                   "thrust (the paper's navigation law alone)")
    c.add_argument("--extra-latency", type=float, default=0.0, metavar="S",
                   help="hold each setpoint back S seconds of sim time (a slower link or "
                   "computer; default 0)")
    c.add_argument("--setpoint-rate", type=float, default=SAMPLE_RATE_HZ, metavar="HZ",
                   help="attitude level: state samples asked of the autopilot and setpoints "
                   f"sent per second of sim time (default {SAMPLE_RATE_HZ:g}: every 4 ms step; "
                   "the actuator level needs every step; for octo-sitl's autopilot: real PX4 "
                   "stamps the two messages apart below 250 Hz)")
    c.add_argument("--signing-key", metavar="KEY", help="MAVLink 2 signing key")
    c.add_argument("--ekf-origin", metavar="LAT,LON,ALT",
                   help="send SET_GPS_GLOBAL_ORIGIN until the autopilot is healthy (no GPS: "
                   "motion capture; `stack --autopilot px4` in a world without GPS sets it)")
    c.add_argument("--timeout", type=float, default=180.0, metavar="S",
                   help="wall seconds to wait for the autopilot's first HEARTBEAT (default "
                        "180: its first start after an install compiles its kernels)")
    c.add_argument("--out", metavar="DIR", help="run folder (default runs/companion-<time>)")
    c.add_argument("--slot", type=int, metavar="I",
                   help="fly slot I of the formation of --vehicles N (--formation FILE, "
                   "default the built-in circle; docs/swarm.md) instead of the scenario's "
                   "reference: `stack --vehicles N` gives each companion its slot")
    c.add_argument("--vehicles", type=vehicle_count, default=1, metavar="N",
                   help="with --slot: the formation's number of vehicles")
    c.add_argument("--formation", metavar="FILE", help="with --slot: formation YAML")
    c.add_argument("--start-at", type=float, metavar="S",
                   help="begin the pre-flight (OFFBOARD, arm) at the autopilot's sim time S s "
                   "at the earliest: companions given one start fly on one clock")
    add_flight_options(c)
    c.set_defaults(func=cmd_companion)


def cmd_companion(args: argparse.Namespace) -> int:
    """`octo-sitl companion`."""
    from octo_sitl.mavlink.offboard_client import AutopilotTimeout, OffboardClient
    from octo_sitl.progress import Progress
    from octo_sitl.report.metrics import FlightOutcome
    from octo_sitl.report.run_folder import print_summary, write_run_folder
    from octo_sitl.run_dir import make_run_dir
    from octo_sitl.sim.companion import CompanionConfig, fly_companion

    if not 0.0 <= args.extra_latency <= 1.0:  # also NaN
        raise ConfigError(f"--extra-latency must be in [0, 1] s, got {args.extra_latency}")
    interval_us = setpoint_interval_us(args.setpoint_rate, args.output)
    origin = _ekf_origin(args.ekf_origin)
    airframe, scenario, gain_set, notes = load_flight(args, level=args.output)
    dist = scenario.disturbance
    if dist.placement == "body":
        raise ConfigError("--disturbance body: the companion cannot put a torque into the "
                          "plant's body; fly it in process (`octo-sitl fly --disturbance body`)")
    if args.output == "attitude" and dist.placement == "command" and dist.amplitude != 0.0:
        notes.append("note: the roll disturbance is placed in the commanded roll torque, which "
                     "the autopilot computes at the attitude level: not applied in this flight")
    for n in notes:
        print(f"octo-sitl companion: {n}", file=sys.stderr)
    slot = formation_slot(args, airframe, scenario)
    if args.start_at is not None and not 0.0 <= args.start_at <= 3600.0:  # also NaN
        raise ConfigError(f"--start-at must be in [0, 3600] s, got {args.start_at}")
    out = make_run_dir(args.out, "companion")
    config = CompanionConfig(output=args.output, fuzzy=not args.fixed_gains,
                             heartbeat_timeout=args.timeout,
                             acc_feedforward=0.0 if args.no_feedforward else 1.0,
                             extra_latency_s=args.extra_latency,
                             telemetry_interval_us=interval_us,
                             ekf_origin=origin, slot=slot,
                             start_usec=None if args.start_at is None
                             else int(round(args.start_at * 1e6)))
    client = OffboardClient(args.connect, signing_key=parse_signing_key(args.signing_key))
    progress = Progress("companion")
    wall0 = time.perf_counter()
    try:
        result = fly_companion(client, airframe, scenario, config, progress=progress,
                               say=lambda t: print(f"companion: {t}", flush=True),
                               ready=settle_for_loop)
    except AutopilotTimeout as e:
        progress.close()
        print(f"octo-sitl companion: error: {e}", file=sys.stderr)
        return EXIT_LINK
    finally:
        progress.close()
        client.close()
        leave_loop()
    run = {"command": "companion", "connect": args.connect, "output": args.output,
           "gain_set": gain_set, "scenario": scenario.name, "duration_s": scenario.duration,
           "events": result.events, "landed": result.landed, "failure": result.failure,
           "disturbance_applied": args.output == "actuators" and dist.placement == "command",
           "start_time_usec": result.start_time_usec, "origin_m": list(result.origin),
           "state_source": "the autopilot's estimate (LOCAL_POSITION_NED, ATTITUDE)",
           **({} if slot is None else {"slot": args.slot, "vehicles": args.vehicles,
                                       "slot_offset_m": [slot.north, slot.east]})}
    outcome = FlightOutcome()
    metrics, figures = write_run_folder(out, result.log, scenario, airframe, outcome, run,
                                        figures=not args.no_figures)
    print_summary(metrics, outcome, saturated_fraction=metrics.get("rotor_saturated_fraction")
                  or 0.0, simulated=scenario.duration, wall_time=time.perf_counter() - wall0,
                  n_figures=len(figures), out=out)
    if result.failure:
        print(f"octo-sitl companion: {result.failure}", file=sys.stderr)
        return EXIT_FLIGHT
    return 0


def formation_slot(args: argparse.Namespace, airframe, scenario):
    """--slot I of --vehicles N's formation (the formation `fly --vehicles` builds:
    cli/fly_swarm.plan, without its planner check: the stack ran it); None without --slot.
    ConfigError (one line) for a slot out of range or formation options without --slot."""
    if args.slot is None:
        if args.formation is not None or args.vehicles != 1:
            raise ConfigError("--formation and --vehicles need --slot I")
        return None
    from types import SimpleNamespace

    from octo_sitl.cli.fly_swarm import plan

    if not 0 <= args.slot < args.vehicles:
        raise ConfigError(f"--slot must be in [0, {args.vehicles - 1}] for --vehicles "
                          f"{args.vehicles}, got {args.slot}")
    formation, _ = plan(SimpleNamespace(vehicles=args.vehicles, formation=args.formation,
                                        no_separation_check=True), airframe, scenario)
    return formation.slots[args.slot]


def setpoint_interval_us(rate_hz: float, output: str) -> int:
    """--setpoint-rate as the state sample interval asked of the autopilot, us; ConfigError
    for a rate outside [2, 250] Hz (PX4's offboard needs > 2 Hz; the plant samples at 250 Hz)
    or below 250 Hz at the actuator level (its attitude PIV is designed for every step)."""
    if not 2.0 <= rate_hz <= SAMPLE_RATE_HZ:  # also NaN
        raise ConfigError(f"--setpoint-rate must be in [2, {SAMPLE_RATE_HZ:g}] Hz, got {rate_hz}")
    if output == "actuators" and rate_hz != SAMPLE_RATE_HZ:
        raise ConfigError(f"--setpoint-rate {rate_hz:g} with --output actuators: the actuator "
                          f"level runs the paper's attitude loop, designed for every 4 ms step "
                          f"({SAMPLE_RATE_HZ:g} Hz); use --output attitude")
    return int(round(1e6 / rate_hz))


def _ekf_origin(text: str | None) -> tuple[float, float, float] | None:
    """--ekf-origin LAT,LON,ALT -> (deg, deg, m); ConfigError when malformed."""
    if text is None:
        return None
    from octo_sitl.physics.environment import parse_home

    try:
        h = parse_home(text)
    except ConfigError as e:
        raise ConfigError(str(e).replace("--home", "--ekf-origin")) from None
    return (h.latitude_deg, h.longitude_deg, h.altitude_m)
