"""Load numba's CPU target once in this process: the first compiled kernel a process loads
costs about 0.6 s of set-up (numba's typing and lowering registries, and scipy.linalg for
its BLAS check), whatever the kernel. `octo-sitl stack` pays it once, before it forks its
children (octo_sitl/cli/children.py), instead of once in each of them."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def _one(x: float) -> float:
    return x + 1.0


def prime() -> None:
    """Load (or, the first time for this source version, compile) a trivial kernel."""
    _one(0.0)
