"""The tuned gain set written into a copy of the airframe YAML in DIR (the input is never
touched), with its provenance as YAML comments and in the set's description; a Pareto plot
for a multi-objective study."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.gain_sets import SECTION, load_gain_sets
from octo_sitl.tune.config import TuneConfig
from octo_sitl.tune.study import Base, gain_set_doc, multipliers
from octo_sitl.vehicle.airframe import DEFAULT_AIRFRAME

AIRFRAME_OUT = "airframe.yaml"


def provenance(cfg: TuneConfig, base: Base, study_name: str, storage: str, trial,
               base_values) -> str:
    vals = ", ".join(f"{m} {v:.4g}" for m, v in zip(cfg.metrics, trial.values, strict=True))
    was = ", ".join(f"{m} {v:.4g}" for m, v in zip(cfg.metrics, base_values, strict=True))
    how = cfg.aggregate if cfg.aggregate == "worst" else f"cvar alpha {cfg.alpha:g}"
    return (f"Tuned by octo-sitl tune: study {study_name} ({storage}), trial {trial.number}, "
            f"around {cfg.base_gain_set} at {base.control_rate:g} Hz, motor lag "
            f"{base.motor_lag * 1e3:g} ms, {cfg.extra_delay_steps} extra delay steps; objective "
            f"({how} over {cfg.per_trial} flights): {vals} (base set: {was}).")


def write_airframe(cfg: TuneConfig, base: Base, out: Path, trial, text: str) -> Path:
    """DIR/airframe.yaml: the input airframe's text with gain set `cfg.name` added (replaced
    when a previous run wrote it); checked by loading it back."""
    src = Path(cfg.airframe) if cfg.airframe else DEFAULT_AIRFRAME
    source = src.read_text(encoding="utf-8")
    doc = gain_set_doc(base, multipliers(cfg, base, trial.params), text)
    body = _set_text(cfg.name, doc)
    comment = "".join(f"  # {line}\n" for line in _wrap(text))
    block = comment + "".join(f"  {line}\n" for line in body.splitlines())
    own = yaml.safe_load(source) or {}
    if cfg.name in (own.get(SECTION) or {}):
        dump = dict(own)
        dump[SECTION] = {**own[SECTION], cfg.name: doc}
        new = f"# {src.name} with gain set {cfg.name} tuned (octo-sitl tune)\n" + \
            yaml.safe_dump(dump, sort_keys=False, width=90)
    elif own.get(SECTION) and _last_section(source) == SECTION:
        new = source.rstrip("\n") + "\n" + block
    else:
        dump = dict(own)
        dump[SECTION] = {**(own.get(SECTION) or {}), cfg.name: doc}
        new = yaml.safe_dump(dump, sort_keys=False, width=90)
    path = out / AIRFRAME_OUT
    tmp = path.with_suffix(".tmp")
    tmp.write_text(new, encoding="utf-8")
    os.replace(tmp, path)
    if cfg.name not in load_gain_sets(load_airframe(path)):
        raise RuntimeError(f"{path}: gain set {cfg.name} did not load back")
    return path


def _set_text(name: str, doc: dict) -> str:
    """A gain_sets entry in the airframe file's own style (one flow line per system)."""
    head = {k: v for k, v in doc.items() if k not in ("scale", "terms")}
    lines = yaml.safe_dump({name: head}, sort_keys=False, width=90).splitlines()
    lines.append("  scale:")
    for system, factors in doc["scale"].items():
        row = ", ".join(f"{k}: {v:g}" for k, v in factors.items())
        lines.append(f"    {system + ':':6} {{{row}}}")
    if "terms" in doc:
        lines.append("  terms:")
        for system, outs in doc["terms"].items():
            lines.append(f"    {system}:")
            for output, terms in outs.items():
                row = ", ".join(f"{t}: [{', '.join(f'{v:g}' for v in p)}]"
                                for t, p in terms.items())
                lines.append(f"      {output}: {{{row}}}")
    return "\n".join(lines)


def _last_section(text: str) -> str | None:
    keys = re.findall(r"^([A-Za-z_][\w-]*):", text, re.M)
    return keys[-1] if keys else None


def _wrap(text: str, width: int = 94) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return [*lines, line] if line else lines


def plot_pareto(study, cfg: TuneConfig, path: Path) -> Path | None:
    """Every complete trial's first two objectives, the Pareto front marked."""
    if len(cfg.metrics) < 2:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = [t for t in study.trials if t.values is not None]
    front = {t.number for t in study.best_trials}
    fig, ax = plt.subplots(figsize=(6, 4.5))
    xs = [[t.values[0] for t in trials if t.number not in front],
          [t.values[1] for t in trials if t.number not in front]]
    ax.scatter(*xs, s=14, c="0.6", label="trials")
    pf = sorted((t for t in trials if t.number in front), key=lambda t: t.values[0])
    ax.plot([t.values[0] for t in pf], [t.values[1] for t in pf], "o-", c="C3",
            label="Pareto front")
    if trials and trials[0].number == 0:
        ax.scatter([trials[0].values[0]], [trials[0].values[1]], marker="*", s=120, c="C0",
                   label=f"base set ({cfg.base_gain_set})", zorder=3)
    ax.set_xlabel(cfg.metrics[0])
    ax.set_ylabel(cfg.metrics[1])
    ax.set_title(f"study {study.study_name}: {len(trials)} trials")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary(study, cfg: TuneConfig, trial, base_values: list[float]) -> dict[str, Any]:
    return {"study": study.study_name, "trial": trial.number, "metrics": list(cfg.metrics),
            "values": list(trial.values), "base_values": list(base_values),
            "params": dict(trial.params), "aggregate": cfg.aggregate, "alpha": cfg.alpha,
            "flights_per_trial": cfg.per_trial, "name": cfg.name}
