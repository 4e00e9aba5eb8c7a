"""`octo-sitl airframe px4`: the PX4 airframe files (SITL + Pixhawk) from the YAML."""

from __future__ import annotations

import argparse
from pathlib import Path

from octo_sitl.cli.common import add_mocap_options, load_airframe_option, mocap_config


def register(subparsers) -> None:
    """Add `airframe px4` to an argparse subparsers object."""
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
    ap.add_argument("--positioning", choices=("gps", "mocap", "flow"), default="gps",
                    help="EKF2 settings of the SITL .post file: gps (default, outdoors), mocap "
                    "(motion capture as external vision, no GPS) or flow (optical flow + range, "
                    "no GPS); `px4 --world` chooses it from the world (docs/positioning.md)")
    add_mocap_options(ap, gps=False)
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 when the files in DIR are stale")
    ap.set_defaults(func=cmd_airframe_px4)


def cmd_airframe_px4(args: argparse.Namespace) -> int:
    """`octo-sitl airframe px4`."""
    from octo_sitl.px4.airframe_files import (
        airframe_files,
        default_out_dir,
        stale_files,
        write_files,
    )

    af = load_airframe_option(args)
    files = airframe_files(af, args.positioning, mocap_config(args))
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
