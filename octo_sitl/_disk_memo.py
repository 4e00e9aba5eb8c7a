"""An on-disk memo for pure start-up computations that take long (the PX4 gain design, 0.3 s
in every autopilot start-up): JSON files in `<user cache>/octo-sitl/memo-<hash of every .py
file of the package>/`, so that any source change starts afresh (as the compiled kernels do,
octo_sitl/_numba_cache.py). A cache that cannot be read or written is no cache: the value is
computed as without one. Values must survive JSON (floats do, exactly)."""

from __future__ import annotations

import functools
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from octo_sitl._numba_cache import package_digest, user_cache_dir


@functools.cache
def default_dir() -> Path | None:
    """This source version's memo directory (None when the home has none)."""
    try:
        return user_cache_dir() / f"memo-{package_digest()}"
    except (OSError, RuntimeError):
        return None


def load(directory: Path | None, name: str, key: str) -> Any | None:
    """The value stored under `key` in memo `name`, or None."""
    if directory is None:
        return None
    try:
        return json.loads((directory / f"{name}.json").read_text()).get(key)
    except (OSError, ValueError, AttributeError):
        return None


def store(directory: Path | None, name: str, key: str, value: Any) -> None:
    """Add `key: value` to memo `name` (atomically replaced: concurrent processes never see a
    half-written file; the last writer wins)."""
    if directory is None:
        return
    path = directory / f"{name}.json"
    try:
        directory.mkdir(parents=True, exist_ok=True)
        try:
            table = json.loads(path.read_text())
            if not isinstance(table, dict):
                table = {}
        except (OSError, ValueError):
            table = {}
        table[key] = value
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{name}-", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(table, f)
        os.replace(tmp, path)
    except OSError:
        pass
