"""The paper's Figures 7-15 (Sec. 5.3) drawn from a flight log, as PNG files.

Matplotlib's object-oriented API with the Agg canvas only (no pyplot, no display, no global
state). Long logs are decimated for drawing with a min/max envelope per bucket, so peaks and
saturation spikes stay visible; metrics never use decimated data. Columns that are missing or
all NaN (the PX4 plant logs NaN gains and references) are drawn as "not logged"; NaN
references are filled from the scenario. Desired signals are red, actual black, as in the
paper. Altitude is -z (NED, z down).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from octo_sitl.log import FlightLog
from octo_sitl.report.metrics import (
    RAD_S_TO_RPM,
    FlightOutcome,
    reference_signals,
)
from octo_sitl.scenario import Scenario

MAX_PLOT_POINTS = 4000  # per line, after envelope decimation
DPI = 100
DESIRED = "tab:red"
ACTUAL = "black"
GAIN_COLOURS = {"kp": "tab:blue", "kv": "tab:orange", "ki": "tab:green"}
# Unit of kp per axis (kv has this unit times s, ki this unit per s); x and y produce the
# roll/pitch references of Eq. (26), so their gains act on metres and give radians.
GAIN_UNITS = {"phi": "N m/rad", "theta": "N m/rad", "psi": "N m/rad", "z": "N/m",
              "x": "rad/m", "y": "rad/m"}


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_PLOT_POINTS
             ) -> tuple[np.ndarray, np.ndarray]:
    """Decimate (t, y) to at most ~max_points, keeping each bucket's min and max in order.

    NaN cells are ignored inside a bucket; a bucket of NaN only stays NaN (a gap).
    """
    n = t.size
    if n <= max_points:
        return t, y
    k = int(math.ceil(n / (max_points // 2)))
    m = n // k
    head_t, head_y = t[: m * k].reshape(m, k), y[: m * k].reshape(m, k)
    finite = np.isfinite(head_y)
    i_min = np.argmin(np.where(finite, head_y, np.inf), axis=1)
    i_max = np.argmax(np.where(finite, head_y, -np.inf), axis=1)
    first = np.minimum(i_min, i_max)
    second = np.maximum(i_min, i_max)
    rows = np.arange(m)
    idx = np.column_stack([first, second])
    tt = head_t[rows[:, None], idx].ravel()
    yy = head_y[rows[:, None], idx].ravel()
    if m * k < n:  # the tail bucket, kept as is
        tt = np.concatenate([tt, t[m * k :]])
        yy = np.concatenate([yy, y[m * k :]])
    return tt, yy


class _Plotter:
    """Shared state of one `write_figures` call: the log, references and event markers."""

    def __init__(self, log: FlightLog, scenario: Scenario, outcome: FlightOutcome | None):
        self.log = log
        self.scenario = scenario
        self.t = np.asarray(log["t"], dtype=float)
        self.refs = reference_signals(log, scenario)
        self.events = _events(log, scenario, outcome)

    def column(self, name: str) -> np.ndarray | None:
        """A column, or None when it is missing or all NaN."""
        if name not in self.log:
            return None
        col = np.asarray(self.log[name], dtype=float)
        return col if np.isfinite(col).any() else None

    def line(self, ax: Axes, y: np.ndarray | None, label: str, scale: float = 1.0,
             **kw) -> bool:
        """Plot y * scale against t (decimated); False (and nothing drawn) when y is None."""
        if y is None:
            return False
        tt, yy = envelope(self.t, y * scale)
        ax.plot(tt, yy, label=label, linewidth=kw.pop("linewidth", 1.0), **kw)
        return True

    def finish(self, ax: Axes, ylabel: str, title: str, drew: bool = True) -> None:
        """Labels, event lines, legend; a note when nothing was logged."""
        for t_ev, label, style in self.events:
            ax.axvline(t_ev, color="tab:purple", linestyle=style, linewidth=1.0, label=label)
        if not drew:
            ax.text(0.5, 0.5, "not logged (NaN)", transform=ax.transAxes, ha="center",
                    va="center", color="grey")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(True, linewidth=0.3)
        if self.t.size:
            ax.set_xlim(min(0.0, float(np.nanmin(self.t))),
                        max(self.scenario.duration, float(np.nanmax(self.t))))
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(fontsize=7, loc="best", ncol=2 if len(handles) > 3 else 1, framealpha=0.8)


def _events(log: FlightLog, scenario: Scenario, outcome: FlightOutcome | None
            ) -> list[tuple[float, str, str]]:
    """Vertical markers (t, label, linestyle): crash, flip, early end of the log."""
    t = np.asarray(log["t"], dtype=float)
    events: list[tuple[float, str, str]] = []
    if outcome is not None and outcome.crashed:
        t_crash = outcome.crash_time
        if t_crash is None or not math.isfinite(t_crash):
            t_crash = float(t[-1]) if t.size else None
        if t_crash is not None:
            reason = f": {outcome.crash_reason}" if outcome.crash_reason else ""
            events.append((float(t_crash), f"crash t={t_crash:.3f} s{reason}", "-"))
    flip_time = outcome.flip_time if outcome is not None and outcome.flipped else None
    if flip_time is None and "phi" in log and "theta" in log:
        rows = np.flatnonzero(np.cos(log["phi"]) * np.cos(log["theta"]) < 0.0)
        flip_time = float(t[rows[0]]) if rows.size else None
    if flip_time is not None and math.isfinite(flip_time):
        events.append((float(flip_time), f"flip t={flip_time:.3f} s", ":"))
    if not events and t.size >= 2:
        period = float(np.median(np.diff(t)))
        if t[-1] < scenario.duration - 1.5 * period:
            events.append((float(t[-1]), f"log ends t={t[-1]:.3f} s", "--"))
    return events


def _layout(fig: Figure, rows: int, wspace: float = 0.2) -> None:
    """Fixed margins in inches (tight_layout costs a full extra draw per figure)."""
    w, h = fig.get_size_inches()
    top, bottom, gap = 0.75, 0.55, 0.8  # inches: suptitle + title, x label, between rows
    avail = h - top - bottom
    fig.subplots_adjust(left=0.8 / w, right=1.0 - 0.8 / w, top=1.0 - top / h,
                        bottom=bottom / h, hspace=gap * rows / max(avail - (rows - 1) * gap, 0.5),
                        wspace=wspace)


def _new_figure(rows: int, cols: int, size: tuple[float, float]) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=size, dpi=DPI)
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    _layout(fig, rows)
    return fig, axes


def _save(fig: Figure, path: Path, suptitle: str) -> Path:
    fig.suptitle(suptitle, fontsize=11)
    fig.savefig(path, dpi=DPI, format="png")
    return path


def _fig07(p: _Plotter, path: Path) -> Path:
    fig, (ax,) = _new_figure(1, 1, (9, 4.5))
    drew = p.line(ax, p.column("dist_phi"), "dist_phi (in the body, Eq. 4)", color=ACTUAL)
    drew |= p.line(ax, p.column("dist_phi_cmd"), "dist_phi_cmd (in the roll command)",
                   color=DESIRED, linestyle="--")
    d = p.scenario.disturbance
    if d.placement != "off" and p.t.size:
        tt = np.linspace(min(0.0, p.t[0]), max(p.scenario.duration, p.t[-1]), 1000)
        yy = d.amplitude * np.exp(-((tt - d.peak_time) ** 2) / (2.0 * d.width**2))
        ax.plot(tt, yy, color="grey", linewidth=0.8, linestyle=":",
                label=f"scenario a={d.amplitude:g} N m, b={d.peak_time:g} s, c={d.width:g} s")
    p.finish(ax, "D_phi (N m)", f"roll disturbance D_phi, placement: {d.placement}", drew)
    return _save(fig, path, "Fig. 7 (paper): disturbance D_phi of the roll torque")


def _fig08(p: _Plotter, path: Path) -> Path:
    fig = Figure(figsize=(11, 9), dpi=DPI)
    FigureCanvasAgg(fig)
    _layout(fig, 2, wspace=0.25)
    x, y, alt = p.column("x"), p.column("y"), p.column("z")
    alt = -alt if alt is not None else None
    rx, ry, ralt = p.refs["x"], p.refs["y"], -p.refs["z"]

    def dec(a: np.ndarray | None) -> np.ndarray | None:
        # The same rows for every coordinate of a path (no per-column envelope here).
        if a is None or a.size <= MAX_PLOT_POINTS:
            return a
        return a[_stride(a.size)]

    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    ax3.plot(dec(rx), dec(ry), dec(ralt), color=DESIRED, label="desired", linewidth=1.0)
    if x is not None and y is not None and alt is not None:
        ax3.plot(dec(x), dec(y), dec(alt), color=ACTUAL, label="actual", linewidth=1.0)
    ax3.view_init(elev=math.degrees(math.atan(1.0 / math.sqrt(2.0))), azim=-135.0)
    ax3.set_xlabel("x north (m)")
    ax3.set_ylabel("y east (m)")
    ax3.set_zlabel("altitude -z (m)")
    ax3.set_title("(a) isometric view", fontsize=10)
    ax3.legend(fontsize=8)
    planes: list[tuple[int, str, tuple, tuple, str, str]] = [
        (2, "(b) side plane x-z", (rx, ralt), (x, alt), "x north (m)", "altitude -z (m)"),
        (3, "(c) front plane y-z", (ry, ralt), (y, alt), "y east (m)", "altitude -z (m)"),
        (4, "(d) top view x-y (north up)", (ry, rx), (y, x), "y east (m)", "x north (m)"),
    ]
    for i, title, (ha, va), (hb, vb), xl, yl in planes:
        ax = fig.add_subplot(2, 2, i)
        ax.plot(dec(ha), dec(va), color=DESIRED, label="desired", linewidth=1.0)
        if hb is not None and vb is not None:
            ax.plot(dec(hb), dec(vb), color=ACTUAL, label="actual", linewidth=1.0)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title, fontsize=10)
        ax.grid(True, linewidth=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path, "Fig. 8 (paper): trajectory tracking, desired (red) and actual "
                            "(black)")


def _stride(n: int) -> np.ndarray:
    """Evenly spaced row indices (first and last kept) for path plots of long logs."""
    return np.unique(np.linspace(0, n - 1, MAX_PLOT_POINTS).astype(int))


def _tracking(p: _Plotter, path: Path, panels: list[tuple[str, np.ndarray | None,
              np.ndarray | None, str]], scale: float, suptitle: str,
              size: tuple[float, float] = (9, 9)) -> Path:
    fig, axes = _new_figure(len(panels), 1, size)
    for ax, (title, actual, desired, ylabel) in zip(axes, panels, strict=True):
        drew = p.line(ax, desired, "desired", scale, color=DESIRED)
        drew |= p.line(ax, actual, "actual", scale, color=ACTUAL)
        p.finish(ax, ylabel, title, drew)
    return _save(fig, path, suptitle)


def _fig09(p: _Plotter, path: Path) -> Path:
    deg = math.degrees(1.0)
    panels = [
        ("(a) roll phi", p.column("phi"), p.column("phi_ref"), "phi (deg)"),
        ("(b) pitch theta", p.column("theta"), p.column("theta_ref"), "theta (deg)"),
        ("(c) yaw psi", p.column("psi"), p.refs["psi"], "psi (deg)"),
    ]
    return _tracking(p, path, panels, deg, "Fig. 9 (paper): Euler angles")


def _fig10(p: _Plotter, path: Path) -> Path:
    z = p.column("z")
    panels = [
        ("(a) X axis", p.column("x"), p.refs["x"], "x north (m)"),
        ("(b) Y axis", p.column("y"), p.refs["y"], "y east (m)"),
        ("(c) Z axis as the altitude", -z if z is not None else None, -p.refs["z"],
         "altitude -z (m)"),
    ]
    return _tracking(p, path, panels, 1.0, "Fig. 10 (paper): translational motion")


def _fig11(p: _Plotter, path: Path, w_min: float, w_max: float) -> Path:
    fig, axes = _new_figure(4, 1, (9, 11))
    for i, ax in enumerate(axes):
        a, b = 2 * i + 1, 2 * i + 2
        drew = p.line(ax, p.column(f"w{a}"), f"w{a}", RAD_S_TO_RPM, color=ACTUAL)
        drew |= p.line(ax, p.column(f"w{b}"), f"w{b}", RAD_S_TO_RPM, color=DESIRED,
                       linestyle="--")
        for lim, name in ((w_min, "min"), (w_max, "max")):
            ax.axhline(lim * RAD_S_TO_RPM, color="grey", linestyle="--", linewidth=0.8,
                       label=f"{name} {lim * RAD_S_TO_RPM:,.0f} RPM")
        p.finish(ax, "rotor speed (RPM)", f"({'abcd'[i]}) w{a} and w{b}", drew)
    return _save(fig, path, "Fig. 11 (paper): rotor speeds")


def _gains(p: _Plotter, path: Path, axes_names: list[tuple[str, str]], suptitle: str) -> Path:
    fig, axes = _new_figure(len(axes_names), 1, (9, 9))
    for ax, (axis, title) in zip(axes, axes_names, strict=True):
        drew = p.line(ax, p.column(f"kp_{axis}"), f"kp_{axis}", color=GAIN_COLOURS["kp"])
        drew |= p.line(ax, p.column(f"kv_{axis}"), f"kv_{axis}", color=GAIN_COLOURS["kv"])
        ki = p.column(f"ki_{axis}")
        if ki is not None:  # ki is two orders smaller than kp: its own scale on the right
            twin = ax.twinx()
            tt, yy = envelope(p.t, ki)
            twin.plot(tt, yy, color=GAIN_COLOURS["ki"], linewidth=1.0, label=f"ki_{axis}")
            twin.set_ylabel(f"ki_{axis} ({GAIN_UNITS[axis]}/s)", color=GAIN_COLOURS["ki"])
            # Show ki in the main legend with a proxy line.
            ax.plot([], [], color=GAIN_COLOURS["ki"], label=f"ki_{axis} (right axis)")
            drew = True
        unit = GAIN_UNITS[axis]
        p.finish(ax, f"kp ({unit}), kv ({unit} s)", title, drew)
    return _save(fig, path, suptitle)


def _fig12(p: _Plotter, path: Path) -> Path:
    names = [("phi", "(a) roll gains kp, kv, ki (tau_phi)"),
             ("theta", "(b) pitch gains kp, kv, ki (tau_theta)"),
             ("psi", "(c) yaw gains kp, kv, ki (tau_psi)")]
    return _gains(p, path, names, "Fig. 12 (paper): PIV gains of the attitude controller")


def _fig13(p: _Plotter, path: Path) -> Path:
    names = [("x", "(a) x gains kp, kv, ki"), ("y", "(b) y gains kp, kv, ki"),
             ("z", "(c) z gains kp, kv, ki")]
    return _gains(p, path, names, "Fig. 13 (paper): PIV gains of the translation controller")


def _fig14(p: _Plotter, path: Path) -> Path:
    fig, (ax,) = _new_figure(1, 1, (9, 4.5))
    drew = p.line(ax, p.column("thrust"), "total thrust f_T (commanded)", color=ACTUAL)
    p.finish(ax, "thrust (N)", "total thrust of the eight rotors", drew)
    return _save(fig, path, "Fig. 14 (paper): total thrust")


def _fig15(p: _Plotter, path: Path) -> Path:
    fig, axes = _new_figure(3, 1, (9, 9))
    for ax, name, title in zip(axes, ("tau_phi", "tau_theta", "tau_psi"),
                               ("(a) roll moment", "(b) pitch moment", "(c) yaw moment"),
                               strict=True):
        drew = p.line(ax, p.column(name), f"{name} (commanded)", color=ACTUAL)
        p.finish(ax, f"{name} (N m)", title, drew)
    return _save(fig, path, "Fig. 15 (paper): moments")


FIGURE_FILES = (
    "fig07_disturbance.png", "fig08_trajectory.png", "fig09_euler.png", "fig10_position.png",
    "fig11_rotor_speeds.png", "fig12_attitude_gains.png", "fig13_translation_gains.png",
    "fig14_thrust.png", "fig15_moments.png",
)


def write_figures(
    log: FlightLog,
    scenario: Scenario,
    out_dir: Path,
    *,
    rotor_speed_min: float,
    rotor_speed_max: float,
    outcome: FlightOutcome | None = None,
) -> list[Path]:
    """Write the paper's Figures 7-15 for this flight into `out_dir`; the paths, in order.

    rotor_speed_min/max: rotor speed limits in rad/s (drawn in RPM in Fig. 11). `outcome`:
    when it reports a crash or flip, its time is marked; a flip is also detected from the
    log, and a log that ends before the scenario's duration gets a "log ends" marker.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    p = _Plotter(log, scenario, outcome)
    writers: list[Callable[[Path], Path]] = [
        lambda f: _fig07(p, f), lambda f: _fig08(p, f), lambda f: _fig09(p, f),
        lambda f: _fig10(p, f),
        lambda f: _fig11(p, f, rotor_speed_min, rotor_speed_max),
        lambda f: _fig12(p, f), lambda f: _fig13(p, f), lambda f: _fig14(p, f),
        lambda f: _fig15(p, f),
    ]
    return [w(out_dir / name) for w, name in zip(writers, FIGURE_FILES, strict=True)]
