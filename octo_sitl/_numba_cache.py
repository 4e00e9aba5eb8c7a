"""Where numba caches the compiled kernels: one directory per version of the package's source.

numba's `cache=True` checks only the source file of the function it loads: a kernel whose
callee in another module changed (an edited or `git pull`-ed editable install) would load the
stale machine code. So the cache lives in `<user cache>/octo-sitl/numba-<hash of every .py
file of the package>`: any source change gives a fresh cache, compiled once. A
NUMBA_CACHE_DIR set by the user is respected.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path


def source_digest(package_dir: Path) -> str:
    """A short hash of the relative paths and contents of every .py file under
    `package_dir`."""
    h = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        h.update(path.relative_to(package_dir).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=4)
def _digest_once(package_dir: str) -> str:
    return source_digest(Path(package_dir))


def package_digest() -> str:
    """`source_digest` of this package, computed once per process (the numba cache and the
    disk memo, octo_sitl/_disk_memo.py, share it)."""
    return _digest_once(str(Path(__file__).resolve().parent))


def user_cache_dir() -> Path:
    """octo-sitl's directory in the user's cache ($XDG_CACHE_HOME or ~/.cache): the compiled
    kernels and the disk memo (octo_sitl/_disk_memo.py) live under it, one directory per
    source version each. RuntimeError when there is no home directory."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "octo-sitl"


def configure(package_dir: Path) -> None:
    """Set NUMBA_CACHE_DIR (unless set) before numba is imported."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    base = user_cache_dir()
    try:
        os.environ["NUMBA_CACHE_DIR"] = str(base / f"numba-{_digest_once(str(package_dir))}")
    except OSError:  # an unreadable source file: leave numba's own default
        pass
