"""`octo-sitl plant`: the octorotor as a PX4 SITL simulator (TCP 4560+N, lockstep;
docs/px4.md)."""

from __future__ import annotations

import argparse
import sys

from octo_sitl.cli.common import (
    add_formation_options,
    add_sim_options,
    formation_starts,
    load_airframe_option,
    plant_config,
    settle_for_loop,
)
from octo_sitl.errors import ConfigError


def register(subparsers) -> None:
    """Add `plant` to an argparse subparsers object."""
    p = subparsers.add_parser(
        "plant", help="run the octorotor as a PX4 SITL simulator (TCP 4560, lockstep)",
        description="Listen for PX4 SITL (simulator_mavlink) on TCP HOST:4560+N, run PX4's "
        "lockstep protocol (HIL_SENSOR 250 Hz, HIL_GPS 10 Hz, HIL_STATE_QUATERNION on request) "
        "and fly the octorotor from HIL_ACTUATOR_CONTROLS. Logs: DIR/log.csv, DIR/events.log.")
    add_sim_options(p, default_speed=1.0)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default "
                   "127.0.0.1)")
    p.add_argument("--port", type=int, metavar="P",
                   help="TCP port (overrides --instance; 0 = any free port)")
    p.add_argument("--log-dir", metavar="DIR", help="directory for log.csv and events.log "
                   "(default runs/plant-YYYYmmdd-HHMMSS)")
    p.add_argument("--no-log", action="store_true", help="no log.csv (events.log is kept)")
    p.add_argument("--boot-wait", type=float, metavar="S",
                   help="wall-clock seconds each HIL_SENSOR waits for an answer before the "
                   "autopilot's first HIL_ACTUATOR_CONTROLS (PX4 sends none while it boots); "
                   "default one step at --speed (4 ms at real time)")
    p.add_argument("--once", action="store_true",
                   help="exit when the first connection ends instead of waiting for another")
    p.add_argument("--duration", type=float, metavar="S",
                   help="close the connection after S seconds of sim time")
    p.add_argument("--vehicles", default="1", metavar="N",
                   help="simulate N vehicles (1..64) in one world, vehicle i on TCP port "
                   "4560+instance+i (or --port + i), logs in DIR/vehicle-<i>/ (README, "
                   "'Several vehicles')")
    p.add_argument("--spacing", type=float, metavar="M",
                   help="start grid spacing with --vehicles, m (default 8 hull radii)")
    add_formation_options(p)
    p.add_argument("--downwash", action="store_true",
                   help="with --vehicles: the momentum-theory wake of a vehicle pushes down on "
                   "a vehicle below it (an unvalidated model; docs/worlds.md)")
    p.set_defaults(func=cmd_plant)


def _cmd_swarm(args: argparse.Namespace, cfg, af, vehicles: int) -> int:
    """`octo-sitl plant --vehicles N` (N > 1): sim/swarm_plant.py."""
    from octo_sitl.run_dir import absolute
    from octo_sitl.sim.plant_runner import EventLog, default_log_dir
    from octo_sitl.sim.px4_launcher import ignore_stop_requests, install_sigterm_as_interrupt
    from octo_sitl.sim.swarm_plant import SwarmConfig, SwarmPlant

    positions = formation_starts(args, cfg, af, vehicles)
    log_dir = absolute(args.log_dir) if args.log_dir else default_log_dir()
    swarm_cfg = SwarmConfig(vehicles=vehicles, spacing=args.spacing, downwash=args.downwash,
                            positions=positions)
    swarm_cfg.validate(af.hull_radius)
    if cfg.port and cfg.port + vehicles - 1 > 65535:
        raise ConfigError(f"ports {cfg.port}..{cfg.port + vehicles - 1} go beyond 65535")
    log_dir.mkdir(parents=True, exist_ok=True)
    cfg.log_dir = log_dir
    echo = None if args.quiet else sys.stderr
    events = EventLog(log_dir / "events.log", echo=echo)
    plant = SwarmPlant(af, cfg, swarm_cfg, events, echo=echo)
    install_sigterm_as_interrupt()
    try:
        ports = plant.open()
        if not args.quiet:
            print(f"octo-sitl plant: {vehicles} vehicles listening on {cfg.host} ports "
                  f"{ports[0]}..{ports[-1]}, logs in {log_dir}; Ctrl-C stops", file=sys.stderr)
        settle_for_loop()
        return plant.serve()
    except KeyboardInterrupt:
        events.emit("stopped", "interrupted")
        return 0
    finally:
        ignore_stop_requests()
        plant.close()
        events.close()
        for r in plant.runners:
            r.events.close()


def cmd_plant(args: argparse.Namespace) -> int:
    """`octo-sitl plant`."""
    from octo_sitl.run_dir import absolute
    from octo_sitl.sim.plant_runner import EventLog, PlantRunner, default_log_dir
    from octo_sitl.sim.px4_launcher import ignore_stop_requests, install_sigterm_as_interrupt
    from octo_sitl.sim.swarm_config import parse_vehicle_count

    vehicles = parse_vehicle_count(args.vehicles)
    cfg = plant_config(args)
    af = load_airframe_option(args, cfg)
    if vehicles > 1:
        return _cmd_swarm(args, cfg, af, vehicles)
    if args.spacing is not None or args.downwash or args.formation is not None:
        raise ConfigError("--spacing, --downwash and --formation need --vehicles N > 1")
    log_dir = absolute(args.log_dir) if args.log_dir else default_log_dir()
    log_dir.mkdir(parents=True, exist_ok=True)
    cfg.log_dir = log_dir
    events = EventLog(log_dir / "events.log", echo=None if args.quiet else sys.stderr)
    runner = PlantRunner(af, cfg, events)
    install_sigterm_as_interrupt()
    try:
        runner.open()
        if not args.quiet:
            print(f"octo-sitl plant: listening on {cfg.host}:{runner.port}, logs in {log_dir}; "
                  f"start PX4 with PX4_SYS_AUTOSTART=<ID> (see docs/px4.md); Ctrl-C stops",
                  file=sys.stderr)
        settle_for_loop()
        return runner.serve()
    except KeyboardInterrupt:
        events.emit("stopped", "interrupted")
        return 0
    finally:
        # The logs are being written: a stop request now (Ctrl-C or SIGTERM while the plant
        # finishes by itself, e.g. with --once) must not cut them short, nor turn a clean exit
        # into death by signal (seen: exit -2 under a test's SIGINT at that moment).
        ignore_stop_requests()
        runner.close()
        events.close()
