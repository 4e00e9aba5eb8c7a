"""`octo-sitl px4 --px4-build PATH`: the plant and a PX4 SITL build together (docs/px4.md)."""

from __future__ import annotations

import argparse
import sys

from octo_sitl.cli.common import (
    add_formation_options,
    add_sim_options,
    formation_starts,
    load_airframe_option,
    plant_config,
)
from octo_sitl.errors import ConfigError


def register(subparsers) -> None:
    """Add `px4` to an argparse subparsers object."""
    x = subparsers.add_parser(
        "px4", help="start the plant and a PX4 SITL build together",
        description="Start `octo-sitl plant` and PX4 (PX4_SYS_AUTOSTART=<ID>, fresh run "
        "directory, our airframe in an overlay of the build's etc), forward PX4's console to "
        "RUN/px4.log, stop both on Ctrl-C or when PX4 exits. Ground station: UDP 14550; "
        "MAVSDK/offboard: UDP 14540+N.")
    x.add_argument("--px4-build", required=True, metavar="PATH",
                   help="PX4 build directory (build/px4_sitl_default) or PX4-Autopilot checkout")
    add_sim_options(x, default_speed=1.0)
    x.add_argument("--run-dir", metavar="DIR", help="fresh directory for this run (default "
                   "runs/px4-YYYYmmdd-HHMMSS in the current directory)")
    x.add_argument("--log-dir", metavar="DIR", help="the plant's log.csv and events.log "
                   "(default: the run directory)")
    x.add_argument("--console", action="store_true", help="also echo PX4's console here")
    x.add_argument("--vehicles", default="1", metavar="N",
                   help="N vehicles in one plant and N PX4 instances (--instance + i), as "
                   "`plant --vehicles` (README, 'Several vehicles')")
    x.add_argument("--spacing", type=float, metavar="M",
                   help="start grid spacing with --vehicles, m (default 8 hull radii)")
    x.add_argument("--downwash", action="store_true",
                   help="with --vehicles: the momentum-theory wake on a vehicle below another")
    add_formation_options(x)
    x.set_defaults(func=cmd_px4)


def cmd_px4(args: argparse.Namespace) -> int:
    """`octo-sitl px4 --px4-build PATH`."""
    from octo_sitl.run_dir import absolute
    from octo_sitl.sim.px4_launcher import Px4Build, Px4Launcher, install_sigterm_as_interrupt
    from octo_sitl.sim.swarm_config import SwarmConfig, parse_vehicle_count

    vehicles = parse_vehicle_count(args.vehicles)
    cfg = plant_config(args)  # options, airframe and world first: their errors need no build
    af = load_airframe_option(args, cfg)
    swarm = None
    if vehicles > 1:
        swarm = SwarmConfig(vehicles=vehicles, spacing=args.spacing, downwash=args.downwash,
                            positions=formation_starts(args, cfg, af, vehicles))
        swarm.validate(af.hull_radius)
    elif args.spacing is not None or args.downwash or args.formation is not None:
        raise ConfigError("--spacing, --downwash and --formation need --vehicles N > 1")
    build = Px4Build.find(args.px4_build)
    launcher = Px4Launcher(build, af, cfg, instance=args.instance,
                           run_dir=absolute(args.run_dir) if args.run_dir else None,
                           console=sys.stdout if args.console else None,
                           echo_events=not args.quiet,
                           plant_log_dir=absolute(args.log_dir) if args.log_dir else None,
                           swarm=swarm)
    install_sigterm_as_interrupt()
    return launcher.run()
