"""`octo-sitl autopilot`: the MAVLink autopilot standing in for PX4 (docs/autopilot.md)."""

from __future__ import annotations

import argparse
import sys

from octo_sitl.cli.common import parse_signing_key, settle_for_loop
from octo_sitl.errors import ConfigError

MAX_INSTANCE = 254  # MAV_SYS_ID = N + 1 must fit 1..255


def instance_ports(n: int) -> dict[str, int]:
    """The ports of PX4 SITL instance `n` (PX4 v1.15 ROMFS init.d-posix/px4-rc.mavlink and
    px4-rc.simulator): simulator TCP 4560+n, GCS link local 18570+n sending to 14550 (every
    instance's GCS link goes to 14550), API link local 14580+n sending to 14540+n (14549 for
    n > 9, where PX4 avoids overlapping ports). ConfigError outside 0..MAX_INSTANCE."""
    if not 0 <= n <= MAX_INSTANCE:
        raise ConfigError(f"--instance must be in [0, {MAX_INSTANCE}] (system id N+1), got {n}")
    return {"plant_port": 4560 + n, "gcs_port": 14550, "api_port": 14540 + n if n <= 9 else 14549,
            "gcs_local_port": 18570 + n, "api_local_port": 14580 + n}


def register(subparsers) -> None:
    """Add `autopilot` to an argparse subparsers object."""
    a = subparsers.add_parser(
        "autopilot", help="a MAVLink autopilot standing in for PX4 (flies the plant)",
        description="Connect to the plant as PX4 SITL does (TCP, lockstep), estimate the state "
        "from HIL_SENSOR / HIL_GPS, fly with the fuzzy-PIV cascade, and talk to ground "
        "stations (UDP 14550) and APIs such as MAVSDK (UDP 14540) like PX4 SITL "
        "(docs/autopilot.md).")
    a.add_argument("--plant-host", default="127.0.0.1", help="plant address (default 127.0.0.1)")
    a.add_argument("--plant-port", type=int, metavar="P", help="plant TCP port (default 4560+N)")
    a.add_argument("--instance", type=int, default=0, metavar="N",
                   help="PX4 SITL instance N: every port and the system id as PX4 instance N "
                   "(plant 4560+N, GCS local 18570+N, API local 14580+N, API remote "
                   "14540+N, GCS remote 14550, system id N+1); port options override")
    a.add_argument("--host", default="127.0.0.1",
                   help="address the GCS/API links send to and bind (default 127.0.0.1)")
    a.add_argument("--gcs-port", type=int, metavar="P",
                   help="GCS UDP port we send to (default 14550, for every instance as PX4)")
    a.add_argument("--api-port", type=int, metavar="P",
                   help="API UDP port we send to (default 14540+N; 14549 for N > 9, as PX4)")
    a.add_argument("--gcs-local-port", type=int, metavar="P",
                   help="our UDP port of the GCS link (default 18570+N, as PX4 SITL)")
    a.add_argument("--api-local-port", type=int, metavar="P",
                   help="our UDP port of the API link (default 14580+N, as PX4 SITL)")
    a.add_argument("--airframe", metavar="FILE", help="airframe YAML")
    a.add_argument("--params", metavar="FILE", help="parameter file (persisted on change)")
    a.add_argument("--signing-key", metavar="KEY",
                   help="MAVLink 2 signing on the GCS/API links: 64 hex digits or a passphrase")
    a.add_argument("--deterministic", action="store_true",
                   help="wait each step for the offboard setpoint stamped with that step's time")
    a.add_argument("--sync-lag-steps", type=int, default=0, metavar="N",
                   help="with --deterministic: wait only for a setpoint stamped at most N "
                   "4 ms steps before the step (default 0; `stack --realtime` uses 2: a "
                   "companion late by more holds sim time instead of starving the controls)")
    a.add_argument("--on-drop", choices=("exit", "reconnect"), default="exit",
                   help="when the plant connection drops")
    a.add_argument("--log-dir", metavar="DIR", help="events.log, estimate.csv and the ULog "
                   "files (DIR/log/<date>/<time>.ulg, served over MAVLink) here")
    a.add_argument("--quiet", action="store_true", help="no events on stderr")
    a.set_defaults(func=cmd_autopilot)


def cmd_autopilot(args: argparse.Namespace) -> int:
    """`octo-sitl autopilot`."""
    from octo_sitl.run_dir import absolute
    from octo_sitl.sim.autopilot_runner import AutopilotConfig, run_autopilot

    reason: list[str] = []  # run_autopilot appends why it returned non-zero
    ports = instance_ports(args.instance)
    for name, value in (("plant_port", args.plant_port), ("gcs_port", args.gcs_port),
                        ("api_port", args.api_port), ("gcs_local_port", args.gcs_local_port),
                        ("api_local_port", args.api_local_port)):
        if value is not None:
            if not 0 <= value <= 65535:
                opt = "--" + name.replace("_", "-")
                raise ConfigError(f"{opt} must be in [0, 65535], got {value}")
            ports[name] = value

    config = AutopilotConfig(
        host=args.plant_host,
        port=ports["plant_port"],
        airframe=absolute(args.airframe) if args.airframe else None,
        param_file=absolute(args.params) if args.params else None,
        gcs_port=ports["gcs_port"],
        api_port=ports["api_port"],
        gcs_local_port=ports["gcs_local_port"],
        api_local_port=ports["api_local_port"],
        system_id=args.instance + 1,
        gcs_host=args.host,
        signing_key=parse_signing_key(args.signing_key),
        deterministic=args.deterministic,
        sync_lag_steps=args.sync_lag_steps,
        on_drop=args.on_drop,
        log_dir=absolute(args.log_dir) if args.log_dir else None,
        quiet=args.quiet,
    )
    code = int(run_autopilot(config, reason=reason, on_ready=settle_for_loop) or 0)
    if code and reason:
        print(f"octo-sitl autopilot: error: {reason[0]}", file=sys.stderr)
    return code
