"""Subcommands of the PX4 bridge: `plant`, `airframe px4`, `px4` (docs/px4.md).

`register(subparsers)` adds them to the main `octo-sitl` parser; each handler takes the parsed
arguments and returns the exit code. ConfigError (bad option or YAML) propagates to the caller,
which prints it as one line and exits 2 (`main` here does the same when run standalone:
`python -m octo_sitl.cli_px4 plant ...`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from octo_sitl.errors import ConfigError
from octo_sitl.physics.environment import PX4_HOME, parse_home

PX4_SIM_PORT = 4560


def _add_sim_options(p: argparse.ArgumentParser, *, default_speed: float) -> None:
    """Options shared by `plant` and `px4`."""
    p.add_argument("--airframe", metavar="PATH", help="airframe YAML (default: the repository's "
                   "airframe/octo_mini.yaml)")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="PX4 instance: TCP port 4560+N (default 0)")
    p.add_argument("--speed", type=float, default=default_speed, metavar="X",
                   help="pace to X times the wall clock (1 = real time, for a ground station); "
                   f"0 = as fast as lockstep allows (default {default_speed:g})")
    p.add_argument("--seed", type=int, metavar="N",
                   help="sensor noise seed (default: sensors.seed of the YAML)")
    p.add_argument("--no-noise", action="store_true",
                   help="clean sensor signals (no noise, no bias; GPS keeps its delay)")
    p.add_argument("--home", metavar="LAT,LON,ALT", default=None,
                   help="home latitude, longitude (deg) and altitude AMSL (m); default PX4's "
                   f"{PX4_HOME.latitude_deg},{PX4_HOME.longitude_deg},{PX4_HOME.altitude_m:g}")
    p.add_argument("--physics-rate", type=float, default=1000.0, metavar="HZ",
                   help="physics substep rate inside each 4 ms lockstep step (default 1000)")
    p.add_argument("--motor-tau", type=float, metavar="S",
                   help="motor time constant, s (default: actuators.motor_time_constant_s, "
                   "20 ms)")
    p.add_argument("--stall-timeout", type=float, default=5.0, metavar="S",
                   help="report a stall after S wall-clock seconds without the lockstep answer "
                   "(default 5)")
    p.add_argument("--on-stall", choices=("wait", "exit"), default="wait",
                   help="after reporting a stall keep waiting (default) or exit with code 3")
    p.add_argument("--log-rate", type=float, metavar="HZ",
                   help="log.csv rows per second (default: every 4 ms step)")
    p.add_argument("--quiet", action="store_true", help="do not echo events to stderr")


def register(subparsers) -> None:
    """Add `plant`, `airframe px4` and `px4` to an argparse subparsers object."""
    p = subparsers.add_parser(
        "plant", help="run the octorotor as a PX4 SITL simulator (TCP 4560, lockstep)",
        description="Listen for PX4 SITL (simulator_mavlink) on TCP HOST:4560+N, run PX4's "
        "lockstep protocol (HIL_SENSOR 250 Hz, HIL_GPS 10 Hz, HIL_STATE_QUATERNION on request) "
        "and fly the octorotor from HIL_ACTUATOR_CONTROLS. Logs: DIR/log.csv, DIR/events.log.")
    _add_sim_options(p, default_speed=0.0)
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
    p.set_defaults(func=cmd_plant)

    a = subparsers.add_parser("airframe", help="airframe file generators")
    asub = a.add_subparsers(dest="airframe_command", metavar="TARGET")
    asub.required = True
    ap = asub.add_parser(
        "px4", help="generate the PX4 airframe files (SITL + Pixhawk) from the YAML",
        description="Write init.d-posix/airframes/<ID>_<model> (+ .post) and "
        "init.d/airframes/<ID>_<model> from the airframe YAML's geometry, coefficients, "
        "actuator map and px4: section.")
    ap.add_argument("--airframe", metavar="PATH", help="airframe YAML (default: the "
                    "repository's airframe/octo_mini.yaml)")
    ap.add_argument("--out", metavar="DIR", help="output directory (default: px4/ next to the "
                    "YAML, i.e. airframe/px4)")
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 when the files in DIR are stale")
    ap.set_defaults(func=cmd_airframe_px4)

    x = subparsers.add_parser(
        "px4", help="start the plant and a PX4 SITL build together",
        description="Start `octo-sitl plant` and PX4 (PX4_SYS_AUTOSTART=<ID>, fresh run "
        "directory, our airframe in an overlay of the build's etc), forward PX4's console to "
        "RUN/px4.log, stop both on Ctrl-C or when PX4 exits. Ground station: UDP 14550; "
        "MAVSDK/offboard: UDP 14540+N.")
    x.add_argument("--px4-build", required=True, metavar="PATH",
                   help="PX4 build directory (build/px4_sitl_default) or PX4-Autopilot checkout")
    _add_sim_options(x, default_speed=1.0)
    x.add_argument("--run-dir", metavar="DIR", help="fresh directory for this run (default "
                   "runs/px4-YYYYmmdd-HHMMSS)")
    x.add_argument("--console", action="store_true", help="also echo PX4's console here")
    x.set_defaults(func=cmd_px4)


def _airframe(args: argparse.Namespace):
    from octo_sitl.vehicle.airframe import load_airframe

    return load_airframe(args.airframe)


def _plant_config(args: argparse.Namespace):
    from octo_sitl.sim.plant_runner import PlantConfig

    if not 0 <= args.instance <= 255:
        raise ConfigError(f"--instance must be in [0, 255], got {args.instance}")
    port = getattr(args, "port", None)
    cfg = PlantConfig(
        host=getattr(args, "host", "127.0.0.1"),
        port=PX4_SIM_PORT + args.instance if port is None else port,
        speed=args.speed,
        physics_rate=args.physics_rate,
        motor_time_constant=args.motor_tau,
        noise=not args.no_noise,
        seed=args.seed,
        home=parse_home(args.home) if args.home else PX4_HOME,
        stall_timeout=args.stall_timeout,
        on_stall=args.on_stall,
        boot_wait=getattr(args, "boot_wait", None),
        write_log=not getattr(args, "no_log", False),
        log_rate=args.log_rate,
        once=getattr(args, "once", False),
        duration=getattr(args, "duration", None),
    )
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {args.seed}")
    cfg.validate()
    return cfg


def cmd_plant(args: argparse.Namespace) -> int:
    """`octo-sitl plant`."""
    from octo_sitl.cli_stack import settle_for_loop
    from octo_sitl.px4.launcher import install_sigterm_as_interrupt
    from octo_sitl.sim.plant_runner import EventLog, PlantRunner, default_log_dir

    cfg = _plant_config(args)
    af = _airframe(args)
    log_dir = Path(args.log_dir) if args.log_dir else default_log_dir()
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
        runner.close()
        events.close()


def cmd_airframe_px4(args: argparse.Namespace) -> int:
    """`octo-sitl airframe px4`."""
    from octo_sitl.px4.airframe_files import (
        airframe_files,
        default_out_dir,
        stale_files,
        write_files,
    )

    af = _airframe(args)
    files = airframe_files(af)
    out = Path(args.out) if args.out else default_out_dir(af)
    if args.check:
        stale = stale_files(files, out)
        for rel in stale:
            print(f"stale: {out / rel} (run `octo-sitl airframe px4`)")
        if not stale:
            print(f"up to date: {len(files)} files in {out}")
        return 1 if stale else 0
    for path in write_files(files, out):
        print(path)
    return 0


def cmd_px4(args: argparse.Namespace) -> int:
    """`octo-sitl px4 --px4-build PATH`."""
    from octo_sitl.px4.launcher import Px4Build, Px4Launcher, install_sigterm_as_interrupt

    build = Px4Build.find(args.px4_build)
    cfg = _plant_config(args)
    af = _airframe(args)
    launcher = Px4Launcher(build, af, cfg, instance=args.instance,
                           run_dir=Path(args.run_dir) if args.run_dir else None,
                           console=sys.stdout if args.console else None,
                           echo_events=not args.quiet)
    install_sigterm_as_interrupt()
    return launcher.run()


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (the lead wires `register` into `octo-sitl`)."""
    parser = argparse.ArgumentParser(prog="octo-sitl", description="octo-sitl PX4 bridge")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    register(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"octo-sitl: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
