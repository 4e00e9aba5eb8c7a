"""`octo-sitl autopilot`: the MAVLink autopilot standing in for PX4 (docs/autopilot.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from octo_sitl.cli.common import parse_signing_key, settle_for_loop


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
    a.add_argument("--instance", type=int, default=0, metavar="N", help="instance (port 4560+N)")
    a.add_argument("--host", default="127.0.0.1",
                   help="address the GCS/API links send to and bind (default 127.0.0.1)")
    a.add_argument("--gcs-port", type=int, default=14550, metavar="P", help="GCS UDP port")
    a.add_argument("--api-port", type=int, default=14540, metavar="P", help="API UDP port")
    a.add_argument("--gcs-local-port", type=int, default=18570, metavar="P",
                   help="our UDP port of the GCS link (default 18570, as PX4 SITL)")
    a.add_argument("--api-local-port", type=int, default=14580, metavar="P",
                   help="our UDP port of the API link (default 14580, as PX4 SITL)")
    a.add_argument("--airframe", metavar="FILE", help="airframe YAML")
    a.add_argument("--params", metavar="FILE", help="parameter file (persisted on change)")
    a.add_argument("--signing-key", metavar="KEY",
                   help="MAVLink 2 signing on the GCS/API links: 64 hex digits or a passphrase")
    a.add_argument("--deterministic", action="store_true",
                   help="wait each step for the offboard setpoint stamped with that step's time")
    a.add_argument("--on-drop", choices=("exit", "reconnect"), default="exit",
                   help="when the plant connection drops")
    a.add_argument("--log-dir", metavar="DIR", help="events.log, estimate.csv and the ULog "
                   "files (DIR/log/<date>/<time>.ulg, served over MAVLink) here")
    a.add_argument("--quiet", action="store_true", help="no events on stderr")
    a.set_defaults(func=cmd_autopilot)


def cmd_autopilot(args: argparse.Namespace) -> int:
    """`octo-sitl autopilot`."""
    from octo_sitl.autopilot.runner import AutopilotConfig, run_autopilot

    reason: list[str] = []  # run_autopilot appends why it returned non-zero

    config = AutopilotConfig(
        host=args.plant_host,
        port=args.plant_port if args.plant_port is not None else 4560 + args.instance,
        airframe=Path(args.airframe) if args.airframe else None,
        param_file=Path(args.params) if args.params else None,
        gcs_port=args.gcs_port,
        api_port=args.api_port,
        gcs_local_port=args.gcs_local_port,
        api_local_port=args.api_local_port,
        gcs_host=args.host,
        signing_key=parse_signing_key(args.signing_key),
        deterministic=args.deterministic,
        on_drop=args.on_drop,
        log_dir=Path(args.log_dir) if args.log_dir else None,
        quiet=args.quiet,
    )
    code = int(run_autopilot(config, reason=reason, on_ready=settle_for_loop) or 0)
    if code and reason:
        print(f"octo-sitl autopilot: error: {reason[0]}", file=sys.stderr)
    return code
