"""The compiled-kernel cache follows the package's source (octo_sitl/_numba_cache.py).

numba's cache=True only checks a kernel's own file, so an edit of a kernel it calls in another
module would load stale machine code; the cache directory is keyed by a hash of every source
file instead.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import octo_sitl
from octo_sitl import _numba_cache


def test_digest_changes_with_any_source_file(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    d0 = _numba_cache.source_digest(pkg)
    assert _numba_cache.source_digest(pkg) == d0  # stable
    (pkg / "sub" / "b.py").write_text("y = 3\n")  # a callee elsewhere changes
    d1 = _numba_cache.source_digest(pkg)
    (pkg / "sub" / "b.py").rename(pkg / "sub" / "c.py")  # same content, another module
    d2 = _numba_cache.source_digest(pkg)
    assert len({d0, d1, d2}) == 3


def test_the_package_sets_the_cache_directory_and_respects_the_users():
    here = Path(octo_sitl.__file__).resolve().parent
    code = "import os, octo_sitl, numba; print(os.environ['NUMBA_CACHE_DIR'])"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert Path(out).name == f"numba-{_numba_cache.source_digest(here)}"
    env["NUMBA_CACHE_DIR"] = "/tmp/mine"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == "/tmp/mine"
