"""Flight metrics of a logged run (paper Sec. 5.3, SPEC §6 and §11).

`compute_metrics` reduces a `FlightLog` (SI units, NED, z down, altitude = -z) and its
`Scenario` to a JSON-serialisable dict: tracking errors, step responses, tilt, rotor
saturation, thrust extremes, hover thrust and rotor speed, yaw excursion, the effect of the
roll disturbance and the flight outcome. Every statistic tolerates a truncated log (a run that
ended at a crash) and NaN cells (the PX4 plant logs NaN gains and references): a value that
cannot be computed is `None`, never NaN, in the result.

Definitions (all windows are half-open [start, end) in log time t, s):

- RMSE: over every row where both signal and reference are finite. A NaN reference cell is
  filled from the scenario (`reference_signals`); psi errors are wrapped to (-pi, pi].
- Steps: one entry per reference change, in time order. `from` is the axis' reference value
  before the change, `to` its value after it (the final value, also for smooth profiles).
  The window runs from the change to the next change of any axis, or to the end of the log.
  Overshoot: the largest excursion past `to` in the direction of the move, in % of
  |to - from| (0 if the signal never passes `to`). Settling time: from the change until the
  first row of the last run of rows inside the 2 % band |s - to| <= 0.02 |to - from| that
  lasts to the end of the window; None if the window's last row is outside the band (the
  resolution is one log period). A change at or after the end of the log has None entries.
- Airborne part (thrust extremes, rotor saturation): from the first row with thrust > 0.1 N or
  altitude > 0.05 m (the take-off thrust peak happens while still on the ground) to the last
  row with altitude > 0.05 m (touchdown); rows on the ground after landing are excluded. If
  the vehicle never climbs above 0.05 m, the rows with thrust > 0.1 N are used. Rotor
  saturation is the fraction of the airborne rows with a rotor at a speed limit: on the
  ground before take-off and after touchdown a rotor at its minimum is idling, not saturated.
- Hover window: the `HOVER_WINDOW_S` = 1 s before the second distinct reference-change time
  (the paper scenario: [5, 6) s, settled at 1 m before x moves); with fewer than two change
  times, the 1 s before the end of the log.
- Disturbance: y deviation = max |y - y_ref| for |t - b| <= 3 c (b peak time, c width).
- Flip: the first row where cos(phi) cos(theta) < 0 (body z points above the horizon).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl.log import FlightLog
from octo_sitl.scenario import REFERENCE_AXES, Scenario

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
SETTLING_BAND = 0.02  # fraction of |to - from|
HOVER_WINDOW_S = 1.0
AIRBORNE_ALTITUDE_M = 0.05
AIRBORNE_THRUST_N = 0.1
SATURATION_RTOL = 1e-6
DISTURBANCE_HALF_WINDOW_WIDTHS = 3.0
N_ROTORS = 8
ROTOR_COLUMNS = tuple(f"w{k}" for k in range(1, N_ROTORS + 1))
_POSITION_COLUMNS = {"x": "x", "y": "y", "z": "z", "psi": "psi"}


@dataclass
class FlightOutcome:
    """How the run ended, as the simulator saw it (times in s of log time)."""

    crashed: bool = False
    crash_time: float | None = None
    crash_reason: str = ""
    flipped: bool = False
    flip_time: float | None = None


def json_safe(value: Any) -> Any:
    """A copy of `value` that `json.dumps(..., allow_nan=False)` accepts.

    NaN and +-inf become None; numpy scalars and arrays become Python numbers and lists;
    tuples become lists; dict keys become strings.
    """
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, Path):
        return str(value)
    return value


def write_metrics(metrics: dict, path: str | Path) -> None:
    """Write `metrics` as strict JSON (indent 2, NaN/inf written as null)."""
    text = json.dumps(json_safe(metrics), indent=2, allow_nan=False)
    Path(path).write_text(text + "\n")


def _finite_or_none(x: float | np.floating | None) -> float | None:
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _nanmax(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else None


def _nanmin(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.min()) if a.size else None


def _nanmean(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else None


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi] (rad)."""
    return -((-a + math.pi) % (2.0 * math.pi) - math.pi)


def scenario_reference(scenario: Scenario, t: np.ndarray) -> np.ndarray:
    """The scenario's (x, y, z, psi) reference at times `t` (s): array (len(t), 4), m and rad.

    Vectorised equivalent of `Scenario.reference` (steps, or quintic transitions of
    `transition_time` with zero velocity and acceleration at both ends).
    """
    t = np.asarray(t, dtype=float)
    axis_idx, t0, delta, base = scenario.change_arrays()
    out = np.tile(base, (t.size, 1))
    duration = scenario.transition_time if scenario.profile == "smooth" else 0.0
    for a, ts, d in zip(axis_idx, t0, delta, strict=True):
        tau = t - ts
        if duration > 0.0:
            u = np.clip(tau / duration, 0.0, 1.0)
            s = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
        else:
            s = (tau >= 0.0).astype(float)
        s = np.where(tau < 0.0, 0.0, s)
        out[:, a] += d * s
    return out


def reference_signals(log: FlightLog, scenario: Scenario) -> dict[str, np.ndarray]:
    """x_ref, y_ref, z_ref, psi_ref (m, rad; NED) of every row.

    Taken from the log; cells that are NaN or missing (the PX4 plant logs none) are filled
    from the scenario at the row's time.
    """
    t = log["t"]
    fallback: np.ndarray | None = None
    out: dict[str, np.ndarray] = {}
    for i, axis in enumerate(REFERENCE_AXES):
        name = f"{axis}_ref"
        col = np.array(log[name], dtype=float) if name in log else np.full(len(log), np.nan)
        bad = ~np.isfinite(col)
        if bad.any():
            if fallback is None:
                fallback = scenario_reference(scenario, t)
            col[bad] = fallback[bad, i]
        out[axis] = col
    return out


def _column(log: FlightLog, name: str) -> np.ndarray:
    """A column as float array, all NaN if the log lacks it."""
    if name in log:
        return np.asarray(log[name], dtype=float)
    return np.full(len(log), np.nan)


def _rmse(err: np.ndarray) -> float | None:
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err**2))) if err.size else None


def _tilt(log: FlightLog) -> np.ndarray:
    """cos(phi) cos(theta): the NED z component of body z (1 level, < 0 upside down)."""
    return np.cos(_column(log, "phi")) * np.cos(_column(log, "theta"))


def _step_entry(
    t: np.ndarray,
    signal: np.ndarray,
    t_change: float,
    t_end: float,
    v_from: float,
    v_to: float,
    wrap: bool,
) -> dict[str, Any]:
    """Overshoot and settling of one reference change over the rows t_change <= t < t_end."""
    entry: dict[str, Any] = {"overshoot_pct": None, "settling_time_s": None,
                             "peak_deviation": None}
    size = abs(v_to - v_from)
    sel = (t >= t_change) & (t < t_end)
    if not sel.any() or size == 0.0:
        return entry
    tw, dev = t[sel], signal[sel] - v_to
    if wrap:
        dev = _wrap_pi(dev)
    finite = np.isfinite(dev)
    if not finite.any():
        return entry
    direction = math.copysign(1.0, v_to - v_from)
    beyond = direction * dev[finite]
    peak = float(beyond.max())
    entry["peak_deviation"] = peak
    entry["overshoot_pct"] = max(peak, 0.0) / size * 100.0
    inside = np.abs(np.where(finite, dev, np.inf)) <= SETTLING_BAND * size
    if inside[-1]:
        outside = np.flatnonzero(~inside)
        first_in = 0 if outside.size == 0 else int(outside[-1]) + 1
        entry["settling_time_s"] = float(tw[first_in] - t_change)
    return entry


def _steps(log: FlightLog, scenario: Scenario) -> list[dict[str, Any]]:
    t = _column(log, "t")
    t_last = float(t[-1]) if len(t) else -math.inf
    changes = sorted(scenario.changes, key=lambda c: c.t)
    times = sorted({c.t for c in changes})
    current = dict(scenario.initial)
    entries = []
    for c in changes:
        v_from, v_to = current[c.axis], c.value
        current[c.axis] = v_to
        later = [tc for tc in times if tc > c.t]
        t_end = later[0] if later else math.inf
        in_log = c.t <= t_last and len(t) > 0
        entry: dict[str, Any] = {
            "axis": c.axis,
            "t": c.t,
            "from": v_from,
            "to": v_to,
            "window_end_s": min(t_end, scenario.duration),
            "in_log": bool(in_log),
        }
        if in_log:
            stats = _step_entry(
                t, _column(log, _POSITION_COLUMNS[c.axis]), c.t, t_end, v_from, v_to,
                wrap=c.axis == "psi",
            )
        else:
            stats = {"overshoot_pct": None, "settling_time_s": None, "peak_deviation": None}
        entry.update(stats)
        # The window is cut short when the log ends before the next change (or the end).
        entry["window_truncated"] = bool(
            t_last < min(t_end, scenario.duration) - 1.5 * _period(t)
        )
        entries.append(entry)
    return entries


def _period(t: np.ndarray) -> float:
    """The median log period (s), 0 for fewer than two rows."""
    if t.size < 2:
        return 0.0
    d = np.diff(t)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else 0.0


def _saturated_rows(
    log: FlightLog, rotor_speed_min: float, rotor_speed_max: float
) -> tuple[np.ndarray, str]:
    """Boolean per row: any rotor at a speed limit; and the source used."""
    if "saturated" in log:
        sat = np.asarray(log["saturated"], dtype=float)
        if np.isfinite(sat).any():
            return np.where(np.isfinite(sat), sat > 0, False), "saturated column"
    w = np.column_stack([_column(log, c) for c in ROTOR_COLUMNS]) if len(log) else np.empty((0, 8))
    low = w <= rotor_speed_min * (1.0 + SATURATION_RTOL)
    high = w >= rotor_speed_max * (1.0 - SATURATION_RTOL)
    return (low | high).any(axis=1), "rotor speeds"


def _airborne(log: FlightLog) -> np.ndarray:
    """Boolean per row: the airborne part of the flight (see the module docstring)."""
    alt = -_column(log, "z")
    thrust = _column(log, "thrust")
    up = alt > AIRBORNE_ALTITUDE_M
    pushing = thrust > AIRBORNE_THRUST_N
    mask = np.zeros(len(log), dtype=bool)
    if up.any():
        started = np.flatnonzero(up | pushing)[0]
        landed = np.flatnonzero(up)[-1]
        mask[started : landed + 1] = True
    else:
        mask = pushing
    return mask


def _hover_window(log: FlightLog, scenario: Scenario) -> tuple[float, float] | None:
    """[start, end) of the hover window (s), or None for an empty log."""
    t = _column(log, "t")
    if not len(t):
        return None
    times = sorted({c.t for c in scenario.changes})
    end = times[1] if len(times) >= 2 else float(t[-1]) + _period(t)
    return end - HOVER_WINDOW_S, end


def compute_metrics(
    log: FlightLog,
    scenario: Scenario,
    *,
    rotor_speed_min: float,
    rotor_speed_max: float,
    mass: float,
    gravity: float,
    thrust_coefficient: float,
    outcome: FlightOutcome,
) -> dict:
    """Metrics of one flight as a JSON-serialisable dict (no NaN: missing values are None).

    rotor_speed_min/max: rotor speed limits in rad/s (as the log's w1..w8); mass kg;
    gravity m/s^2; thrust_coefficient cT in N s^2 (f_k = cT w_k^2). See the module docstring
    for the windows and thresholds.
    """
    t = _column(log, "t")
    n = len(log)
    refs = reference_signals(log, scenario)

    rmse_m = {a: _rmse(_column(log, a) - refs[a]) for a in ("x", "y", "z")}
    rmse_rad = {"psi": _rmse(_wrap_pi(_column(log, "psi") - refs["psi"]))}

    tilt_cos = _tilt(log)
    tilt_deg = np.degrees(np.arccos(np.clip(tilt_cos, -1.0, 1.0)))

    sat, sat_source = _saturated_rows(log, rotor_speed_min, rotor_speed_max)
    w_all = np.column_stack([_column(log, c) for c in ROTOR_COLUMNS]) if n else np.empty((0, 8))

    thrust = _column(log, "thrust")
    airborne = _airborne(log)
    air_t = t[airborne]
    thrust_air = thrust[airborne]

    hover_thrust = hover_rpm = None
    window = _hover_window(log, scenario)
    hover_rows = 0
    if window is not None:
        in_win = (t >= window[0]) & (t < window[1])
        hover_rows = int(in_win.sum())
        if hover_rows:
            hover_thrust = _nanmean(thrust[in_win])
            w_win = w_all[in_win]
            per_rotor = []
            for k in range(N_ROTORS):
                wk = w_win[:, k]
                wk = wk[np.isfinite(wk)]
                if wk.size:
                    per_rotor.append(math.sqrt(float(np.mean(wk**2))))
            if len(per_rotor) == N_ROTORS:
                hover_rpm = float(np.mean(per_rotor)) * RAD_S_TO_RPM
    hover_expected = mass * gravity
    hover_rpm_expected = math.sqrt(hover_expected / (N_ROTORS * thrust_coefficient)) * RAD_S_TO_RPM

    d = scenario.disturbance
    half = DISTURBANCE_HALF_WINDOW_WIDTHS * d.width
    near = np.abs(t - d.peak_time) <= half
    y_dev = np.abs(_column(log, "y") - refs["y"])
    y_dev_near = np.where(near & np.isfinite(y_dev), y_dev, -np.inf)
    y_dev_max = y_dev_time = None
    if n and np.isfinite(y_dev_near).any():
        i = int(np.argmax(y_dev_near))
        y_dev_max, y_dev_time = float(y_dev_near[i]), float(t[i])
    dist_logged = np.fmax(np.abs(_column(log, "dist_phi")), np.abs(_column(log, "dist_phi_cmd")))

    flip_rows = np.flatnonzero(tilt_cos < 0.0)
    flip_log = float(t[flip_rows[0]]) if flip_rows.size else None
    flipped = bool(outcome.flipped) or flip_log is not None
    if outcome.flipped:
        flip_time, flip_source = _finite_or_none(outcome.flip_time), "simulator"
    elif flip_log is not None:
        flip_time, flip_source = flip_log, "log"
    else:
        flip_time, flip_source = None, None
    t_end = float(t[-1]) if n else None

    w_rpm = w_all * RAD_S_TO_RPM
    psi_deg = np.degrees(_column(log, "psi"))
    metrics: dict[str, Any] = {
        "rows": n,
        "log_period_s": _period(t),
        "log_end_s": t_end,
        "scenario": {"name": scenario.name, "duration_s": scenario.duration,
                     "profile": scenario.profile},
        "rmse_m": rmse_m,
        "rmse_rad": rmse_rad,
        "steps": _steps(log, scenario),
        "max_tilt_deg": _nanmax(tilt_deg),
        "rotor_saturated_fraction": (float(sat[airborne].mean()) if airborne.any()
                                     else float(sat.mean()) if n else None),
        "rotor_saturated_source": sat_source,
        "rotor_speed_rpm": {"min": _nanmin(w_rpm.ravel()), "max": _nanmax(w_rpm.ravel())},
        "thrust_N": {
            "min": _nanmin(thrust_air),
            "max": _nanmax(thrust_air),
            "airborne_s": [float(air_t[0]), float(air_t[-1])] if air_t.size else None,
            "hover": hover_thrust,
            "hover_expected": hover_expected,
            "hover_window_s": list(window) if window is not None else None,
            "hover_window_rows": hover_rows,
        },
        "hover_rotor_speed_rpm": hover_rpm,
        "hover_rotor_speed_expected_rpm": hover_rpm_expected,
        "yaw_deg": {"min": _nanmin(psi_deg), "max": _nanmax(psi_deg)},
        "disturbance": {
            "placement": d.placement,
            "amplitude_N_m": d.amplitude,
            "peak_time_s": d.peak_time,
            "width_s": d.width,
            "logged_peak_N_m": _nanmax(dist_logged),
            "y_deviation_m": y_dev_max,
            "y_deviation_time_s": y_dev_time,
            "window_s": [d.peak_time - half, d.peak_time + half],
        },
        "outcome": {
            "crashed": bool(outcome.crashed),
            "crash_time": _finite_or_none(outcome.crash_time),
            "crash_reason": outcome.crash_reason,
            "flipped": flipped,
            "flip_time": flip_time,
            "flip_source": flip_source,
            "flip_time_log": flip_log,
            "truncated": bool(t_end is None or t_end < scenario.duration - 1.5 * _period(t)),
        },
    }
    return json_safe(metrics)
