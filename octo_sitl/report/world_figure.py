"""The world's geometry (walls, pipes, ceiling, floor) with the flown trajectory: top and side
views, one PNG (`world.png`), for a run in a world with geometry (physics/world.py).

Top view: east to the right, north up (as Fig. 8 d). Side view: north to the right, altitude
(-z) up. Walls are drawn as their outlines projected on each plane, pipes as their silhouette
(the projected axis +- the outer radius; a circle when seen along the axis).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from octo_sitl.log import FlightLog
from octo_sitl.physics.world import Pipe, Wall, World

WORLD_FIGURE = "world.png"
WALL_COLOUR = "tab:gray"
PIPE_COLOUR = "tab:blue"
MAX_POINTS = 4000


def _wall_outline(w: Wall, plane: str) -> np.ndarray:
    """(n, 2) outline of the box projected on the plane: 'top' (east, north) or 'side'
    (north, altitude)."""
    xy = w.corners_xy()  # north, east
    if plane == "top":
        return xy[:, ::-1]
    x_lo, x_hi = xy[:, 0].min(), xy[:, 0].max()
    z_lo, z_hi = w.centre[2] - w.size[2] / 2.0, w.centre[2] + w.size[2] / 2.0
    return np.array([[x_lo, -z_hi], [x_hi, -z_hi], [x_hi, -z_lo], [x_lo, -z_lo]])


def _project(v: np.ndarray, plane: str) -> np.ndarray:
    """NED vector(s) -> plane coordinates (top: east, north; side: north, altitude)."""
    v = np.atleast_2d(v)
    if plane == "top":
        return np.column_stack([v[:, 1], v[:, 0]])
    return np.column_stack([v[:, 0], -v[:, 2]])


def _draw_pipe(ax: Axes, p: Pipe, plane: str) -> None:
    c = np.array(p.centre)
    a = np.array(p.axis)
    r = p.radius + p.wall_thickness
    ends = _project(np.array([c - a * p.length / 2.0, c + a * p.length / 2.0]), plane)
    d = ends[1] - ends[0]
    n = float(np.hypot(*d))
    if n < 1e-6 * p.length:  # seen along the axis: a ring
        centre = _project(c, plane)[0]
        ax.add_patch(Circle(tuple(centre), r, fill=False, color=PIPE_COLOUR, linewidth=1.5))
        ax.add_patch(Circle(tuple(centre), p.radius, fill=False, color=PIPE_COLOUR,
                            linewidth=0.8, linestyle="--"))
        return
    perp = np.array([-d[1], d[0]]) / n
    for sgn in (1.0, -1.0):
        seg = ends + sgn * r * perp
        ax.plot(seg[:, 0], seg[:, 1], color=PIPE_COLOUR, linewidth=1.5)
    for e in ends:  # the open ends
        seg = np.array([e + r * perp, e - r * perp])
        ax.plot(seg[:, 0], seg[:, 1], color=PIPE_COLOUR, linewidth=0.8, linestyle=":")


def _draw_world(ax: Axes, world: World, plane: str) -> None:
    # Seen from the side, walls stand in front of each other and of the path: lighter.
    alpha = 0.5 if plane == "top" else 0.2
    for w in world.walls:
        ax.add_patch(Polygon(_wall_outline(w, plane), closed=True, facecolor=WALL_COLOUR,
                             edgecolor="black", alpha=alpha, linewidth=0.8))
    for p in world.pipes:
        _draw_pipe(ax, p, plane)
    if plane == "side":
        ax.axhline(0.0, color="saddlebrown", linewidth=1.2, label="floor")
        if world.ceiling is not None:
            ax.axhline(world.ceiling, color="dimgray", linewidth=1.2, linestyle="--",
                       label="ceiling")


def draw_world(ax: Axes, world: World, plane: str) -> None:
    """Draw `world` on `ax` in the plane 'top' (east, north) or 'side' (north, altitude)."""
    _draw_world(ax, world, plane)


def write_world_figure(log: FlightLog, world: World, path: Path, *, hull_radius: float,
                       crash_time: float | None = None) -> Path:
    """Draw `world` and the trajectory of `log` (x, y, z NED) into `path`."""
    fig = Figure(figsize=(12, 6), dpi=100)
    FigureCanvasAgg(fig)
    n = len(log)
    idx = np.unique(np.linspace(0, max(n - 1, 0), min(n, MAX_POINTS)).astype(int)) if n else []
    pos = np.column_stack([log["x"], log["y"], log["z"]])[idx] if n else np.zeros((0, 3))
    for k, (plane, title, xl, yl) in enumerate((
            ("top", "top view (north up)", "y east (m)", "x north (m)"),
            ("side", "side view", "x north (m)", "altitude -z (m)"))):
        ax = fig.add_subplot(1, 2, k + 1)
        _draw_world(ax, world, plane)
        if len(pos):
            tr = _project(pos, plane)
            ax.plot(tr[:, 0], tr[:, 1], color="black", linewidth=1.0, label="trajectory",
                    zorder=5)
            ax.add_patch(Circle(tuple(tr[-1]), hull_radius, fill=False, color="tab:red",
                                linewidth=0.8, label=f"hull (r {hull_radius:g} m) at end"))
            if crash_time is not None:
                j = int(np.searchsorted(log["t"], crash_time))
                j = min(j, n - 1)
                c = _project(np.array([log["x"][j], log["y"][j], log["z"][j]]), plane)[0]
                ax.plot(c[0], c[1], "x", color="tab:red", markersize=10, label="crash")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title, fontsize=10)
        ax.grid(True, linewidth=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"world '{world.name}': {world.description or world.source}"
                 f" (positioning {', '.join(world.positioning)})")
    fig.savefig(path, dpi=100, format="png")
    return Path(path)


