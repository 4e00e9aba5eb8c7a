"""The run folder of a command that flies: its path and creation (no heavy imports, so that
`stack` can create it before it starts its processes)."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from octo_sitl.errors import ConfigError


def absolute(path: str | Path) -> Path:
    """`path` with ~ expanded, made absolute against the current directory (symlinks and
    `..` kept as given)."""
    return Path(path).expanduser().absolute()


def make_run_dir(out: str | None, prefix: str = "") -> Path:
    """The run folder, absolute: `out` (relative to the current directory), or
    ./runs/[<prefix>-]<timestamp> (suffixed when it exists); ConfigError when it cannot be
    created. Absolute, so that a child process started in another directory (PX4 in its
    rootfs) finds it too."""
    if out:
        path = absolute(out)
    else:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        name = f"{prefix}-{stamp}" if prefix else stamp
        root = absolute("runs")
        path = root / name
        n = 1
        while path.exists():
            path = root / f"{name}-{n}"
            n += 1
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{path}: cannot create the run folder: {e.strerror}") from None
    return path
