"""Run MAVSDK-Python's published examples, unchanged, against real PX4 and against our autopilot.

    python tools/mavsdk_examples.py [--px4-build DIR] [--only NAME,...] [--against px4,ours]
                                    [--out DIR] [--instance N|auto] [--grpc-python PATH]

Each example gets one fresh vehicle on PX4 instance 0's ports (the examples connect to
`udpin://0.0.0.0:14540`, as a user runs them): `octo-sitl px4` (our plant + real PX4 v1.15.4)
or `octo-sitl plant` + `octo-sitl autopilot`, at real time (the examples sleep on the wall
clock). The examples are written for MAVSDK-Python's gRPC API (`mavsdk<4`, with its own
mavsdk_server), which the project's `mavsdk` 4.x native binding does not have, so they run in a
venv of their own (`~/.cache/octo-sitl/venv-mavsdk-grpc-*`, made on first use, or `--grpc-python`).

What counts, per run (printed as a table and written to OUT/examples.json):
- the script: exit code (or "timeout": examples that loop for ever are bounded and judged on
  what they printed), its last line, and whether it printed an error/traceback;
- the vehicle: from the plant's truth log, the highest altitude, the farthest horizontal
  distance from the start, the final position, the largest tilt, crashes (plant events);
- the autopilot: the flight modes it reported (HEARTBEAT on the GCS link, UDP 14550), armed at
  the end, and its STATUSTEXT warnings.
The whole run takes about an hour for both autopilots.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "mavlink_tests"))

from mavsdk_examples import (  # noqa: E402
    APPLICABLE,
    INSTANCE,
    find_examples,
    fly_one,
    grpc_python,
)
from real_px4 import find_px4_build, px4_instance  # noqa: E402

from octo_sitl.sim.px4_launcher import instance_free  # noqa: E402


def _cell(r: dict) -> str:
    if not r:
        return "-"
    where = f"alt {r.get('max_alt_m', '?')} m, {r.get('max_dist_m', '?')} m away"
    crash = f", CRASH x{r['crashes']}" if r.get("crashes") else ""
    return f"exit {r['exit']}{' (error)' if r['error'] else ''}; {where}{crash}"


def _stop_on_sigterm() -> None:
    """SIGTERM (kill, a batch system) stops the run like Ctrl-C, so the vehicle in flight is
    stopped by its context manager instead of living on as an orphan."""
    import signal

    def stop(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)


def main() -> int:
    _stop_on_sigterm()
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--px4-build", help="unpacked PX4 SITL build (default: the tests' .px4/)")
    ap.add_argument("--only", help="comma-separated example names")
    ap.add_argument("--against", default="px4,ours", help="px4, ours or both (px4,ours)")
    ap.add_argument("--out", default=str(REPO / "runs" / "mavsdk-examples"))
    ap.add_argument("--instance", default=str(INSTANCE),
                    help="PX4 instance whose ports the vehicles use (default 0, the examples' "
                         "own; another moves only their connection string to 14540+N; "
                         "auto: a free one held machine-wide, as the tests hold theirs)")
    ap.add_argument("--grpc-python", help="a Python with MAVSDK-Python's gRPC API (mavsdk<4)")
    a = ap.parse_args()
    names = a.only.split(",") if a.only else list(APPLICABLE)
    unknown = [n for n in names if n not in APPLICABLE]
    if unknown:
        print(f"error: not an applicable example: {', '.join(unknown)}", file=sys.stderr)
        return 2
    examples, why = find_examples()
    if examples is None:
        print(f"error: {why}", file=sys.stderr)
        return 2
    against = a.against.split(",")
    build = Path(a.px4_build) if a.px4_build else find_px4_build()[0]
    if "px4" in against and build is None:
        print("error: no PX4 build (--px4-build, or ../shared/px4 for the tests' .px4/)",
              file=sys.stderr)
        return 2
    if a.instance == "auto":
        with px4_instance() as n:
            return run(a, names, against, build, n)
    if not a.instance.isdigit() or not instance_free(int(a.instance)):
        print(f"error: PX4 instance {a.instance}: not a number, or its ports are in use",
              file=sys.stderr)
        return 2
    return run(a, names, against, build, int(a.instance))


def run(a: argparse.Namespace, names: list[str], against: list[str], build: Path | None,
        instance: int) -> int:
    """Fly `names` against each of `against` on PX4 instance `instance`; print the table."""
    print(f"PX4 instance {instance}", file=sys.stderr, flush=True)
    py = grpc_python(a.grpc_python)
    out = Path(a.out).resolve()
    results: dict[str, dict[str, dict]] = {}
    for name in names:
        results[name] = {}
        for who in against:
            print(f"{name} on {who} ...", file=sys.stderr, flush=True)
            results[name][who] = fly_one(name, who, build, py, out / name.replace("/", "_") / who,
                                       instance=instance)
        (out / "examples.json").write_text(json.dumps(results, indent=1, default=str))
    print(f"{'example':32s} | {'PX4 v1.15.4':50s} | ours")
    for name, r in results.items():
        print(f"{name:32s} | {_cell(r.get('px4', {})):50s} | {_cell(r.get('ours', {}))}")
        for who in against:
            rr = r.get(who, {})
            print(f"{'':32s}   {who}: modes {' > '.join(rr.get('modes', []))}; "
                  f"armed at end {rr.get('armed_at_end')}; last: {rr.get('last', '')}")
    print(f"details: {out / 'examples.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
