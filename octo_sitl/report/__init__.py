"""The flight report: metrics (`metrics`), the paper's Figures 7-15 (`figures`) and the
measured-vs-paper table (`table`).

Import `octo_sitl.report.figures` explicitly when drawing: it loads matplotlib, which the
metrics and the table do not need.
"""

from octo_sitl.report.metrics import FlightOutcome, compute_metrics, json_safe, write_metrics
from octo_sitl.report.table import format_comparison, paper_comparison

__all__ = [
    "FlightOutcome",
    "compute_metrics",
    "format_comparison",
    "json_safe",
    "paper_comparison",
    "write_metrics",
]
