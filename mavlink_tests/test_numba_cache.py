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


def test_stale_source_versions_are_pruned_beyond_the_recent_ones(tmp_path):
    """Each edit leaves a numba-<hash> (10-30 MB) and a memo-<hash>: the KEEP most recently
    used of each kind stay, older ones go once unused for a day; other files are kept."""
    now = 1_000_000.0
    ages_h = [0.5, 2, 30, 40, 50, 60]  # hours since last use, newest first
    for kind in ("numba", "memo"):
        for i, age in enumerate(ages_h):
            d = tmp_path / f"{kind}-{i:016x}"
            d.mkdir()
            (d / "x.nbi").write_bytes(b"k")
            os.utime(d, (now - age * 3600, now - age * 3600))
    (tmp_path / "venv-mavsdk-grpc-py311-1").mkdir()
    os.utime(tmp_path / "venv-mavsdk-grpc-py311-1", (0, 0))
    removed = _numba_cache.prune(tmp_path, keep=3, stale_s=86_400.0, now=now)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert sorted(p.name for p in removed) == sorted(
        f"{k}-{i:016x}" for k in ("numba", "memo") for i in (3, 4, 5))
    assert left == sorted([f"{k}-{i:016x}" for k in ("numba", "memo") for i in (0, 1, 2)]
                          + ["venv-mavsdk-grpc-py311-1"])
    # Recently used versions are kept even beyond `keep` (another checkout may be running).
    assert _numba_cache.prune(tmp_path, keep=1, stale_s=86_400.0, now=now) == [
        tmp_path / "numba-0000000000000002", tmp_path / "memo-0000000000000002"]


def test_a_new_source_version_prunes_on_its_first_start(tmp_path):
    """A process of a version not seen before removes stale versions; the package's own
    directory is created by numba as usual (the cache still works)."""
    stale = tmp_path / "octo-sitl" / "numba-deadbeefdeadbeef"
    for i in range(_numba_cache.KEEP_VERSIONS + 1):
        d = tmp_path / "octo-sitl" / f"numba-{i:016x}"
        d.mkdir(parents=True)
        os.utime(d, (0, 0))
    stale.mkdir()
    os.utime(stale, (0, 0))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    subprocess.run([sys.executable, "-c", "import octo_sitl"], env=env, check=True)
    left = [p for p in (tmp_path / "octo-sitl").iterdir() if p.name.startswith("numba-")]
    assert len(left) == _numba_cache.KEEP_VERSIONS
