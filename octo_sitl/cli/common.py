"""What several `octo-sitl` commands share: the one-line-error parser, number options, the
plant's simulator options, the flight options of `companion` and `stack`, MAVLink signing
keys and the start-up hook before a step loop."""

from __future__ import annotations

import argparse
import gc
import math
import os
import socket

from octo_sitl.errors import ConfigError
from octo_sitl.physics.environment import PX4_HOME, parse_home

EXIT_USAGE = 2  # bad option or file
EXIT_LINK = 3  # the autopilot or a peer did not answer
EXIT_FLIGHT = 4  # the flight failed: crash, failsafe, not disarmed at the end
CPU_ENV = "OCTO_SITL_CPU"  # set by `stack` for its children: the CPU of the lockstep loop
PX4_SIM_PORT = 4560


class Parser(argparse.ArgumentParser):
    """argparse that reports an error as one line (`octo-sitl fly: error: ...`), exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


# -- number options --------------------------------------------------------------------------


def positive(kind: type = float):
    """argparse type: a finite number > 0 of `kind`."""
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
        return v

    return parse


def nonneg(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return v


def finite(text: str) -> float:
    """argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


# -- process start-up ------------------------------------------------------------------------


def settle_for_loop() -> None:
    """Called by plant, autopilot and companion once started, before their step loop: the
    start-up objects (imports, compiled kernels) out of the collector's way, and, under
    `stack`, onto its chosen CPU (start-up itself ran on all CPUs)."""
    gc.freeze()
    cpu = os.environ.get(CPU_ENV)
    if cpu:
        try:
            os.sched_setaffinity(0, {int(cpu)})
        except (AttributeError, OSError, ValueError):
            pass


def leave_loop() -> None:
    """After the step loop (the companion once its flight is over): back on the CPUs of
    `stack` (the parent, which is not pinned), so that writing the logs does not share the
    loop CPU with the plant and autopilot, which run on until `stack` stops them."""
    if os.environ.get(CPU_ENV):
        try:
            os.sched_setaffinity(0, os.sched_getaffinity(os.getppid()))
        except (AttributeError, OSError, ValueError):
            pass


def parse_signing_key(text: str | None) -> bytes | None:
    """The --signing-key option (64 hex digits, or a passphrase hashed with SHA-256)."""
    if text is None:
        return None
    if not text.strip():
        raise ConfigError("--signing-key must not be empty")
    from octo_sitl.mavlink.gcs_endpoint import signing_key_from_text

    return signing_key_from_text(text)


def free_ports(*kinds: int) -> list[int]:
    """Distinct free ports on 127.0.0.1, one per socket type in `kinds` (free now, not
    reserved: every socket stays bound until all are chosen, so no two are the same)."""
    socks = []
    try:
        for kind in kinds:
            s = socket.socket(socket.AF_INET, kind)
            socks.append(s)
            s.bind(("127.0.0.1", 0))
        ports = [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()
    if len(set(ports)) != len(ports):  # a TCP and a UDP socket may share a number
        raise OSError(f"free_ports: the kernel gave the same port twice: {ports}")
    return ports


# -- the world (`fly`, `plant`, `px4`, `stack`) ----------------------------------------------


def add_world_option(p: argparse.ArgumentParser) -> None:
    """--world FILE|NAME (docs/worlds.md)."""
    p.add_argument("--world", metavar="FILE|NAME",
                   help="world YAML or a built-in world (outdoor, room, pipe): the positioning "
                   "available and the walls, pipes and ceiling the hull meets (default: outdoor, "
                   "the ground only; docs/worlds.md)")


def load_world_option(args: argparse.Namespace, airframe, start=(0.0, 0.0, 0.0)):
    """The World of --world with its start pose checked (None without --world: outdoor)."""
    spec = getattr(args, "world", None)
    if spec is None:
        return None
    from octo_sitl.physics.world import world_option

    return world_option(spec, airframe.hull_radius, start)


# -- motion capture (`plant`, `px4`, `stack`; served where the world has mocap) -------------


def add_mocap_options(p: argparse.ArgumentParser, *, gps: bool = True) -> None:
    """The motion-capture model's options (docs/positioning.md); `gps`: also --gps."""
    p.add_argument("--mocap-rate", type=float, metavar="HZ",
                   help="motion-capture ODOMETRY rate in a world with mocap (default 100)")
    p.add_argument("--mocap-noise", metavar="M,DEG[,M/S]",
                   help="motion-capture noise, 1 sigma: position m, attitude deg, velocity m/s "
                   "(default 0.001,0.5,0.01)")
    p.add_argument("--mocap-latency", type=float, metavar="S",
                   help="motion-capture latency, s, rounded up to the 4 ms step (default 0.01)")
    p.add_argument("--mocap-dropout", action="append", metavar="T0:T1",
                   help="no motion-capture poses measured from sim time T0 to T1 s "
                   "(repeatable)")
    p.add_argument("--mocap-estimator", choices=("vision", "mocap"),
                   help="ODOMETRY estimator_type: vision (default; PX4 v1.15's EKF2 fuses it) "
                   "or mocap (PX4 v1.15 routes it to vehicle_mocap_odometry, which its EKF2 "
                   "does not read)")
    if gps:
        p.add_argument("--gps", choices=("world", "always"), default="world",
                       help="HIL_GPS fixes where the world declares gps (default) or always "
                       "(for an autopilot that cannot fly without GPS)")


def mocap_config(args: argparse.Namespace):
    """The MocapConfig of the options (ConfigError when invalid)."""
    from dataclasses import replace

    from octo_sitl.physics.mocap import MocapConfig, parse_dropout

    m = MocapConfig()
    if getattr(args, "mocap_rate", None) is not None:
        m = replace(m, rate_hz=args.mocap_rate)
    noise = getattr(args, "mocap_noise", None)
    if noise is not None:
        try:
            vals = [float(v) for v in noise.split(",")]
            if len(vals) not in (2, 3):
                raise ValueError
        except ValueError:
            raise ConfigError(f"--mocap-noise must be M,DEG or M,DEG,M/S, got {noise!r}") from None
        m = replace(m, position_noise_m=vals[0], attitude_noise_deg=vals[1],
                    **({"velocity_noise_m_s": vals[2]} if len(vals) == 3 else {}))
    if getattr(args, "mocap_latency", None) is not None:
        m = replace(m, latency_s=args.mocap_latency)
    drops = getattr(args, "mocap_dropout", None) or []
    if drops:
        m = replace(m, dropouts=tuple(parse_dropout(d) for d in drops))
    if getattr(args, "mocap_estimator", None):
        m = replace(m, estimator=args.mocap_estimator)
    m.validate()
    return m


def mocap_argv(args: argparse.Namespace) -> list[str]:
    """The motion-capture options of `args` as command-line arguments (for a child)."""
    out: list[str] = []
    for opt in ("mocap_rate", "mocap_noise", "mocap_latency", "mocap_estimator"):
        v = getattr(args, opt, None)
        if v is not None:
            out += [f"--{opt.replace('_', '-')}", str(v)]
    for d in getattr(args, "mocap_dropout", None) or []:
        out += ["--mocap-dropout", d]
    return out


# -- the plant's simulator options (`plant`, `px4`) ------------------------------------------


def add_sim_options(p: argparse.ArgumentParser, *, default_speed: float) -> None:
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
    add_world_option(p)
    add_mocap_options(p)
    # Rotor faults and the wind model of the plant (octo_sitl/sim/fault_wind_options.py).
    from octo_sitl.cli.fault_wind import add_fault_wind_options

    add_fault_wind_options(p, reallocation=False, wind=True)


def load_airframe_option(args: argparse.Namespace, cfg=None):
    """The airframe of --airframe (default: the repository's); with the PlantConfig `cfg`,
    its world's start pose is checked against the airframe's hull and its payload against the
    airframe's mass (ConfigError)."""
    from octo_sitl.control.airframe_tables import load_airframe

    af = load_airframe(args.airframe)
    if cfg is not None and cfg.world is not None:
        cfg.world.check_start(cfg.initial_position, af.hull_radius)
    if cfg is not None and cfg.payload is not None:
        cfg.payload.check(af.mass, cfg.duration)
    return af


def _load_world(spec: str | None):
    if spec is None:
        return None
    from octo_sitl.physics.world import load_world

    return load_world(spec)


def plant_config(args: argparse.Namespace):
    """The PlantConfig of the simulator options (ConfigError when invalid)."""
    from octo_sitl.cli.fault_wind import plant_fault_wind_config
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
        world=_load_world(getattr(args, "world", None)),
        mocap=mocap_config(args),
        gps_always=getattr(args, "gps", "world") == "always",
        **plant_fault_wind_config(args),
    )
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {args.seed}")
    cfg.validate()
    return cfg


# -- the flight options (`companion`, `stack`) -----------------------------------------------


def add_flight_options(p: argparse.ArgumentParser) -> None:
    """Options of the flown scenario, shared by `companion` and `stack`."""
    p.add_argument("--airframe", metavar="FILE", help="airframe YAML")
    p.add_argument("--scenario", metavar="FILE", help="scenario YAML (default: the paper's)")
    p.add_argument("--duration", type=float, metavar="S", help="scenario duration, s")
    p.add_argument("--steps", action="store_true", help="step references")
    p.add_argument("--disturbance", choices=("command", "body", "off"),
                   help="roll disturbance placement (default: the scenario's)")
    p.add_argument("--gain-set", metavar="NAME",
                   help="gain set (default: the one designed for the 250 Hz telemetry loop)")
    p.add_argument("--fixed-gains", action="store_true", help="fixed PIV gains, no scheduling")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def load_flight(args: argparse.Namespace, level: str = "actuators"):
    """Airframe (with the gain set for the loop rate), scenario, gain-set name and notes.

    `level` "attitude" (the companion sending SET_ATTITUDE_TARGET): without --gain-set the
    airframe's first gain set of layer "attitude" flies (px4_attitude, designed over PX4's
    attitude loop), if it has one."""
    from dataclasses import replace

    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.control.gain_sets import load_gain_sets, select_gain_set
    from octo_sitl.scenario import load_scenario

    airframe = load_airframe(args.airframe)
    scenario = load_scenario(args.scenario)
    changes = {}
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.steps:
        changes["profile"] = "step"
    if args.disturbance is not None:
        changes["disturbance"] = replace(scenario.disturbance, placement=args.disturbance)
    if changes:
        scenario = scenario.with_options(**changes)
    requested = args.gain_set
    if requested is None and level == "attitude":
        requested = next((gs.name for gs in load_gain_sets(airframe).values()
                          if gs.layer == "attitude"), None)
    name, airframe, notes = select_gain_set(airframe, 250.0, 0.02, requested,
                                            fuzzy=not args.fixed_gains)
    if requested is not None and args.gain_set is None:
        notes = [n.replace("(requested)", "(the attitude level's)") for n in notes]
    return airframe, scenario, name, notes


def add_formation_options(p: argparse.ArgumentParser) -> None:
    """--formation, --scenario, --no-separation-check of `plant`/`px4 --vehicles N`."""
    p.add_argument("--formation", metavar="FILE",
                   help="with --vehicles: start vehicle i under slot i of this formation YAML "
                   "(docs/swarm.md) instead of on the grid, after the planner's separation "
                   "check along --scenario's reference")
    p.add_argument("--scenario", metavar="FILE",
                   help="with --formation: the reference the planner checks the slots along "
                   "(default: the paper's path)")
    p.add_argument("--no-separation-check", action="store_true",
                   help="with --formation: skip the planner's separation check")


def formation_starts(args: argparse.Namespace, cfg, af, vehicles: int):
    """Start poses (m, NED) from --formation's slots around the plant's initial position,
    after the planner check (a one-line ConfigError before any port opens); None: the grid."""
    if args.formation is None:
        if args.scenario is not None or args.no_separation_check:
            raise ConfigError("--scenario and --no-separation-check need --formation")
        return None
    from octo_sitl.scenario import load_scenario
    from octo_sitl.sim.formation import check_separation, load_formation, start_positions

    if args.spacing is not None:
        raise ConfigError("--spacing and --formation exclude each other (the formation's "
                          "slots are the start poses)")
    formation = load_formation(args.formation, vehicles, af.hull_radius)
    if not args.no_separation_check:
        check_separation(formation, load_scenario(args.scenario))
    return start_positions(formation, cfg.initial_position)
