"""`octo-sitl stack`: plant + autopilot + companion as separate processes on loopback, one
run folder."""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time
from pathlib import Path

from octo_sitl.cli import children
from octo_sitl.cli.common import (
    CPU_ENV,
    EXIT_FLIGHT,
    EXIT_LINK,
    add_flight_options,
    add_mocap_options,
    add_world_option,
    free_ports,
    load_flight,
    load_world_option,
    mocap_argv,
    mocap_config,
)
from octo_sitl.cli.fault_wind import add_fault_wind_options, fault_wind_argv, payload_option
from octo_sitl.errors import ConfigError

# Real time: the companion's setpoint may answer a sample at most this many 4 ms steps old
# (the gain sets tolerate two extra steps, docs/gain_sets.md); later, the autopilot waits.
REALTIME_LAG_STEPS = 2


def register(subparsers) -> None:
    """Add `stack` to an argparse subparsers object."""
    s = subparsers.add_parser(
        "stack", help="plant + autopilot + companion on loopback, one run folder",
        description="Start the plant, the autopilot and the companion as separate processes on "
        "127.0.0.1, fly the scenario, stop them all (at the end, on Ctrl-C, or when one dies).")
    s.add_argument("--realtime", action="store_true",
                   help="free-running at wall-clock speed for a ground station (GCS on UDP "
                   "14550); default: deterministic lockstep, as fast as possible")
    s.add_argument("--autopilot", choices=("octo", "px4"), default="octo",
                   help="octo: octo-sitl's own autopilot (default); px4: a real PX4 SITL build "
                   "(--px4-build) with our airframe, at real time")
    s.add_argument("--px4-build", metavar="PATH", help="PX4 build directory (with --autopilot "
                   "px4): build/px4_sitl_default or the unpacked v1.15.4 SITL")
    s.add_argument("--instance", type=int, metavar="N", help="PX4 instance (with --autopilot "
                   "px4; default: the first whose ports are free); with --vehicles the first "
                   "of N (vehicle i is instance N + i, for our autopilot too)")
    s.add_argument("--output", choices=("actuators", "attitude"), default=None,
                   help="companion output level (default: actuators with our autopilot, "
                   "attitude with PX4, which ignores actuator setpoints)")
    s.add_argument("--extra-latency", type=float, metavar="S",
                   help="the companion holds each setpoint back S s of sim time (default 0)")
    s.add_argument("--setpoint-rate", type=float, metavar="HZ",
                   help="attitude level: the companion's state samples and setpoints per "
                   "second of sim time (default 250: every 4 ms step)")
    s.add_argument("--no-feedforward", action="store_true",
                   help="attitude level: no reference-acceleration feedforward")
    s.add_argument("--seed", type=int, metavar="N", help="sensor noise seed")
    s.add_argument("--no-noise", action="store_true", help="clean sensors")
    s.add_argument("--gcs-port", type=int, metavar="P", help="GCS UDP port")
    s.add_argument("--api-port", type=int, metavar="P", help="API UDP port")
    s.add_argument("--signing-key", metavar="KEY", help="MAVLink 2 signing on the links")
    s.add_argument("--out", metavar="DIR", help="run folder (default runs/stack-<time>)")
    s.add_argument("--cpu", metavar="N|auto|none",
                   help="run the three processes' loops on CPU N (default auto: in lockstep "
                   "the quietest CPU, as the chain is serial; none: let the OS place them)")
    add_flight_options(s)
    add_world_option(s)  # passed to the plant
    add_mocap_options(s, gps=False)  # likewise
    # Rotor faults and the wind model, passed to the plant (octo_sitl/sim/fault_wind_options.py).
    add_fault_wind_options(s, reallocation=False, wind=True)
    # Several vehicles (octo_sitl/cli/stack_swarm.py, docs/swarm.md).
    from octo_sitl.cli.stack_swarm import add_swarm_options

    add_swarm_options(s)
    s.set_defaults(func=cmd_stack)


def _parse_cpu(text: str | None, realtime: bool) -> int | None:
    """The --cpu option: a CPU number, "auto" (deterministic mode: the quietest CPU this
    process may use; real time: none) or "none"."""
    if text is None or text == "auto":
        return None if realtime else _quiet_cpu()
    if text == "none":
        return None
    try:
        cpu = int(text)
    except ValueError:
        raise ConfigError(f"--cpu must be a CPU number, auto or none, got {text!r}") from None
    allowed = _allowed_cpus()
    if allowed is not None and cpu not in allowed:
        raise ConfigError(f"--cpu {cpu}: not one of this process's CPUs "
                          f"({', '.join(map(str, sorted(allowed)))})")
    return cpu


def _allowed_cpus() -> set[int] | None:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return None


def _quiet_cpu(sample_s: float = 0.05) -> int | None:
    """The allowed CPU that was idle the most over `sample_s` (/proc/stat); None where
    affinity cannot be set (one CPU, not Linux). (Pinned beat unpinned when idle and was not
    worse on a loaded 2-CPU VM: tools/bench_stack.py.)"""
    allowed = _allowed_cpus()
    if not allowed or len(allowed) < 2:
        return None

    def ticks() -> dict[int, tuple[int, int]]:
        out = {}
        try:
            with open("/proc/stat") as f:
                for line in f:
                    name, *vals = line.split()
                    if name.startswith("cpu") and name != "cpu":
                        v = [int(x) for x in vals[:8]]
                        out[int(name[3:])] = (v[3] + v[4], sum(v))  # idle + iowait, all
        except (OSError, ValueError, IndexError):
            return {}
        return out

    a = ticks()
    time.sleep(sample_s)
    b = ticks()
    idle = {c: (b[c][0] - a[c][0]) / max(1, b[c][1] - a[c][1])
            for c in sorted(allowed) if c in a and c in b}
    if not idle:
        return max(allowed)
    return max(idle, key=lambda c: idle[c])


def _check_autopilot_options(args: argparse.Namespace) -> None:
    """Resolve --output and reject option combinations that cannot work (one-line errors)."""
    if args.autopilot == "px4":
        if not args.px4_build:
            raise ConfigError("--autopilot px4 needs --px4-build PATH")
        if args.output == "actuators":
            raise ConfigError("--output actuators with --autopilot px4: PX4 >= 1.14 ignores "
                              "SET_ACTUATOR_CONTROL_TARGET (SPEC §8); use --output attitude")
        for opt in ("signing_key", "api_port", "cpu"):
            if getattr(args, opt):
                raise ConfigError(f"--{opt.replace('_', '-')} is not for --autopilot px4")
        from octo_sitl.cli.companion import SAMPLE_RATE_HZ

        if args.setpoint_rate is not None and args.setpoint_rate != SAMPLE_RATE_HZ:
            raise ConfigError("--setpoint-rate below 250 Hz is not for --autopilot px4: asked "
                              "for 50 Hz, PX4 v1.15.4 sent LOCAL_POSITION_NED 32-40 ms apart "
                              "and ATTITUDE stamped apart from it, so the companion paired a "
                              "sample only about every 40 ms (measured)")
        args.output = "attitude"
        args.realtime = True  # PX4 does not wait for the companion: real time only
    else:
        swarm = args.vehicles > 1 or args.formation is not None
        for opt in ("px4_build",) if swarm else ("px4_build", "instance"):
            if getattr(args, opt) is not None:
                raise ConfigError(f"--{opt.replace('_', '-')} needs --autopilot px4")
        args.output = args.output or "actuators"
    if args.setpoint_rate is not None:
        from octo_sitl.cli.companion import setpoint_interval_us

        setpoint_interval_us(args.setpoint_rate, args.output)  # its one-line error, up front


def companion_flight_argv(args: argparse.Namespace, ekf_origin: bool) -> list[str]:
    """The companion options `stack` passes through (scenario, duration, gains, disturbance,
    latency, setpoint rate, reference steps), the scenario path made absolute; with
    `ekf_origin` the origin a GPS-less PX4 v1.15 needs before it has a home or passes its
    pre-arm checks in Hold (docs/positioning.md), at altitude 0, the floor (the home's
    altitude would shift EKF2's local z by it under a vision height reference)."""
    from octo_sitl.run_dir import absolute

    argv = ["--no-feedforward"] if args.no_feedforward else []
    for opt in ("scenario", "duration", "gain_set", "disturbance", "extra_latency",
                "setpoint_rate"):
        v = getattr(args, opt, None)
        if v is not None:
            argv += [f"--{opt.replace('_', '-')}", str(absolute(v) if opt == "scenario" else v)]
    if args.steps:
        argv.append("--steps")
    if args.fixed_gains:
        argv.append("--fixed-gains")
    if ekf_origin:
        from octo_sitl.physics.environment import PX4_HOME

        argv += ["--ekf-origin", f"{PX4_HOME.latitude_deg},{PX4_HOME.longitude_deg},0"]
    return argv


def _write_indoor_params(path: Path, airframe, world, mocap) -> None:
    """Our autopilot's parameter file in a world without GPS: the EKF2 settings of PX4's
    (`airframe px4 --positioning mocap|flow`, motion capture where the world has it, else
    optical flow + range) that our estimator honours (docs/positioning.md)."""
    import json

    from octo_sitl.px4.airframe_files import ours_flow_params, ours_mocap_params

    params = (ours_mocap_params(airframe, mocap) if "mocap" in world.positioning
              else ours_flow_params(airframe))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(params, indent=1))


def cmd_stack(args: argparse.Namespace) -> int:
    """`octo-sitl stack`."""
    from octo_sitl.cli.stack_swarm import cmd_stack_swarm, is_swarm
    from octo_sitl.run_dir import absolute, make_run_dir

    _check_autopilot_options(args)
    if is_swarm(args):
        return cmd_stack_swarm(args)
    for opt in ("no_separation_check", "downwash", "start_at"):
        if getattr(args, opt):
            raise ConfigError(f"--{opt.replace('_', '-')} needs --vehicles N")
    px4 = args.autopilot == "px4"
    if px4:
        from octo_sitl.sim.px4_launcher import Px4Build, free_instance

        build = Px4Build.find(args.px4_build)
        instance = free_instance() if args.instance is None else args.instance
    cpu = _parse_cpu(args.cpu, args.realtime)
    fork = children.can_fork()
    if fork:
        children.preload({"plant", "companion"} | (set() if px4 else {"autopilot"}))
        import octo_sitl.report.run_folder  # noqa: F401 - for the truth merge at the end
    # The airframe and scenario, for the truth merge; a broken one is this command's one-line
    # error before any process starts (each child would stop on it, with its own line).
    flight = load_flight(args)[:2]
    world = load_world_option(args, flight[0])  # likewise its one-line error, before
    payload_option(args, flight[0].mass, flight[1].duration)  # likewise
    mocap = mocap_config(args)  # and the motion-capture options'
    out = make_run_dir(args.out, "stack")
    tcp, udp = socket.SOCK_STREAM, socket.SOCK_DGRAM
    picked = free_ports(tcp, udp, udp, udp)  # plant, API, our GCS-local and API-local ports
    plant_port = 4560 + instance if px4 else picked[0]
    api_port = 14540 + instance if px4 else args.api_port or picked[1]
    gcs_sink = None
    if args.gcs_port:
        gcs_port = args.gcs_port
    elif args.realtime:
        gcs_port = 14550
    else:
        # Lockstep and no ground station asked for: the GCS link streams to a socket of ours
        # that is never read (the kernel drops what overflows). To a port nobody holds, every
        # datagram would come back as ICMP port unreachable, an error on the autopilot's
        # socket that wakes its lockstep wait for nothing.
        gcs_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs_sink.bind(("127.0.0.1", 0))
        gcs_port = gcs_sink.getsockname()[1]
    common = []
    if args.airframe:  # absolute, as every path handed to a child
        common += ["--airframe", str(absolute(args.airframe))]
    key = ["--signing-key", args.signing_key] if args.signing_key else []
    sensors = ([] if args.seed is None else ["--seed", str(args.seed)]) + \
        (["--no-noise"] if args.no_noise else []) + \
        ([] if world is None else ["--world", args.world]) + mocap_argv(args)
    no_gps = world is not None and not world.has_gps
    if not px4 and no_gps:
        # our autopilot without GPS: the EKF2 settings PX4 gets there (its params file)
        _write_indoor_params(out / "autopilot" / "params.json", flight[0], world, mocap)
    plant = ["plant", "--port", str(plant_port), "--log-dir", str(out / "plant"), "--once",
             "--speed", "1" if args.realtime else "0", "--quiet", *common, *sensors,
             *fault_wind_argv(args)]
    autopilot = ["autopilot", "--plant-port", str(plant_port), "--gcs-port", str(gcs_port),
                 "--api-port", str(api_port),
                 "--gcs-local-port", str(picked[2]), "--api-local-port", str(picked[3]),
                 "--params", str(out / "autopilot" / "params.json"),
                 "--log-dir", str(out / "autopilot"), "--quiet", *common, *key]
    # Lockstep: every step waits for the companion's answer to its sample. Real time: a
    # setpoint may be up to REALTIME_LAG_STEPS late (what a quiet host gives anyway); a
    # companion later than that (a loaded host) holds sim time, bounded, rather than leaving
    # the motors on stale commands (issue 20: 66-76 % rotor saturation, crashes).
    autopilot += ["--deterministic"] + (
        ["--sync-lag-steps", str(REALTIME_LAG_STEPS)] if args.realtime else [])
    # figures once, in the top-level folder from the plant's truth (_merge_truth); the
    # companion's own folder keeps its log and metrics (the autopilot's estimate)
    companion = ["companion", "--connect", f"udpin:127.0.0.1:{api_port}", "--output",
                 args.output, "--out", str(out / "companion"), "--no-figures", *common, *key,
                 *companion_flight_argv(args, no_gps)]
    if px4:
        if args.gcs_port:
            raise ConfigError("--gcs-port is not for --autopilot px4 (PX4 sends to UDP 14550)")
        autopilot = ["px4", "--px4-build", str(build.root), "--instance", str(instance),
                     "--run-dir", str(out / "px4"), "--log-dir", str(out / "plant"),
                     "--speed", "1", "--quiet", *common, *sensors, *fault_wind_argv(args)]
    print(f"octo-sitl stack: plant tcp:{plant_port}, "
          f"{f'PX4 {build.root} instance {instance}' if px4 else 'autopilot'} GCS udp:{gcs_port}"
          f" API udp:{api_port}, {'real time' if args.realtime else 'deterministic lockstep'}"
          f"{'' if cpu is None else f' on CPU {cpu}'}, companion output {args.output} -> {out}",
          flush=True)
    # The lockstep chain is serial (plant -> autopilot -> companion -> autopilot -> plant,
    # one process at a time), so one CPU for all three costs no parallelism and saves the
    # wake-up of an idle CPU at every hand-over (tens of us in a VM). Each child moves to it
    # once started (settle_for_loop).
    env = dict(os.environ)
    env.pop(CPU_ENV, None)
    if cpu is not None:
        env[CPU_ENV] = str(cpu)
    # One BLAS thread per child started as a new interpreter (unless the user chose): their
    # matrices are 3x3 to 8x8, and numpy's OpenBLAS starting a thread per CPU in each of three
    # processes cost 0.25-0.3 s of CPU apiece at start-up (measured). A forked child has
    # numpy loaded already, and none of OpenBLAS's threads (they do not survive the fork).
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    roles = [("px4", autopilot)] if px4 else [("plant", plant), ("autopilot", autopilot)]
    roles.append(("companion", companion))
    procs: list[children.Child] = []
    wall0 = time.perf_counter()
    code = 0
    try:
        for name, argv in roles:
            try:
                procs.append(children.start(name, argv, out, env, fork))
            except OSError as e:  # no process left (EAGAIN, ENOMEM): stop those started
                print(f"octo-sitl stack: cannot start the {name}: {e}", file=sys.stderr)
                code = EXIT_LINK
                break
        while code == 0:
            comp = procs[-1].poll()
            if comp is not None:
                code = comp
                break
            dead = [p for p in procs[:-1] if p.poll() is not None]
            # both gone (the plant leaves cleanly when the autopilot drops): name the one
            # that failed
            dead.sort(key=lambda p: p.poll() == 0)
            if dead:
                print(f"octo-sitl stack: {dead[0].name} exited with code "
                      f"{dead[0].poll()} (see {dead[0].log}); stopping the others",
                      file=sys.stderr)
                code = EXIT_LINK
                break
            procs[-1].wait(0.5)
    except KeyboardInterrupt:
        print("octo-sitl stack: interrupted, stopping", file=sys.stderr)
        code = 130
    finally:
        children.stop(procs, grace=15.0 if px4 else 5.0)
        if gcs_sink is not None:
            gcs_sink.close()
        if px4:
            _copy_ulog(out)
    wall = time.perf_counter() - wall0
    summary = (out / "companion.out").read_text() if (out / "companion.out").exists() else ""
    tail = [line for line in summary.splitlines() if line.startswith((
        "position RMSE", "rotors saturated", "octo-sitl companion: failure"))]
    for line in tail:
        print(line)
    if args.realtime and not px4:
        for line in _realtime_lines(out):
            print(line)
    if code not in (0, EXIT_FLIGHT, 130):
        for p in procs:
            for line in _failure_lines(p):
                print(line, file=sys.stderr)
    if code in (0, EXIT_FLIGHT) and (out / "companion" / "log.csv").is_file():
        # a failed flight too: the truth is wanted most then
        merged = _merge_truth(out, args, flight)
        code = code or merged
    print(f"octo-sitl stack: done in {wall:.1f} s wall (exit {code}); logs in {out}")
    return code


def _realtime_lines(out: Path) -> list[str]:
    """What the plant and the autopilot said about keeping real time: the plant's
    "host too slow" warnings and its summary, the autopilot's waits for the companion."""
    lines = []
    for who, path, key in (("plant", out / "plant" / "events.log", " realtime: "),
                           ("autopilot", out / "autopilot" / "events.log",
                            "steps waited for the companion")):
        try:
            text = path.read_text(errors="replace")
        except OSError:
            continue
        for line in text.splitlines():
            if key in line:
                said = line.split(" realtime: ", 1)[-1] if who == "plant" else \
                    line.split("deterministic mode: ", 1)[-1]
                lines.append(f"octo-sitl stack: {who}: {said.strip()}")
    return lines


def _failure_lines(child: children.Child) -> list[str]:
    """What a failed child said about why, for the stack's own stderr: its one-line errors
    ("octo-sitl <command>: error: ..."), or the last line of a traceback with where to find
    the rest."""
    try:
        lines = child.log.read_text(errors="replace").splitlines()
    except OSError:
        return []
    said = [line for line in lines if line.startswith("octo-sitl ") and ": error: " in line]
    if not said and any(line.startswith("Traceback (most recent call last)") for line in lines):
        last = next((line for line in reversed(lines) if line.strip()), "")
        said = [f"octo-sitl stack: the {child.name} failed: {last.strip()} (see {child.log})"]
    return said


def _merge_truth(out: Path, args: argparse.Namespace, flight: tuple) -> int:
    """Top-level log.csv and metrics.json from the plant's truth, on the companion's clock
    (t = 0 at arming), with the companion's references, gains and commands (`flight`: the
    airframe and scenario)."""
    import json

    import numpy as np

    from octo_sitl.log import FlightLog
    from octo_sitl.report.run_folder import write_run_folder

    try:
        meta = json.loads((out / "companion" / "metrics.json").read_text())["run"]
        comp = FlightLog.read_csv(out / "companion" / "log.csv")
        truth = FlightLog.read_csv(out / "plant" / "log.csv")
    except (OSError, KeyError, ValueError) as e:
        print(f"octo-sitl stack: cannot merge the logs: {e}", file=sys.stderr)
        return EXIT_LINK
    airframe, scenario = flight
    t0 = meta["start_time_usec"] * 1e-6
    t_truth = truth["t"] - t0
    # The scenario's frame starts where the vehicle truly stood at arming. (The companion's
    # origin is the autopilot's estimate of that point in the autopilot's local frame: PX4's
    # local z can start a metre off, and the truth must not inherit that.)
    j0 = min(int(np.searchsorted(t_truth, 0.0)), len(truth) - 1)
    origin = [float(truth[a][j0]) for a in "xyz"]
    # each companion row gets the truth of the first plant row at or after its time (the
    # rows after the plant's last are dropped: idx grows with t)
    idx = np.searchsorted(t_truth, comp["t"] - 1e-9)
    idx = idx[idx < len(truth)]
    data = comp.data[:len(idx)].copy()
    for c in ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
              *(f"w{k}" for k in range(1, 9))):
        data[:, comp.columns.index(c)] = truth[c][idx]
    for a, name in enumerate("xyz"):
        data[:, comp.columns.index(name)] -= origin[a]
    log = FlightLog(comp.columns, data)
    run = dict(meta, command="stack", state_source="plant truth (plant/log.csv)")
    outcome = _plant_crash(out / "plant" / "events.log", t0)
    world = None
    if getattr(args, "world", None) is not None:
        from octo_sitl.physics.world import load_world

        world = load_world(args.world)
    metrics, _ = write_run_folder(out, log, scenario, airframe, outcome, run,
                                  figures=not args.no_figures, world=world)
    rmse = metrics.get("rmse_m", {})
    if all(rmse.get(a) is not None for a in "xyz"):
        print("truth RMSE: " + ", ".join(f"{a} {rmse[a] * 100:.2f} cm" for a in "xyz"))
    if outcome.crashed:
        print(f"octo-sitl stack: failure: the plant reports a crash at t = "
              f"{outcome.crash_time:.2f} s: {outcome.crash_reason}", file=sys.stderr)
        return EXIT_FLIGHT
    return 0


def _copy_ulog(out: Path) -> None:
    """PX4's flight log(s) (px4/rootfs/log/<date>/<time>.ulg) copied to the run folder
    (px4.ulg; px4-2.ulg, ... for more than one)."""
    import shutil

    logs = sorted((out / "px4" / "rootfs").glob("log/*/*.ulg"))
    for i, src in enumerate(logs):
        shutil.copy2(src, out / ("px4.ulg" if i == 0 else f"px4-{i + 1}.ulg"))


def _plant_crash(events_log: Path, t0: float):
    """The plant's first `crash` event (events.log: '<time> sim=<s>s crash: <text>') as a
    FlightOutcome on the companion's clock (t = 0 at arming)."""
    import re

    from octo_sitl.report.metrics import FlightOutcome

    text = events_log.read_text(errors="replace") if events_log.is_file() else ""
    m = re.search(r" sim=([0-9.]+)s crash: (.*)", text)
    if m is None:
        return FlightOutcome()
    return FlightOutcome(crashed=True, crash_time=float(m.group(1)) - t0,
                         crash_reason=m.group(2).strip())
