"""A campaign's plots: for each varying input, the share of flights of each outcome per bin
(`crash_rate_vs_<input>.png`: numeric inputs in up to 10 quantile bins, categorical inputs
and choices one bar per value; failure_rotor as rotors 1..8 with "none" apart), 0-100 %,
the number of flights above each bar; and `outcomes.png`, the outcome of each flight over
two varying numeric inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from octo_sitl.campaign.runner import OUTCOMES

COLORS = {"ok": "tab:green", "degraded": "tab:orange", "flip": "tab:purple",
          "crash": "tab:red"}


def _floats(rows: list[dict[str, str]], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows])


def _category_order(key: str, values: list[str]) -> list[str]:
    def sort_key(v: str):
        try:
            return (0, float(v), v)
        except ValueError:
            return (1, 0.0, v)
    order = sorted(set(values), key=sort_key)
    if key == "failure_rotor" and "0" in order:
        order.remove("0")
        order = ["0", *order]
    return order


def _label(key: str, v: str) -> str:
    if key == "failure_rotor":
        return "none" if v == "0" else f"rotor {v}"
    return v


def _bars(ax, x, width, groups: list[np.ndarray], labels: list[str] | None) -> None:
    """Stacked outcome shares (%) at positions x, n above each bar."""
    bottom = np.zeros(len(groups))
    for name in OUTCOMES[:-1]:
        share = np.array([100.0 * np.mean(g == name) if len(g) else 0.0 for g in groups])
        ax.bar(x, share, width, bottom=bottom, color=COLORS[name], label=name,
               edgecolor="white", linewidth=0.5)
        bottom += share
    for xi, g in zip(x, groups, strict=True):
        ax.text(xi, 101, f"n={len(g)}", ha="center", va="bottom", fontsize=7)
    ax.set_ylim(0, 110)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("% of flights in the bin")
    if labels is not None:
        ax.set_xticks(x, labels, rotation=30 if len(labels) > 6 else 0)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def write_plots(out: Path, rows: list[dict[str, str]],
                varying: dict[str, bool]) -> list[Path]:
    """The plots of `rows` (error rows left out) for `varying` (input -> categorical?).
    Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r["outcome"] != "error"]
    if not rows:
        return []
    outcomes = np.array([r["outcome"] for r in rows])
    paths = []
    numeric = []
    for k, categorical in varying.items():
        fig, ax = plt.subplots(figsize=(6.5, 4))
        if categorical:
            values = [r[k] for r in rows]
            order = _category_order(k, values)
            arr = np.array(values)
            groups = [outcomes[arr == v] for v in order]
            _bars(ax, np.arange(len(order)), 0.7, groups, [_label(k, v) for v in order])
        else:
            try:
                v = _floats(rows, k)
            except ValueError:
                plt.close(fig)
                continue
            edges = np.unique(np.quantile(v, np.linspace(0, 1, min(10, len(v)) + 1)))
            if len(edges) < 2:
                plt.close(fig)
                continue
            numeric.append(k)
            idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, len(edges) - 2)
            groups = [outcomes[idx == i] for i in range(len(edges) - 1)]
            _bars(ax, 0.5 * (edges[:-1] + edges[1:]), 0.92 * np.diff(edges), groups, None)
        ax.set_xlabel(k)
        ax.set_title(f"outcomes against {k} ({len(rows)} flights)")
        p = out / f"crash_rate_vs_{k}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    if len(numeric) >= 2:
        a, b = numeric[0], numeric[1]
        if "disturbance_amplitude_N_m" in numeric and "failure_time_s" in numeric:
            a, b = "disturbance_amplitude_N_m", "failure_time_s"
        fig, ax = plt.subplots(figsize=(6, 5))
        for name in OUTCOMES[:-1]:
            sel = outcomes == name
            if np.any(sel):
                ax.scatter(_floats(rows, a)[sel], _floats(rows, b)[sel], s=12,
                           c=COLORS[name], label=f"{name} ({sel.sum()})")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.legend()
        ax.set_title(f"outcome of each flight ({len(rows)} flights)")
        p = out / "outcomes.png"
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths
