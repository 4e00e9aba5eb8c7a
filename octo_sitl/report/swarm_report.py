"""Swarm metrics (swarm.json), the top view of every trajectory (swarm.png) and the formation's
animation (swarm.gif) of a multi-vehicle flight (issue 15, docs/swarm.md).

Positions are the logged state (the in-process loop logs the truth it feeds back), in the
world NED frame; figures are drawn east to the right, north up, as world_figure.py.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl.log import FlightLog
from octo_sitl.physics.world import World
from octo_sitl.sim.formation import closest_approach, first_below

SWARM_JSON = "swarm.json"
SWARM_FIGURE = "swarm.png"
SWARM_ANIMATION = "swarm.gif"
ANIMATION_FPS = 10  # frames per second of sim time and of the GIF (real time playback)
MAX_FRAMES = 200  # a flight longer than 20 s is shown faster (the frames say the time)


def positions(logs: Sequence[FlightLog]) -> tuple[np.ndarray, np.ndarray]:
    """(times (T,), positions (N, T, 3)) on the longest log's rows; NaN after a vehicle's log
    ends (a crash). Logs on other times (the processes of `stack --vehicles`: each log on its
    own samples) are interpolated linearly onto those times, NaN outside their span."""
    longest = max(logs, key=len)
    times = np.asarray(longest["t"]) if len(longest) else np.zeros(0)
    pos = np.full((len(logs), len(times), 3), np.nan)
    for i, lg in enumerate(logs):
        n = len(lg)
        if not n:
            continue
        t = np.asarray(lg["t"])
        xyz = np.column_stack([lg["x"], lg["y"], lg["z"]])
        if n <= len(times) and np.array_equal(t, times[:n]):
            pos[i, :n] = xyz
            continue
        inside = (times >= t[0]) & (times <= t[-1])
        for k in range(3):
            pos[i, inside, k] = np.interp(times[inside], t, xyz[:, k])
    return times, pos


def slot_rmse(log: FlightLog) -> dict[str, float | None]:
    """Truth RMSE (m) to the slot's reference per axis and in 3-D, over the whole log."""
    if not len(log):
        return {"x": None, "y": None, "z": None, "3d": None}
    err = np.column_stack([np.asarray(log[a]) - np.asarray(log[f"{a}_ref"]) for a in "xyz"])
    out: dict[str, float | None] = {a: float(np.sqrt(np.mean(err[:, k] ** 2)))
                                    for k, a in enumerate("xyz")}
    out["3d"] = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    return out


def swarm_metrics(logs: Sequence[FlightLog], results: Sequence[Any], contacts: Sequence[Any],
                  n_contacts: int, min_separation: float, run: dict[str, Any]) -> dict:
    """swarm.json: per-vehicle slot RMSE and outcome, the minimum separation over the flight
    (pair and time), the first time below the formation's limit, the vehicle-vehicle
    contacts and collisions."""
    times, pos = positions(logs)
    low = closest_approach(times, pos) if len(times) else None
    below = first_below(times, pos, min_separation) if len(times) else None
    per_vehicle = []
    for i, (lg, r) in enumerate(zip(logs, results, strict=True)):
        per_vehicle.append({
            "vehicle": i,
            "slot_rmse_m": slot_rmse(lg),
            "crashed": r.crash_time is not None,
            "crash_time_s": r.crash_time,
            "crash_reason": r.crash_reason,
            "simulated_s": float(lg["t"][-1]) if len(lg) else 0.0,
        })
    rmse3 = [v["slot_rmse_m"]["3d"] for v in per_vehicle if v["slot_rmse_m"]["3d"] is not None]
    return {
        "vehicles": len(logs),
        "per_vehicle": per_vehicle,
        "max_slot_rmse_3d_m": max(rmse3) if rmse3 else None,
        "min_separation_limit_m": min_separation,
        "min_separation": (None if low is None else
                           {"distance_m": low.distance, "t_s": low.t, "pair": [low.i, low.j]}),
        "below_limit": (None if below is None else
                        {"distance_m": below.distance, "t_s": below.t,
                         "pair": [below.i, below.j]}),
        "contacts": n_contacts,
        "collisions": [{"t_s": c.t, "pair": [c.i, c.j], "speed_m_s": c.speed,
                        "striker": c.striker} for c in contacts if c.crash],
        "crashed_vehicles": sum(1 for v in per_vehicle if v["crashed"]),
        "run": run,
    }


def summary_lines(metrics: dict, rmse_label: str) -> list[str]:
    """The console summary of `swarm_metrics`: one line per vehicle (its RMSE to its slot,
    labelled `rmse_label`, cm; a crash), the minimum separation, each collision."""
    lines = []
    for v in metrics["per_vehicle"]:
        r = v["slot_rmse_m"]
        rm = ("n/a" if r["3d"] is None else
              f"{r['x'] * 100:.2f}/{r['y'] * 100:.2f}/{r['z'] * 100:.2f} cm (3-D "
              f"{r['3d'] * 100:.2f} cm)")
        crash = f"; CRASHED at t = {v['crash_time_s']:.3f} s: {v['crash_reason']}" \
            if v["crashed"] else ""
        lines.append(f"vehicle {v['vehicle']}: {rmse_label} x/y/z {rm}{crash}")
    low = metrics["min_separation"]
    if low is not None:
        lines.append(f"minimum separation {low['distance_m']:.3f} m (vehicles {low['pair'][0]} "
                     f"and {low['pair'][1]} at t = {low['t_s']:.2f} s; limit "
                     f"{metrics['min_separation_limit_m']:.2f} m)")
    for c in metrics["collisions"]:
        lines.append(f"COLLISION: vehicles {c['pair'][0]} and {c['pair'][1]} at t = "
                     f"{c['t_s']:.3f} s, {c['speed_m_s']:.2f} m/s: a crash of both")
    return lines


def write_swarm_json(metrics: dict, path: Path) -> Path:
    """swarm.json (NaN and inf as null)."""

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        return x

    Path(path).write_text(json.dumps(clean(metrics), indent=2) + "\n")
    return Path(path)


def _top_axes(fig, world: World | None):
    ax = fig.add_subplot(1, 1, 1)
    if world is not None and world.has_geometry:
        from octo_sitl.report.world_figure import draw_world

        draw_world(ax, world, "top")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("y east (m)")
    ax.set_ylabel("x north (m)")
    ax.grid(True, linewidth=0.3)
    return ax


def write_swarm_figure(logs: Sequence[FlightLog], path: Path, *, hull_radius: float,
                       world: World | None = None, title: str = "") -> Path:
    """Top view of every vehicle's trajectory (solid) and its slot reference (dotted), the
    hulls at the end, crashes marked x."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=(7, 7), dpi=100)
    FigureCanvasAgg(fig)
    ax = _top_axes(fig, world)
    colours = [f"C{i % 10}" for i in range(len(logs))]
    for i, lg in enumerate(logs):
        if not len(lg):
            continue
        step = max(1, len(lg) // 3000)
        y, x = np.asarray(lg["y"])[::step], np.asarray(lg["x"])[::step]
        ax.plot(np.asarray(lg["y_ref"])[::step], np.asarray(lg["x_ref"])[::step], ":",
                color=colours[i], linewidth=0.8)
        ax.plot(y, x, color=colours[i], linewidth=1.0,
                label=f"vehicle {i}" if len(logs) <= 10 else None)
        ax.add_patch(Circle((y[-1], x[-1]), hull_radius, fill=False, color=colours[i],
                            linewidth=0.8))
    ax.autoscale_view()
    if len(logs) <= 10:
        ax.legend(fontsize=8, loc="best")
    ax.set_title(title or f"{len(logs)} vehicles, top view (dotted: slot references)",
                 fontsize=10)
    fig.savefig(path, dpi=100, format="png")
    return Path(path)


def write_swarm_animation(logs: Sequence[FlightLog], path: Path, *, hull_radius: float,
                          world: World | None = None) -> Path | None:
    """A GIF of the formation from above at ANIMATION_FPS (PillowWriter; small: 220 x 220
    pixels, at most MAX_FRAMES frames); None when Pillow is missing."""
    try:
        import PIL  # noqa: F401 - PillowWriter needs it
        from matplotlib.animation import FuncAnimation, PillowWriter
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle
    except ImportError:
        return None
    times, pos = positions(logs)
    if not len(times):
        return None
    dt = float(times[1] - times[0]) if len(times) > 1 else 1.0
    every = max(1, int(round(1.0 / (ANIMATION_FPS * dt))))
    frames = np.arange(0, len(times), every)
    if len(frames) > MAX_FRAMES:
        frames = frames[np.linspace(0, len(frames) - 1, MAX_FRAMES).astype(int)]
    fig = Figure(figsize=(4.4, 4.4), dpi=50)
    FigureCanvasAgg(fig)
    ax = _top_axes(fig, world)
    ax.set_aspect("equal", adjustable="box")
    finite = pos[np.isfinite(pos[:, :, 0])]
    lo, hi = finite.min(axis=0) - 2 * hull_radius, finite.max(axis=0) + 2 * hull_radius
    ax.set_xlim(lo[1], hi[1])
    ax.set_ylim(lo[0], hi[0])
    hulls = [ax.add_patch(Circle((0.0, 0.0), hull_radius, fill=False, color=f"C{i % 10}"))
             for i in range(pos.shape[0])]
    label = ax.set_title("", fontsize=9)

    def draw(k):
        for i, c in enumerate(hulls):
            p = pos[i, k]
            if np.isfinite(p[0]):
                c.center = (p[1], p[0])
            else:
                c.set_linestyle("--")
        label.set_text(f"t = {times[k]:.1f} s")
        return [*hulls, label]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=ANIMATION_FPS))
    return Path(path)
