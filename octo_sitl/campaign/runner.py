"""One campaign flight: a SPEC and a flight index in, one results row out (no files, no
figures). `fly_one` is what every engine runs on its workers; it is a plain top-level
function of picklable arguments, deterministic for a given (SPEC, flight).

Outcome of a flight: `crash` (hit the ground too fast or too tilted, or the SPEC's world's
walls, pipe or ceiling above the hull's crash speed), `flip` (turned over
without a crash), `degraded` (completed, some axis' position RMSE above DEGRADED_RMSE_M),
`ok`, or `error` (the flight raised, or its worker was lost too often; the message is in
`error`). `check_flights` runs in the driver before anything flies and refuses, as one
ConfigError, what would make every flight an error (a scenario that does not load, an unknown
gain set, rates that do not nest, a log too large to hold).

`OCTO_SITL_CAMPAIGN_TRACE=FILE` in a worker's environment appends `start|end FLIGHT PID` to
FILE around each flight (how the tests see which flight a worker is flying).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import tempfile
import time
import traceback
from dataclasses import replace
from typing import Any

import numpy as np

from octo_sitl.campaign.spec import INPUTS, CampaignSpec
from octo_sitl.errors import ConfigError
from octo_sitl.physics.faults import RotorFault
from octo_sitl.physics.payload import MAX_MASS_RATIO, Payload
from octo_sitl.report.fault_report import rmse, touchdown

DEGRADED_RMSE_M = 0.05
OUTCOMES = ("ok", "degraded", "flip", "crash", "error")
METRICS = ("rmse_x", "rmse_y", "rmse_z", "max_tilt_deg", "saturated_fraction",
           "crash_time_s", "flip_time_s", "detected_rotor", "detection_latency_s",
           "touchdown_speed_m_s", "world_contacts", "sim_time_s", "wall_s")
COLUMNS = ("flight", *INPUTS, "outcome", *METRICS, "error")


# The log columns `_metrics` reads (rmse, tilt, touchdown, step_metrics): a batch keeps
# only these (sim/batch.py `columns`), the same floats as the full log's.
METRIC_COLUMNS = ("t", "x", "y", "z", "x_ref", "y_ref", "z_ref", "vz", "phi", "theta", "psi")
MAX_LOG_BYTES = 2 << 30  # one flight's log (and wind) arrays must fit in 2 GiB
TRACE_ENV = "OCTO_SITL_CAMPAIGN_TRACE"


@functools.lru_cache(maxsize=4)
def _world_of(payload_world: tuple[str | None, str | None, str | None]):
    """The World of a SPEC's (world, world_file, world_text), parsed once per worker."""
    world, world_file, world_text = payload_world
    spec = CampaignSpec(0, "paper", None, world=world, world_file=world_file,
                        world_text=world_text)
    return spec.load_world()


@functools.lru_cache(maxsize=4)
def _spec(payload: str) -> CampaignSpec:
    return CampaignSpec.from_payload(payload)


def _scenario_path(spec: CampaignSpec) -> str | None:
    """A path holding the scenario text the driver read: its own file when that still holds
    it (the driver's machine), else a copy in the temporary folder (a worker elsewhere)."""
    if spec.scenario_text is None:
        return None
    own = spec.scenario_file
    try:
        if own and open(own, encoding="utf-8").read() == spec.scenario_text:
            return own
    except (OSError, UnicodeDecodeError):
        pass
    digest = hashlib.sha256(spec.scenario_text.encode()).hexdigest()[:16]
    folder = os.path.join(tempfile.gettempdir(), f"octo-sitl-scenario-{digest}")
    os.makedirs(folder, exist_ok=True)
    stem = os.path.basename(own or spec.scenario) or "scenario.yaml"
    path = os.path.join(folder, stem)
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}"
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(spec.scenario_text)
        os.replace(tmp, path)
    return path


@functools.lru_cache(maxsize=4)
def _nominal_at(path: str | None):
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.scenario import load_scenario

    return load_airframe(), load_scenario(path)


@functools.lru_cache(maxsize=4)
def _airframe_text(text: str):
    from octo_sitl import yaml_io
    from octo_sitl.control.airframe_tables import parse_airframe

    return parse_airframe(yaml_io.safe_load(text), "tuned airframe")


def _nominal(spec: CampaignSpec):
    airframe, scenario = _nominal_at(_scenario_path(spec))
    text = spec.overrides.get("airframe_text")  # the tune hook (CampaignSpec.overrides)
    return (airframe if text is None else _airframe_text(text)), scenario


def flight_setup(spec: CampaignSpec, inputs: dict[str, Any]):
    """(controller airframe, plant airframe, scenario, FlightConfig) of one flight."""
    from octo_sitl.control.gain_sets import select_gain_set
    from octo_sitl.sim.loop import FlightConfig

    airframe, scenario = _nominal(spec)
    dist = replace(scenario.disturbance, amplitude=float(inputs["disturbance_amplitude_N_m"]),
                   peak_time=float(inputs["disturbance_time_s"]),
                   placement=inputs["disturbance_placement"])
    changes: dict[str, Any] = {"disturbance": dist}
    if spec.duration is not None:
        changes["duration"] = spec.duration
    scenario = scenario.with_options(**changes)
    fuzzy = inputs["controller"] == "fuzzy"
    requested = None if inputs["gain_set"] == "auto" else inputs["gain_set"]
    _, airframe, _ = select_gain_set(airframe, float(inputs["control_rate_hz"]),
                                     float(inputs["motor_lag_s"]), requested, fuzzy=fuzzy)
    plant = replace(airframe, mass=airframe.mass * inputs["mass_scale"],
                    inertia=airframe.inertia * inputs["inertia_scale"])
    faults: tuple[RotorFault, ...] = ()
    if inputs["failure_rotor"]:
        mode = inputs["failure_mode"]
        eff = {"loss": 0.0, "stuck": 1.0}.get(mode, float(inputs["failure_efficiency"]))
        if mode == "efficiency" and eff == 0.0:
            mode = "loss"
        faults = (RotorFault(int(inputs["failure_rotor"]), float(inputs["failure_time_s"]),
                             mode, eff),)
    cargo = flight_payload(inputs, airframe.mass, scenario.duration)
    speed, frm = float(inputs["wind_speed_m_s"]), math.radians(inputs["wind_from_deg"])
    gust = inputs["gust_intensity"]
    windy = speed > 0.0 or gust != "none"
    config = FlightConfig.at_rate(
        float(inputs["control_rate_hz"]),
        fuzzy=fuzzy,
        motor_time_constant=float(inputs["motor_lag_s"]),
        rotor_faults=faults,
        reallocation=bool(inputs["reallocation"]),
        extra_delay_steps=int(spec.overrides.get("extra_delay_steps", 0)),
        payload=cargo,
        wind_model="dryden" if windy else "constant",
        # The wind blows from `wind_from_deg` (meteorological), so toward that + 180 deg.
        mean_wind=(-speed * math.cos(frm), -speed * math.sin(frm), 0.0),
        gust_intensity=gust,
        # The gust's own stream (SPEC.sample uses [seed, flight, j] with j < len(INPUTS)).
        seed=int(np.random.SeedSequence([spec.seed, inputs["_flight"], 1_000])
                 .generate_state(1)[0]),
        world=_world_of((spec.world, spec.world_file, spec.world_text)),
    )
    return airframe, plant, scenario, config


def flight_payload(inputs: dict[str, Any], vehicle_mass: float,
                   duration: float) -> Payload | None:
    """The heavy cargo of a flight's inputs (None: none), checked against the airframe's
    nominal mass and the flight's duration (ConfigError naming the SPEC key)."""
    kg, t = float(inputs["payload_kg"]), float(inputs["payload_t_s"])
    drop = bool(inputs["payload_drop"])
    if kg == 0.0:
        return None
    if kg > MAX_MASS_RATIO * vehicle_mass:
        raise ConfigError(f"inputs.payload_kg: {kg:g} kg is more than {MAX_MASS_RATIO:g} x "
                          f"the vehicle's {vehicle_mass:g} kg")
    if drop and t == 0.0:
        raise ConfigError("inputs.payload_t_s: a drop (payload_drop: true) needs a time > 0 s")
    if t > duration:
        raise ConfigError(f"inputs.payload_t_s: {t:g} s is after the flight's end "
                          f"({duration:g} s)")
    return Payload(kg, t, drop)


def check_flights(spec: CampaignSpec, flights: int) -> None:
    """Set up (without flying) every distinct kind of flight among 0..flights-1; a
    ConfigError naming the SPEC key when one would fail: the scenario file, the gain set,
    the rates, the log's size."""
    from octo_sitl.sim.loop import N_COLUMNS

    airframe, scenario = _nominal(spec)
    try:
        world = _world_of((spec.world, spec.world_file, spec.world_text))
        if world is not None:  # the start pose inside the geometry: every flight would fail
            world.check_start((scenario.initial["x"], scenario.initial["y"], 0.0),
                              airframe.hull_radius)
    except ConfigError as e:
        raise ConfigError(f"world: {e}") from None
    duration = spec.duration if spec.duration is not None else scenario.duration
    seen: set[tuple] = set()
    airframe = _nominal(spec)[0]
    for f in range(flights):
        inputs = spec.sample(f)
        try:
            flight_payload(inputs, airframe.mass, duration)
        except ConfigError as e:
            raise ConfigError(f"{e} (flight {f})") from None
        rate = float(inputs["control_rate_hz"])
        key = (inputs["controller"], inputs["gain_set"], rate)
        if key in seen:
            continue
        seen.add(key)
        nbytes = duration * min(1000.0, rate) * (N_COLUMNS + 3) * 8
        if nbytes > MAX_LOG_BYTES:
            raise ConfigError(f"duration_s: {duration:g} s is a {nbytes / 2**30:.1f} GiB log "
                              f"per flight at {min(1000.0, rate):g} Hz (at most "
                              f"{MAX_LOG_BYTES / 2**30:g} GiB)")
        try:
            _, _, _, config = flight_setup(spec, {**inputs, "_flight": f})
            config.ratios()
        except ConfigError as e:
            what = "inputs.gain_set" if "gain set" in str(e) else "SPEC"
            raise ConfigError(f"{what}: flight {f} cannot fly: {e}") from None


def error_row(spec: CampaignSpec, flight: int, message: str) -> dict[str, Any]:
    """The row of a flight that did not fly (its worker lost too often)."""
    row: dict[str, Any] = {"flight": flight, **spec.sample(flight)}
    row.update({k: math.nan for k in METRICS})
    row.update({"outcome": "error", "error": message})
    return row


def step_metrics(log, scenario) -> dict[str, float]:
    """Worst overshoot (%) and 2 % settling time (s; the window's length when it never
    settles) over the scenario's reference changes in the log (report.metrics' windows)."""
    from octo_sitl.report.metrics import _steps

    over, settle = 0.0, 0.0
    for e in _steps(log, scenario):
        if not e["in_log"]:
            continue
        over = max(over, e["overshoot_pct"] or 0.0)
        s = e["settling_time_s"]
        settle = max(settle, e["window_end_s"] - e["t"] if s is None else s)
    return {"overshoot_pct": over, "settling_time_s": settle}


def _trace(event: str, flight: int) -> None:
    path = os.environ.get(TRACE_ENV)
    if path:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, f"{event} {flight} {os.getpid()}\n".encode())
        finally:
            os.close(fd)


def fly_one(payload: str, flight: int) -> dict[str, Any]:
    """Fly flight `flight` of the SPEC given as `CampaignSpec.payload()`; the results row
    (COLUMNS)."""
    _trace("start", flight)
    row = _fly(payload, flight)
    _trace("end", flight)
    return row


def fly_batch(payload: str, flights: list[int]) -> list[dict[str, Any]]:
    """The rows of `flights` of the SPEC, as `fly_one` gives each: the flights that can share
    the batched kernel (sim/batch.py `batch_key`) fly together, in groups of their key; a
    flight whose set-up raises is its error row, and a group whose batch raises flies one by
    one. Each row's `wall_s` is its group's wall time (set-up, flight, metrics) divided among
    its flights."""
    from octo_sitl.sim.batch import batch_key
    from octo_sitl.sim.batch import fly_batch as fly_together

    spec = _spec(payload)
    rows: dict[int, dict[str, Any]] = {}
    groups: dict[Any, list[tuple[int, tuple]]] = {}
    for f in flights:
        _trace("start", f)
        start = time.perf_counter()
        inputs = spec.sample(f)
        try:
            setup = flight_setup(spec, {**inputs, "_flight": f})
            key = batch_key(setup)
        except Exception:  # noqa: BLE001 - fly_one gives this flight its error row
            rows[f] = _fly(payload, f)
            continue
        groups.setdefault(key, []).append((f, setup, time.perf_counter() - start))
    for group in groups.values():
        start = time.perf_counter()
        try:
            results = fly_together([setup for _, setup, _ in group], columns=METRIC_COLUMNS)
        except Exception:  # noqa: BLE001 - each flight flies alone and reports its own error
            for f, _, _ in group:
                rows[f] = _fly(payload, f)
            continue
        for (f, (_, _, scenario, config), _), res in zip(group, results, strict=True):
            row: dict[str, Any] = {"flight": f, **spec.sample(f)}
            try:
                row.update(_metrics(spec, scenario, config, res))
            except Exception as exc:  # noqa: BLE001 - as fly_one: a result, not the end
                row.update(_error(exc))
            rows[f] = row
        wall = (time.perf_counter() - start + sum(s for _, _, s in group)) / len(group)
        for f, _, _ in group:
            rows[f]["wall_s"] = wall
    for f in flights:
        _trace("end", f)
    return [rows[f] for f in flights]


_LOADED: set[tuple[str, bool]] = set()  # (a kind of flight, batched) loaded in this process


def load_kernels(payload: str, batched: bool) -> None:
    """Load (from numba's cache, or compile) the compiled flight kernels flight 0 of the SPEC
    flies (and the batched kernel's if `batched`), by flying it for two log rows in this
    process; nothing is returned or written. The local pool calls it before it forks its
    workers, so they inherit the kernels instead of each loading them (about 0.5-0.7 s of
    CPU per worker and campaign, docs/swarm.md 'Speed'). A flight that cannot be
    set up is skipped: its workers load the kernels themselves, as before."""
    from octo_sitl.sim.batch import fly_batch as fly_together
    from octo_sitl.sim.loop import fly

    spec = _spec(payload)
    try:
        airframe, plant, scenario, config = flight_setup(spec, {**spec.sample(0), "_flight": 0})
        kind = repr((config.world, config.wind_model, config.gyro_noise_density > 0.0))
        scenario = scenario.with_options(duration=2.0 / config.log_rate)
        if (kind, False) not in _LOADED:
            fly(airframe, scenario, config, plant_airframe=plant)
            _LOADED.add((kind, False))
        if batched and (kind, True) not in _LOADED:
            fly_together([(airframe, plant, scenario, config)] * 2, columns=METRIC_COLUMNS)
            _LOADED.add((kind, True))
    except Exception:  # noqa: BLE001, S110 - the workers load what they need themselves
        pass


def _metrics(spec: CampaignSpec, scenario, config, res) -> dict[str, Any]:
    """A flown flight's outcome and METRICS (but wall_s) from its FlightResult."""
    log = res.log
    e = rmse(log)
    cos_tilt = np.clip(np.cos(log["phi"]) * np.cos(log["theta"]), -1.0, 1.0)
    tilt = np.degrees(np.arccos(cos_tilt))
    det = res.detections[0] if res.detections else None
    injected = config.rotor_faults[0].time if config.rotor_faults else None
    last_change = max((c.t for c in scenario.changes), default=0.0)
    td = touchdown(log, last_change)
    if res.crash_time is not None:
        outcome = "crash"
    elif res.flip_time is not None:
        outcome = "flip"
    elif max(e.values()) > DEGRADED_RMSE_M:
        outcome = "degraded"
    else:
        outcome = "ok"
    out: dict[str, Any] = {
        "outcome": outcome,
        "rmse_x": e["x"], "rmse_y": e["y"], "rmse_z": e["z"],
        "max_tilt_deg": float(tilt.max()) if len(tilt) else math.nan,
        "saturated_fraction": res.saturated_fraction,
        "crash_time_s": res.crash_time if res.crash_time is not None else math.nan,
        "flip_time_s": res.flip_time if res.flip_time is not None else math.nan,
        "detected_rotor": det[0] if det else 0,
        "detection_latency_s": (det[1] - injected) if det and injected is not None
        else math.nan,
        "touchdown_speed_m_s": td.speed if td else math.nan,
        "world_contacts": res.contacts,
        "sim_time_s": float(log["t"][-1]) if len(log) else 0.0,
        "error": "",
    }
    if spec.overrides.get("step_metrics"):  # the tune hook (CampaignSpec.overrides)
        out.update(step_metrics(log, scenario))
    return out


def _error(exc: Exception) -> dict[str, Any]:
    """The METRICS (NaN) and error of a flight that raised."""
    last = traceback.extract_tb(exc.__traceback__)[-1]
    row: dict[str, Any] = {k: math.nan for k in METRICS}
    row.update({"outcome": "error",
                "error": f"{type(exc).__name__}: {exc} ({last.filename}:{last.lineno})"})
    return row


def _fly(payload: str, flight: int) -> dict[str, Any]:
    from octo_sitl.sim.loop import fly

    spec = _spec(payload)
    inputs = spec.sample(flight)
    row: dict[str, Any] = {"flight": flight, **inputs}
    start = time.perf_counter()
    try:
        airframe, plant, scenario, config = flight_setup(spec, {**inputs, "_flight": flight})
        res = fly(airframe, scenario, config, plant_airframe=plant)
        row.update(_metrics(spec, scenario, config, res))
    except Exception as exc:  # a flight that raises is a result, not the campaign's end
        row.update(_error(exc))
    row["wall_s"] = time.perf_counter() - start
    return row
