"""`octo-sitl stack --vehicles N`: one swarm plant, N autopilots (ours, or N real PX4
instances) and N companions, each flying its formation slot; one run folder (docs/swarm.md).

Processes: `plant --vehicles N` (vehicle i on the plant port + i), autopilot i as PX4
instance base + i (system id base + i + 1; ours: `autopilot --instance base+i`, PX4:
`px4 --vehicles N --instance base`), companion i on vehicle i's API port with `--slot i`.
Every companion begins its pre-flight at the same sim time (`START_S`), so the N vehicles arm
together and fly the formation on one clock (in lockstep: deterministically).

Run folder: vehicle-<i>/ (log.csv and metrics.json: the plant's truth on the companion's
clock, as a single `stack` writes them; plant/, autopilot/ or px4.ulg, companion/: each
process's own logs), plant/events.log (the world's events: vehicle contacts and collisions),
formation.json (the formation every process flew), swarm.json, swarm.png, swarm.gif.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from octo_sitl.cli import children
from octo_sitl.cli.common import CPU_ENV, EXIT_FLIGHT, EXIT_LINK, free_ports
from octo_sitl.errors import ConfigError

# Sim time (s) at which every companion begins its pre-flight: our autopilot is healthy at
# about 2 s in lockstep (GPS or motion capture), PX4 v1.15.4 about 4-6 s after its boot.
START_S = {"octo": 4.0, "px4": 12.0}


def add_swarm_options(s: argparse.ArgumentParser) -> None:
    """--vehicles, --formation, --no-separation-check, --downwash of `stack`."""
    from octo_sitl.cli.fly_swarm import vehicles

    s.add_argument("--vehicles", type=vehicles, default=1, metavar="N",
                   help="N vehicles in one plant, N autopilots (PX4 instances base+i) and N "
                   "companions, each flying slot i of the formation (default: the built-in "
                   "circle around the scenario's reference point; docs/swarm.md)")
    s.add_argument("--formation", metavar="FILE",
                   help="with --vehicles: formation YAML (docs/swarm.md)")
    s.add_argument("--no-separation-check", action="store_true",
                   help="with --vehicles: fly a formation the planner refuses (the hulls "
                   "then meet: contacts and collisions are reported)")
    s.add_argument("--downwash", action="store_true",
                   help="with --vehicles: the momentum-theory wake on a vehicle below another")
    s.add_argument("--start-at", type=float, metavar="S",
                   help="with --vehicles: sim time at which every companion begins its "
                   "pre-flight (default 4 s with our autopilot, 12 s with PX4)")


def is_swarm(args: argparse.Namespace) -> bool:
    """Whether `stack` runs the swarm (one vehicle without a formation: today's stack)."""
    return args.vehicles > 1 or args.formation is not None


def _check_options(args: argparse.Namespace) -> None:
    """One-line errors for the single stack's options the swarm does not take."""
    for opt in ("api_port", "cpu", "payload", "extra_latency"):
        if getattr(args, opt, None) is not None:
            raise ConfigError(f"--{opt.replace('_', '-')} is not for stack --vehicles")
    if args.start_at is not None and not 0.0 <= args.start_at <= 600.0:  # also NaN
        raise ConfigError(f"--start-at must be in [0, 600] s, got {args.start_at}")


def _formation_json(formation) -> dict:
    """The formation as formation YAML (JSON is YAML): what every child loads."""
    slots = []
    for s in formation.slots:
        d: dict = {"north_m": s.north, "east_m": s.east}
        if s.altitude is not None:
            d["altitude_m"] = s.altitude
        if s.changes:
            d["changes"] = [{"t_s": c.t, ("north_m" if c.axis == "x" else "east_m"): c.value}
                            for c in s.changes]
        slots.append(d)
    return {"name": formation.name, "min_separation_m": formation.min_separation,
            "slots": slots}


def _free_tcp_block(n: int, tries: int = 200) -> int:
    """The first of n consecutive free TCP ports on 127.0.0.1 (the plant's vehicle ports)."""
    rng = random.Random()
    for _ in range(tries):
        base = rng.randrange(20000, 60000 - n)
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise ConfigError(f"no {n} consecutive free TCP ports found")


@dataclass(frozen=True)
class _Outcome:
    """A vehicle's crash as swarm_metrics reads it."""

    crash_time: float | None = None
    crash_reason: str = ""


@dataclass(frozen=True)
class _Contact:
    """A vehicle-vehicle contact from the plant's events.log, on the swarm's clock."""

    t: float
    i: int
    j: int
    speed: float
    striker: int
    crash: bool


_CONTACT = re.compile(r" sim=([0-9.]+)s (crash|contact): vehicles (\d+) and (\d+) "
                      r"(?:collided|touched) at ([0-9.]+) m/s(?:.*vehicle (\d+) struck)?")


def _contacts(events_log: Path, t0: float) -> list[_Contact]:
    """The world's vehicle contacts and collisions (plant/events.log), t from `t0` (s)."""
    text = events_log.read_text(errors="replace") if events_log.is_file() else ""
    out = []
    for m in _CONTACT.finditer(text):
        out.append(_Contact(float(m.group(1)) - t0, int(m.group(3)), int(m.group(4)),
                            float(m.group(5)), int(m.group(6) or -1), m.group(2) == "crash"))
    return out


def cmd_stack_swarm(args: argparse.Namespace) -> int:
    """`octo-sitl stack --vehicles N`."""
    from octo_sitl.cli.common import load_flight, load_world_option, mocap_argv, mocap_config
    from octo_sitl.cli.fault_wind import fault_wind_argv
    from octo_sitl.cli.fly_swarm import plan
    from octo_sitl.run_dir import absolute, make_run_dir

    _check_options(args)
    px4 = args.autopilot == "px4"
    n = args.vehicles
    airframe, scenario = load_flight(args)[:2]
    world = load_world_option(args, airframe)
    mocap_config(args)
    # The planner check before anything starts (one line, exit 2, no run folder).
    formation, planned = plan(args, airframe, scenario)
    base = args.instance
    if px4:
        from octo_sitl.sim.px4_launcher import Px4Build, instance_free

        build = Px4Build.find(args.px4_build)
        if base is None:
            base = next((b for b in range(0, 100 - n)
                         if all(instance_free(b + i) for i in range(n))), None)
            if base is None:
                raise ConfigError(f"no {n} consecutive free PX4 instances")
    elif base is not None and base + n - 1 > 254:
        raise ConfigError(f"--instance {base} with --vehicles {n}: system ids beyond 255")
    start_s = START_S[args.autopilot] if args.start_at is None else args.start_at
    fork = children.can_fork()
    if fork:
        children.preload({"plant", "companion"} | (set() if px4 else {"autopilot"}))
        import octo_sitl.report.run_folder  # noqa: F401
        import octo_sitl.report.swarm_report  # noqa: F401
    out = make_run_dir(args.out, "stack")
    form_file = out / "formation.json"
    form_file.write_text(json.dumps(_formation_json(formation), indent=1) + "\n")

    common = ["--airframe", str(absolute(args.airframe))] if args.airframe else []
    key = ["--signing-key", args.signing_key] if args.signing_key else []
    sensors = ([] if args.seed is None else ["--seed", str(args.seed)]) + \
        (["--no-noise"] if args.no_noise else []) + \
        ([] if world is None else ["--world", args.world]) + mocap_argv(args)
    no_gps = world is not None and not world.has_gps
    swarm = ["--vehicles", str(n), "--formation", str(form_file), "--no-separation-check"]
    if args.downwash:
        swarm.append("--downwash")

    gcs_sink = None
    if px4:
        plant_port = 4560 + base
        api_ports = [14540 + base + i for i in range(n)]
        gcs_port = 14550
    else:
        plant_port = 4560 + base if base is not None else _free_tcp_block(n)
        if base is not None and args.realtime:
            api_ports = [14540 + base + i for i in range(n)]
        else:
            api_ports = free_ports(*[socket.SOCK_DGRAM] * n)
        if args.gcs_port:
            gcs_port = args.gcs_port
        elif args.realtime:
            gcs_port = 14550
        else:  # a socket of ours that is never read (see the single stack)
            gcs_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            gcs_sink.bind(("127.0.0.1", 0))
            gcs_port = gcs_sink.getsockname()[1]
    roles: list[tuple[str, list[str]]] = []
    if px4:
        if args.gcs_port:
            raise ConfigError("--gcs-port is not for --autopilot px4 (PX4 sends to UDP 14550)")
        roles.append(("px4", ["px4", "--px4-build", str(build.root), "--instance", str(base),
                              "--run-dir", str(out / "px4"), "--log-dir", str(out / "plant"),
                              "--speed", "1", "--quiet", *swarm, *common, *sensors,
                              *fault_wind_argv(args)]))
    else:
        roles.append(("plant", ["plant", "--port", str(plant_port), "--log-dir",
                                str(out / "plant"), "--once", "--speed",
                                "1" if args.realtime else "0", "--quiet", *swarm, *common,
                                *sensors, *fault_wind_argv(args)]))
        if no_gps:
            from octo_sitl.cli.stack import _write_indoor_params

            for i in range(n):
                _write_indoor_params(out / f"vehicle-{i}" / "autopilot" / "params.json",
                                     airframe, world, mocap_config(args))
        locals_ = free_ports(*[socket.SOCK_DGRAM] * (2 * n)) if base is None else None
        for i in range(n):
            ap = ["autopilot", "--instance", str(i if base is None else base + i),
                  "--plant-port", str(plant_port + i), "--gcs-port", str(gcs_port),
                  "--api-port", str(api_ports[i]),
                  "--params", str(out / f"vehicle-{i}" / "autopilot" / "params.json"),
                  "--log-dir", str(out / f"vehicle-{i}" / "autopilot"), "--quiet",
                  "--deterministic", *common, *key]
            if locals_ is not None:
                ap += ["--gcs-local-port", str(locals_[2 * i]),
                       "--api-local-port", str(locals_[2 * i + 1])]
            if args.realtime:
                from octo_sitl.cli.stack import REALTIME_LAG_STEPS

                ap += ["--sync-lag-steps", str(REALTIME_LAG_STEPS)]
            roles.append((f"autopilot-{i}", ap))
    from octo_sitl.cli.stack import companion_flight_argv

    for i in range(n):
        comp = ["companion", "--connect", f"udpin:127.0.0.1:{api_ports[i]}", "--output",
                args.output, "--out", str(out / f"vehicle-{i}" / "companion"),
                "--vehicles", str(n), "--slot", str(i), "--formation", str(form_file),
                "--start-at", f"{start_s:g}", "--no-figures", *common, *key,
                *companion_flight_argv(args, no_gps)]
        roles.append((f"companion-{i}", comp))

    who = f"PX4 instances {base}..{base + n - 1}" if px4 else "our autopilots"
    print(f"octo-sitl stack: {n} vehicles in formation '{formation.name}' (minimum separation "
          f"{formation.min_separation:.2f} m"
          + ("; separation check off" if planned is None else
             f"; planned closest {planned.distance:.2f} m") + f"); plant tcp:{plant_port}.."
          f"{plant_port + n - 1}, {who}"
          f" GCS udp:{gcs_port}, API udp:{api_ports[0]}.., "
          f"{'real time' if args.realtime else 'deterministic lockstep'}, companions start "
          f"at {start_s:g} s -> {out}", flush=True)
    env = dict(os.environ)
    env.pop(CPU_ENV, None)  # N chains run side by side: let the OS place them
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    procs: list[children.Child] = []
    code, wall = _run(roles, procs, out, env, fork, grace=15.0 if px4 else 5.0)
    if gcs_sink is not None:
        gcs_sink.close()
    if px4:
        _copy_ulogs(out, n)
    if code not in (0, EXIT_FLIGHT, 130):
        from octo_sitl.cli.stack import _failure_lines

        for p in procs:
            for line in _failure_lines(p):
                print(line, file=sys.stderr)
    if code in (0, EXIT_FLIGHT):
        merged = _report(out, args, (airframe, scenario), formation, planned, world, wall)
        code = code or merged
    print(f"octo-sitl stack: done in {wall:.1f} s wall (exit {code}); logs in {out}")
    return code


def _run(roles: list[tuple[str, list[str]]], procs: list[children.Child], out: Path,
         env: dict, fork: bool, grace: float) -> tuple[int, float]:
    """Start every role (into `procs`), wait for every companion, stop them all (also when
    one fails and on Ctrl-C); (exit code, wall s)."""
    wall0 = time.perf_counter()
    code = 0
    try:
        for name, argv in roles:
            try:
                procs.append(children.start(name, argv, out, env, fork))
            except OSError as e:
                print(f"octo-sitl stack: cannot start the {name}: {e}", file=sys.stderr)
                code = EXIT_LINK
                break
        comps = [p for p in procs if p.name.startswith("companion-")]
        others = [p for p in procs if not p.name.startswith("companion-")]
        while code == 0:
            ended = [p.poll() for p in comps]
            failed = [c for c in ended if c not in (None, 0)]
            if all(c is not None for c in ended) or failed:
                code = max(failed, key=lambda c: c != EXIT_FLIGHT) if failed else 0
                if failed and any(c is None for c in ended):
                    print("octo-sitl stack: a companion failed (exit "
                          f"{code}); stopping the others", file=sys.stderr)
                break
            dead = [p for p in others if p.poll() is not None]
            if dead:
                print(f"octo-sitl stack: {dead[0].name} exited with code {dead[0].poll()} "
                      f"(see {dead[0].log}); stopping the others", file=sys.stderr)
                code = EXIT_LINK
                break
            next(p for p, c in zip(comps, ended, strict=True) if c is None).wait(0.5)
    except KeyboardInterrupt:
        print("octo-sitl stack: interrupted, stopping", file=sys.stderr)
        code = 130
    finally:
        children.stop(procs, grace=grace)
    return code, time.perf_counter() - wall0


def _report(out: Path, args: argparse.Namespace, flight: tuple, formation, planned, world,
            wall: float) -> int:
    """Per-vehicle truth logs and metrics (as a single stack's), swarm.json/png/gif."""
    import numpy as np

    from octo_sitl.cli.stack import _merge_truth
    from octo_sitl.log import FlightLog
    from octo_sitl.report.swarm_report import (
        SWARM_ANIMATION,
        SWARM_FIGURE,
        SWARM_JSON,
        swarm_metrics,
        write_swarm_animation,
        write_swarm_figure,
        write_swarm_json,
    )

    airframe = flight[0]
    n = formation.n
    quiet = argparse.Namespace(**dict(vars(args), no_figures=True))
    code = 0
    logs, outcomes, t0s = [], [], []
    for i in range(n):
        vdir = out / f"vehicle-{i}"
        src = out / "plant" / f"vehicle-{i}"
        if src.is_dir():  # the plant's truth into the vehicle's folder
            shutil.move(str(src), str(vdir / "plant"))
        comp_log = vdir / "companion" / "log.csv"
        if not comp_log.is_file():
            print(f"octo-sitl stack: vehicle {i}: no companion log", file=sys.stderr)
            return EXIT_LINK
        merged = _merge_truth(vdir, quiet, flight)
        code = code or merged
        meta = json.loads((vdir / "companion" / "metrics.json").read_text())["run"]
        t0s.append(meta["start_time_usec"] * 1e-6)
        log = FlightLog.read_csv(vdir / "log.csv")
        # World frame (from the formation's origin): the truth at arming was the log's origin.
        truth = FlightLog.read_csv(vdir / "plant" / "log.csv")
        j0 = min(int(np.searchsorted(truth["t"], t0s[-1])), len(truth) - 1)
        start = [float(truth[a][j0]) - float(truth[a][0]) + p
                 for a, p in zip("xyz", _start_offset(formation, i), strict=True)]
        data = log.data.copy()
        for k, a in enumerate("xyz"):
            for c in (a, f"{a}_ref"):
                data[:, log.columns.index(c)] += start[k]
        data[:, log.columns.index("t")] += t0s[-1]
        logs.append(FlightLog(log.columns, data))
        m = json.loads((vdir / "metrics.json").read_text())
        o = m.get("outcome", {})
        outcomes.append(_Outcome(o.get("crash_time") if o.get("crashed") else None,
                                 o.get("crash_reason") or ""))
    t_ref = min(t0s)
    for lg in logs:
        lg.data[:, lg.columns.index("t")] -= t_ref
    contacts = _contacts(out / "plant" / "events.log", t_ref)
    run = {"command": "stack", "vehicles": n, "autopilot": args.autopilot,
           "formation": formation.name, "formation_source": formation.source,
           "downwash": args.downwash, "separation_check": planned is not None,
           "planned_closest_m": None if planned is None else planned.distance,
           "seed": args.seed, "realtime": bool(args.realtime), "wall_time_s": wall,
           "arming_times_s": t0s, "state_source": "plant truth (vehicle-<i>/plant/log.csv)"}
    metrics = swarm_metrics(logs, outcomes, contacts,
                            sum(1 for c in contacts if not c.crash), formation.min_separation,
                            run)
    write_swarm_json(metrics, out / SWARM_JSON)
    if not args.no_figures:
        write_swarm_figure(logs, out / SWARM_FIGURE, hull_radius=airframe.hull_radius,
                           world=world)
        if write_swarm_animation(logs, out / SWARM_ANIMATION,
                                 hull_radius=airframe.hull_radius, world=world) is None:
            print("octo-sitl stack: no animation: Pillow is not installed", file=sys.stderr)
    _print_summary(metrics)
    if metrics["collisions"] or metrics["crashed_vehicles"]:
        return EXIT_FLIGHT
    return code


def _copy_ulogs(out: Path, n: int) -> None:
    """PX4 instance i's flight log(s) (px4/rootfs[-i]/log/<date>/<time>.ulg, as `px4
    --vehicles` names the working directories) copied to vehicle-<i>/px4.ulg (px4-2.ulg, ...
    for more than one)."""
    for i in range(n):
        root = out / "px4" / ("rootfs" if i == 0 else f"rootfs-{i}")
        vdir = out / f"vehicle-{i}"
        vdir.mkdir(parents=True, exist_ok=True)
        for k, src in enumerate(sorted(root.glob("log/*/*.ulg"))):
            shutil.copy2(src, vdir / ("px4.ulg" if k == 0 else f"px4-{k + 1}.ulg"))


def _start_offset(formation, i: int) -> tuple[float, float, float]:
    """Vehicle i's start (m, NED) from the formation's origin: its slot's offset at t = 0."""
    s = formation.slots[i]
    return (s.north, s.east, 0.0)


def _print_summary(metrics: dict) -> None:
    from octo_sitl.report.swarm_report import summary_lines

    for line in summary_lines(metrics, "truth RMSE to its slot"):
        print(line)
