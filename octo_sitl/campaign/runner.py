"""One campaign flight: a SPEC and a flight index in, one results row out (no files, no
figures). `fly_one` is what every engine runs on its workers; it is a plain top-level
function of picklable arguments, deterministic for a given (SPEC, flight).

Outcome of a flight: `crash` (hit the ground too fast or too tilted), `flip` (turned over
without a crash), `degraded` (completed, some axis' position RMSE above DEGRADED_RMSE_M),
`ok`, or `error` (the flight raised; the message is in `error`).
"""

from __future__ import annotations

import functools
import json
import math
import time
import traceback
from dataclasses import replace
from typing import Any

import numpy as np

from octo_sitl.campaign.spec import INPUTS, CampaignSpec
from octo_sitl.physics.faults import RotorFault
from octo_sitl.report.fault_report import rmse, touchdown

DEGRADED_RMSE_M = 0.05
OUTCOMES = ("ok", "degraded", "flip", "crash", "error")
METRICS = ("rmse_x", "rmse_y", "rmse_z", "max_tilt_deg", "saturated_fraction",
           "crash_time_s", "flip_time_s", "detected_rotor", "detection_latency_s",
           "touchdown_speed_m_s", "sim_time_s", "wall_s")
COLUMNS = ("flight", *INPUTS, "outcome", *METRICS, "error")


@functools.lru_cache(maxsize=4)
def _spec(doc_json: str) -> CampaignSpec:
    return CampaignSpec.from_doc(json.loads(doc_json))


@functools.lru_cache(maxsize=4)
def _nominal(scenario: str):
    from octo_sitl.scenario import load_scenario
    from octo_sitl.vehicle.airframe import load_airframe

    return load_airframe(), load_scenario(None if scenario == "paper" else scenario)


def flight_setup(spec: CampaignSpec, inputs: dict[str, Any]):
    """(controller airframe, plant airframe, scenario, FlightConfig) of one flight."""
    from octo_sitl.control.gain_sets import select_gain_set
    from octo_sitl.sim.loop import FlightConfig

    airframe, scenario = _nominal(spec.scenario)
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
    speed, frm = float(inputs["wind_speed_m_s"]), math.radians(inputs["wind_from_deg"])
    gust = inputs["gust_intensity"]
    windy = speed > 0.0 or gust != "none"
    config = FlightConfig.at_rate(
        float(inputs["control_rate_hz"]),
        fuzzy=fuzzy,
        motor_time_constant=float(inputs["motor_lag_s"]),
        rotor_faults=faults,
        reallocation=bool(inputs["reallocation"]),
        wind_model="dryden" if windy else "constant",
        # The wind blows from `wind_from_deg` (meteorological), so toward that + 180 deg.
        mean_wind=(-speed * math.cos(frm), -speed * math.sin(frm), 0.0),
        gust_intensity=gust,
        # The gust's own stream (SPEC.sample uses [seed, flight, j] with j < len(INPUTS)).
        seed=int(np.random.SeedSequence([spec.seed, inputs["_flight"], 1_000])
                 .generate_state(1)[0]),
    )
    return airframe, plant, scenario, config


def fly_one(doc_json: str, flight: int) -> dict[str, Any]:
    """Fly flight `flight` of the SPEC given as JSON; the results row (COLUMNS)."""
    from octo_sitl.sim.loop import fly

    spec = _spec(doc_json)
    inputs = spec.sample(flight)
    row: dict[str, Any] = {"flight": flight, **inputs}
    start = time.perf_counter()
    try:
        airframe, plant, scenario, config = flight_setup(spec, {**inputs, "_flight": flight})
        res = fly(airframe, scenario, config, plant_airframe=plant)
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
        row.update({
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
            "sim_time_s": float(log["t"][-1]) if len(log) else 0.0,
            "error": "",
        })
    except Exception as exc:  # a flight that raises is a result, not the campaign's end
        last = traceback.extract_tb(exc.__traceback__)[-1]
        row.update({k: math.nan for k in METRICS})
        row.update({"outcome": "error",
                    "error": f"{type(exc).__name__}: {exc} ({last.filename}:{last.lineno})"})
    row["wall_s"] = time.perf_counter() - start
    return row
