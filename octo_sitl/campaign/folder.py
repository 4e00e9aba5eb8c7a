"""A campaign folder's ownership: one campaign at a time (an fcntl lock on
DIR/.campaign.lock, held while the campaign runs; a second one is refused), and
campaign.json, which ties the folder to one SPEC by its fingerprint (the SPEC and the
content of the files it names). campaign.json is written, atomically, only once the engine
is up: a start that fails leaves nothing that refuses the corrected SPEC."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from pathlib import Path
from typing import Any

from octo_sitl.campaign.spec import CampaignSpec
from octo_sitl.errors import ConfigError

CAMPAIGN = "campaign.json"
LOCK = ".campaign.lock"


def write_atomic(path: Path, text: str) -> None:
    """Replace `path` by `text` in one step (a reader never sees half of it)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class CampaignFolder:
    """`out`, locked for this process until `release`."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.created = not out.exists()
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"{out}: cannot create the campaign folder: {e.strerror}") from None
        if not out.is_dir():
            raise ConfigError(f"{out}: not a folder")
        self._lock = open(out / LOCK, "a+")  # noqa: SIM115 - held until release()
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.seek(0)
            pid = self._lock.read().strip() or "?"
            self._lock.close()
            raise ConfigError(f"{out}: another campaign (pid {pid}) is running into this "
                              "folder; wait for it to end or use another --out") from None
        self._lock.seek(0)
        self._lock.truncate()
        self._lock.write(f"{os.getpid()}\n")
        self._lock.flush()

    def meta(self) -> dict[str, Any] | None:
        path = self.out / CAMPAIGN
        if not path.exists():
            return None
        try:
            meta = json.loads(path.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"{path}: unreadable; use a new --out") from None
        if not isinstance(meta, dict):
            raise ConfigError(f"{path}: unreadable; use a new --out")
        return meta

    def check(self, spec: CampaignSpec) -> None:
        """ConfigError when the folder holds a campaign of another SPEC or scenario file."""
        meta = self.meta()
        if meta is None:
            return
        same = (meta.get("fingerprint") == spec.fingerprint() if "fingerprint" in meta
                else meta.get("spec") == spec.document and spec.scenario_text is None)
        if not same:
            what = ("another SPEC" if meta.get("spec") != spec.document
                    else "the same SPEC but another scenario file content")
            raise ConfigError(f"{self.out} holds a campaign with {what}; use a new --out")

    def claim(self, spec: CampaignSpec, flights: int) -> None:
        """Write campaign.json for `spec` (the largest flight count asked so far)."""
        old = self.meta() or {}
        flights = max(flights, int(old.get("flights", 0) or 0))
        write_atomic(self.out / CAMPAIGN, json.dumps(
            {"spec": spec.document, "fingerprint": spec.fingerprint(),
             "scenario_file": spec.scenario_file, "flights": flights}, indent=2) + "\n")

    def release(self, started: bool) -> None:
        """Unlock; after a start that failed in a folder this run created, remove it."""
        if self._lock.closed:
            return
        if not started and self.created:
            with contextlib.suppress(OSError):
                (self.out / LOCK).unlink()
                self.out.rmdir()
        self._lock.close()
