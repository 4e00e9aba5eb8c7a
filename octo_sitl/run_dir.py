"""The run folder of a command that flies: its path and creation (no heavy imports, so that
`stack` can create it before it starts its processes)."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from octo_sitl.errors import ConfigError


def make_run_dir(out: str | None, prefix: str = "") -> Path:
    """The run folder: `out`, or runs/[<prefix>-]<timestamp> (suffixed when it exists);
    ConfigError when it cannot be created."""
    if out:
        path = Path(out)
    else:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        name = f"{prefix}-{stamp}" if prefix else stamp
        path = Path("runs") / name
        n = 1
        while path.exists():
            path = Path("runs") / f"{name}-{n}"
            n += 1
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{path}: cannot create the run folder: {e.strerror}") from None
    return path
