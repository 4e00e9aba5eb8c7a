"""octo-sitl: software-in-the-loop simulation of the paper's octorotor mini-UAV and its
fuzzy gain-scheduled PIV flight controller, with a bridge to PX4 SITL."""

__version__ = "0.1.0"

from pathlib import Path as _Path

from octo_sitl import _numba_cache

_numba_cache.configure(_Path(__file__).resolve().parent)  # before any module imports numba
