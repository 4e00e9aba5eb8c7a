"""Where numba caches the compiled kernels: one directory per version of the package's source.

numba's `cache=True` checks only the source file of the function it loads: a kernel whose
callee in another module changed (an edited or `git pull`-ed editable install) would load the
stale machine code. So the cache lives in `<user cache>/octo-sitl/numba-<hash of every .py
file of the package>`: any source change gives a fresh cache, compiled once. A
NUMBA_CACHE_DIR set by the user is respected.

Every source version leaves its directories (`numba-<hash>`, 10-30 MB, and `memo-<hash>`), so a
developer who edits or pulls often would fill the disk: each start marks its own directories as
used (their modification time), and the first start of a new version removes the directories
of versions unused for a day beyond the KEEP_VERSIONS most recently used of each kind.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import time
from pathlib import Path

KEEP_VERSIONS = 8  # most recently used source versions kept per kind (numba-, memo-)
STALE_S = 86_400.0  # a version unused this long (s) may be removed beyond KEEP_VERSIONS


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


def prune(base: Path, keep: int = KEEP_VERSIONS, stale_s: float = STALE_S,
          now: float | None = None) -> list[Path]:
    """Remove the `numba-*` and `memo-*` directories under `base` beyond the `keep` most
    recently used of each kind that have not been used for `stale_s` seconds; the removed
    paths. Errors (a directory another process removes first, no permission) are skipped."""
    now = time.time() if now is None else now
    removed = []
    for kind in ("numba-", "memo-"):
        try:
            dirs = [(p.stat().st_mtime, p) for p in base.iterdir()
                    if p.name.startswith(kind) and p.is_dir()]
        except OSError:
            continue
        dirs.sort(reverse=True)
        for mtime, path in dirs[keep:]:
            if now - mtime > stale_s:
                shutil.rmtree(path, ignore_errors=True)
                if not path.exists():
                    removed.append(path)
    return removed


def _mark_used(path: Path) -> bool:
    """Touch `path` (a cache directory of this version); False when it did not exist."""
    try:
        os.utime(path)
        return True
    except OSError:
        return False


def configure(package_dir: Path) -> None:
    """Set NUMBA_CACHE_DIR (unless set) before numba is imported; mark this version's cache
    directories as used, and on a version's first start prune the stale ones."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    try:
        base = user_cache_dir()
        digest = _digest_once(str(package_dir))
    except (OSError, RuntimeError):  # an unreadable source file, no home: numba's default
        return
    numba_dir = base / f"numba-{digest}"
    os.environ["NUMBA_CACHE_DIR"] = str(numba_dir)
    _mark_used(base / f"memo-{digest}")
    if not _mark_used(numba_dir):
        prune(base)
