"""Command-line options for rotor faults and reconfiguration (`--rotor-failure`,
`--no-reallocation`), heavy cargo (`--payload`) and the wind model (`--wind-model`,
`--gust-intensity`; `--wind` is the commands' own), shared by the commands that fly, and what
they record in metrics.json."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from octo_sitl.cli.common import finite
from octo_sitl.errors import ConfigError
from octo_sitl.physics.turbulence import INTENSITIES

if TYPE_CHECKING:
    from octo_sitl.physics.faults import RotorFault
    from octo_sitl.physics.payload import Payload


def _fault(text: str) -> RotorFault:
    from octo_sitl.physics.faults import parse_rotor_fault

    try:
        return parse_rotor_fault(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _payload(text: str) -> Payload:
    from octo_sitl.physics.payload import parse_payload

    try:
        return parse_payload(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_fault_wind_options(p: argparse.ArgumentParser, *, reallocation: bool = True,
                           wind: bool = False) -> None:
    """Add --rotor-failure (repeatable), --wind-model, --gust-intensity, with `wind` --wind,
    and for an in-process controller --no-reallocation."""
    if wind:
        p.add_argument("--wind", type=finite, nargs=3, metavar=("N", "E", "D"),
                       help="constant wind force, N, NED; with --wind-model dryden the mean "
                            "wind velocity, m/s, NED")
    p.add_argument("--wind-model", choices=("constant", "dryden"), default="constant",
                   help="constant: --wind is a force (N); dryden: --wind is the mean wind "
                        "(m/s), the vehicle feels drag against it plus MIL-F-8785C "
                        "low-altitude Dryden gusts seeded by --seed")
    p.add_argument("--gust-intensity", choices=INTENSITIES, default=None,
                   help="Dryden turbulence intensity (W20 15 / 30 / 45 kt; default light "
                        "with --wind-model dryden)")
    p.add_argument("--rotor-failure", type=_fault, action="append", default=[], metavar="SPEC",
                   help="inject a rotor fault (repeatable): K@T rotor mK lost at T s (no "
                        "thrust, no drag torque), K@T:stuck stuck at its speed at T, K@T:E "
                        "efficiency E in [0, 1) (thrust and torque scaled)")
    p.add_argument("--payload", type=_payload, metavar="KG[@T][:drop]",
                   help="heavy cargo at the centre of gravity (a 5 cm sphere): KG carried from "
                        "the start, KG@T picked up at T s, KG@T:drop carried and released at "
                        "T s; at most 2 x the vehicle's mass")
    if reallocation:
        p.add_argument("--no-reallocation", action="store_true",
                       help="keep a rotor the failure detector names in the allocation (the "
                            "baseline without reconfiguration)")


def rotor_faults(args: argparse.Namespace) -> tuple[RotorFault, ...]:
    """The faults asked for; ConfigError if one rotor is given two."""
    faults = tuple(args.rotor_failure or ())
    rotors = [f.rotor for f in faults]
    if len(set(rotors)) != len(rotors):
        raise ConfigError("--rotor-failure: a rotor is given more than one fault")
    return faults


def fault_record(faults: tuple[RotorFault, ...], detections: tuple[tuple[int, float], ...] = (),
                 reallocation: bool | None = None) -> dict[str, Any]:
    """The faults, what the detector named (rotor, time, latency) and whether the allocation
    was reconfigured, for metrics.json."""
    injected = {f.rotor: f.time for f in faults}
    rec: dict[str, Any] = {
        "rotor_faults": [f.as_dict() for f in faults],
        "detections": [
            {"rotor": r, "time_s": t,
             "latency_s": (t - injected[r]) if r in injected else None,
             "injected": r in injected}
            for r, t in detections
        ],
    }
    if reallocation is not None:
        rec["reallocation"] = reallocation
    return rec


def payload_option(args: argparse.Namespace, vehicle_mass: float,
                   duration: float | None) -> Payload | None:
    """The --payload asked for, checked against the vehicle's mass and the flight's duration
    (ConfigError); None without it."""
    pl = getattr(args, "payload", None)
    return None if pl is None else pl.check(vehicle_mass, duration)


def payload_record(payload: Payload | None, applied: float | None) -> dict[str, Any]:
    """metrics.json's payload entry: what was asked and when it took effect."""
    if payload is None:
        return {}
    return {"payload": {**payload.as_dict(), "applied_time_s": applied}}


def payload_event(payload: Payload | None, applied: float | None) -> str | None:
    """The line saying when the payload was picked up or dropped (None: no change)."""
    if payload is None or applied is None:
        return None
    what = "dropped" if payload.drop else "picked up"
    return f"payload: {what} {payload.mass:g} kg at t = {applied:.3f} s"


def wind_config(args: argparse.Namespace) -> dict[str, Any]:
    """FlightConfig fields of --wind, --wind-model and --gust-intensity (and --seed)."""
    wind = tuple(args.wind) if args.wind else (0.0, 0.0, 0.0)
    if args.wind_model != "dryden":
        if args.gust_intensity is not None:
            raise ConfigError("--gust-intensity needs --wind-model dryden")
        return {"wind_force": wind}
    return {"wind_model": "dryden", "mean_wind": wind,
            "gust_intensity": args.gust_intensity or "light", "seed": args.seed}


def wind_record(config: Any, drag_area: float) -> dict[str, Any]:
    """The wind model of a FlightConfig, for metrics.json."""
    if config.wind_model != "dryden":
        return {"wind_model": "constant"}
    return {"wind_model": "dryden", "mean_wind_m_s": list(config.mean_wind),
            "gust_intensity": config.gust_intensity, "drag_area_m2": drag_area}


def plant_fault_wind_config(args: argparse.Namespace) -> dict[str, Any]:
    """PlantConfig fields of the fault and wind options (none when the command has none)."""
    if not hasattr(args, "rotor_failure"):
        return {}
    wind = wind_config(args)
    wind.pop("seed", None)  # the plant seeds its gusts with the sensor seed
    return {"rotor_faults": rotor_faults(args), "payload": getattr(args, "payload", None),
            **wind}


def fault_wind_argv(args: argparse.Namespace) -> list[str]:
    """The fault and wind options again as command-line arguments (for a child process)."""
    argv: list[str] = []
    for f in args.rotor_failure or ():
        argv += ["--rotor-failure", str(f)]
    if getattr(args, "payload", None) is not None:
        argv += ["--payload", str(args.payload)]
    if args.wind_model != "constant":
        argv += ["--wind-model", args.wind_model]
    if args.gust_intensity:
        argv += ["--gust-intensity", args.gust_intensity]
    if args.wind:
        argv += ["--wind", *(repr(float(v)) for v in args.wind)]
    return argv
