"""Measured vs published numbers of the paper's Sec. 5.3.

The published values and the reasons ours may differ live in
`octo_sitl/data/paper_results.yaml` (no paper number is written in Python). Each YAML entry
names the metrics-dict path of the measured value and, optionally, of the value Table 6
predicts for our model (`expected`), so that the table reports both (SPEC §6 erratum).
"""

from __future__ import annotations

import math
import textwrap
from importlib import resources
from typing import Any

from octo_sitl import yaml_io
from octo_sitl.errors import ConfigError

RESULTS_FILE = "paper_results.yaml"
_REQUIRED = ("key", "quantity", "paper", "unit", "measured", "note")


def load_paper_results() -> list[dict[str, Any]]:
    """The entries of `paper_results.yaml`, validated (ConfigError names the entry and key)."""
    text = resources.files("octo_sitl.data").joinpath(RESULTS_FILE).read_text()
    doc = yaml_io.safe_load(text)
    entries = doc.get("quantities") if isinstance(doc, dict) else None
    if not isinstance(entries, list):
        raise ConfigError(f"{RESULTS_FILE}: expected a list under quantities")
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise ConfigError(f"{RESULTS_FILE}: quantities[{i}] must be a mapping")
        for k in _REQUIRED:
            if k not in e:
                raise ConfigError(f"{RESULTS_FILE}: quantities[{i}] misses key {k}")
        if isinstance(e["paper"], bool) or not isinstance(e["paper"], int | float):
            raise ConfigError(f"{RESULTS_FILE}: quantities[{i}].paper must be a number")
    return entries


def _lookup(metrics: dict, path: str | None) -> float | None:
    """The number at dotted `path` in `metrics`, or None if absent or not a finite number."""
    if not path:
        return None
    node: Any = metrics
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    if isinstance(node, bool) or not isinstance(node, int | float):
        return None
    v = float(node)
    return v if math.isfinite(v) else None


def paper_comparison(metrics: dict) -> list[dict]:
    """Rows {key, quantity, paper, measured, expected, unit, note, decimals} from `metrics`.

    `measured` and `expected` are None when the flight could not provide them (a crash
    before the hover window, say). `expected` is Table 6's prediction for our model, if any.
    """
    rows = []
    for e in load_paper_results():
        rows.append({
            "key": e["key"],
            "quantity": e["quantity"],
            "paper": float(e["paper"]),
            "measured": _lookup(metrics, e["measured"]),
            "expected": _lookup(metrics, e.get("expected")),
            "unit": e["unit"],
            "note": " ".join(str(e["note"]).split()),
            "decimals": int(e.get("decimals", 2)),
        })
    return rows


def _fmt(v: float | None, decimals: int) -> str:
    return "n/a" if v is None else f"{v:,.{decimals}f}"


def format_comparison(rows: list[dict], width: int = 100) -> str:
    """A fixed-width text table of `rows` with numbered notes below it (lines <= `width`)."""
    header = ("quantity", "paper", "measured", "Table 6 model", "unit", "note")
    cells = [
        (r["quantity"], _fmt(r["paper"], r.get("decimals", 2)),
         _fmt(r["measured"], r.get("decimals", 2)),
         _fmt(r.get("expected"), r.get("decimals", 2)) if r.get("expected") is not None else "",
         r["unit"], f"[{i}]")
        for i, r in enumerate(rows, start=1)
    ]
    widths = [max(len(h), *(len(c[j]) for c in cells)) for j, h in enumerate(header)]

    def line(values: tuple[str, ...]) -> str:
        parts = [values[0].ljust(widths[0])]
        parts += [v.rjust(w) for v, w in zip(values[1:4], widths[1:4], strict=True)]
        parts += [values[4].ljust(widths[4]), values[5].ljust(widths[5])]
        return "  ".join(parts).rstrip()

    out = [line(header), "  ".join("-" * w for w in widths)]
    out += [line(c) for c in cells]
    out.append("")
    for i, r in enumerate(rows, start=1):
        out.append(textwrap.fill(r["note"], width=width, initial_indent=f"[{i}] ",
                                 subsequent_indent=" " * (len(str(i)) + 3)))
    return "\n".join(out)
