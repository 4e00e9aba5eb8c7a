"""`octo-sitl campaign`: Monte Carlo flights of the in-process loop on a local process pool,
Ray or Dask (octo_sitl/campaign/)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from octo_sitl.cli.common import EXIT_LINK, positive


def register(sub) -> None:
    p = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign: sampled flights on a process pool, Ray or Dask",
        description="Fly N flights of the in-process loop with inputs sampled per flight "
                    "from SPEC.yaml (seeded; without SPEC the built-in default around the "
                    "paper's Table 6), write DIR/results.csv as each flight ends, then "
                    "DIR/summary.json and plots. A rerun into DIR flies only what is missing "
                    "(and the flights whose row is an error). Exit 0: every flight flew; 1: "
                    "some are error rows; 2: bad input or DIR busy; 3: cluster unreachable "
                    "or lost (DIR resumable).",
    )
    p.add_argument("spec", nargs="?", metavar="SPEC.yaml", help="campaign SPEC (default: "
                   "the built-in one, README 'Campaigns')")
    p.add_argument("--flights", type=positive(int), required=True, metavar="N",
                   help="number of flights (0..N-1)")
    p.add_argument("--engine", choices=("local", "ray", "dask"), default="local",
                   help="local process pool (default), or a Ray / Dask cluster")
    p.add_argument("--address", metavar="ADDR",
                   help="cluster to use (Ray: auto or the head's host:6379; Dask: "
                        "tcp://host:8786); default: start a local one")
    p.add_argument("--workers", type=positive(int), metavar="N",
                   help="worker processes for local engines (default: the cores available)")
    p.add_argument("--batch", type=positive(int), default=1, metavar="N",
                   help="local engine: up to N flights a worker flies together in the "
                        "batched kernel (default 1: one at a time)")
    p.add_argument("--out", required=True, metavar="DIR", help="campaign folder")
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    p.set_defaults(func=cmd_campaign)


def cmd_campaign(args: argparse.Namespace) -> int:
    """`octo-sitl campaign`."""
    from octo_sitl.campaign.campaign import run_campaign
    from octo_sitl.campaign.engines import ClusterError
    from octo_sitl.campaign.spec import load_spec

    spec = load_spec(args.spec)
    try:
        # Absolute: Ray's and Dask's workers need not share this process's current directory.
        run = run_campaign(spec, args.flights, Path(args.out).absolute(), engine=args.engine,
                           workers=args.workers, address=args.address,
                           plots=not args.no_plots, batch=args.batch)
    except ClusterError as e:
        # One line, then out at once: the folder is consistent (rows whole, summary.json
        # replaced), and a cluster client's exit hooks would wait on the lost cluster.
        sys.stderr.write(f"octo-sitl campaign: error: {e}\n")
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(EXIT_LINK)
    s = run.summary
    counts = ", ".join(f"{k} {v}" for k, v in s["outcomes"].items() if v)
    if run.flown:
        rate = run.flown / run.wall_s if run.wall_s > 0 else 0.0
        flew = (f"flew {run.flown} in {run.wall_s:.1f} s = {rate * 3600:,.0f} flights/h on "
                f"{args.engine}")
    else:
        flew = "nothing to fly"
    print(f"campaign: {s['completed']} of {s['flights']} flights completed, {s['failed']} "
          f"failed ({counts}); {flew}; {args.out}/results.csv, summary.json and "
          f"{len(run.plots)} plots")
    if s["failed"]:
        print(f"campaign: {s['failed']} flights are error rows (see the error column); a "
              "rerun flies them again", file=sys.stderr)
        return 1
    return 0
