"""The output folder: one atomic JSON record per run, and the suite it belongs to.

Records are written atomically, so stopping anywhere keeps each finished record whole.
Each carries the digest of its fields, and its key is the digest of its content, so a
truncated, garbled, edited or foreign record (another run's under this key) is reported,
by file, and redone; a folder holding another
suite's results is never overwritten; an exclusive lock keeps a second process out.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from sync_env.baselines.benchmark.suite import Suite, SuiteError, content_key, record_digest
from sync_env.baselines.output import FolderLock, FolderLockError, stamped_sibling, write_json

RECORD_KEYS = ("key", "content", "condition", "controller", "seed", "metrics", "synchronised", "diverged_at")
"""Keys every run record has (written by :func:`execute`)."""


class RecordError(ValueError):
    """A stored run record is truncated, garbled or not the run's."""


class ResultStore:
    """The output folder: one atomic JSON record per run, and the suite it belongs to.

    Args:
        out: the folder.
        suite: the suite being run.
        fresh: if the folder holds another suite's results, move it aside to
            ``OUT.old-YYYYmmdd-HHMMSS`` instead of stopping.
    """

    def __init__(self, out: Path, suite: Suite, fresh: bool = False) -> None:
        self.out = Path(out).resolve()  # a symlink's target: what --fresh moves aside is the folder
        try:  # on the resolved folder: through a symlink too, and --fresh waits its turn
            self._lock: FolderLock | None = FolderLock(self.out, "sync-env benchmark")
        except FolderLockError as exc:
            raise SuiteError(str(exc)) from None
        try:
            self._open(suite, fresh)
        except BaseException:
            self.close()
            raise

    def _open(self, suite: Suite, fresh: bool) -> None:
        manifest = self.out / "suite.json"
        if self.out.exists() and not manifest.exists() and any(self.out.iterdir()):
            raise SuiteError(
                f"{self.out} exists and is not a benchmark folder (no suite.json); nothing was "
                "written: choose another --out"
            )
        if manifest.exists():
            stored = self._read_manifest(manifest, fresh)
            if stored.get("digest") != suite.digest:
                self._move_aside(stored, fresh)
        (self.out / "runs").mkdir(parents=True, exist_ok=True)
        if not manifest.exists():
            write_record(manifest, {"name": suite.name, "digest": suite.digest, "suite": suite.normalised()})

    def _read_manifest(self, manifest: Path, fresh: bool) -> dict[str, Any]:
        """The stored suite.json; {} if it is unreadable and ``fresh`` (it is moved aside)."""
        try:
            stored = json.loads(manifest.read_text(encoding="utf-8"))
            if not isinstance(stored, dict) or "digest" not in stored:
                raise ValueError("no suite digest in it")
        except (OSError, ValueError) as exc:
            if not fresh:
                raise SuiteError(
                    f"{manifest} is unreadable ({type(exc).__name__}: {exc}), so {self.out} cannot be "
                    "resumed; nothing was written: use --fresh to move the folder aside, or another --out"
                ) from None
            return {}
        return stored

    def _move_aside(self, stored: dict[str, Any], fresh: bool) -> None:
        """Another suite's results: stop, or with ``fresh`` move them to OUT.old-STAMP."""
        if not fresh:
            raise SuiteError(
                f"{self.out} holds the results of another suite ({stored.get('name')!r}, digest "
                f"{str(stored.get('digest'))[:12]}); nothing was overwritten. Use a new --out "
                f"folder, or --fresh to move the old one aside"
            )
        aside = stamped_sibling(self.out, ".old")
        os.replace(self.out, aside)
        print(f"moved the previous results to {aside}", file=sys.stderr)

    def close(self) -> None:
        """Release the folder's lock (also released when the process ends)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def path(self, key: str) -> Path:
        return self.out / "runs" / f"{key}.json"

    def has(self, key: str) -> bool:
        """A complete record of run ``key`` is stored. A truncated, empty, garbled or
        foreign file is reported and counts as missing, so the run is redone (its new
        record replaces the file atomically)."""
        path = self.path(key)
        if not path.exists():
            return False
        try:
            self.load(key)
        except RecordError as exc:
            print(f"sync-env benchmark: {exc}; running it again", file=sys.stderr)
            return False
        return True

    def load(self, key: str) -> dict[str, Any]:
        """The record of run ``key``; RecordError (naming the file) if it is not one."""
        path = self.path(key)
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise RecordError(f"{path} is not a readable run record ({type(exc).__name__}: {exc})") from None
        missing = [k for k in RECORD_KEYS if not isinstance(record, dict) or k not in record]
        if missing or record.get("key") != key:
            what = f"lacks {missing}" if missing else f"holds run {record.get('key')!r}"
            raise RecordError(f"{path} is not the record of run {key} (it {what})")
        if content_key(record["content"]) != key:
            raise RecordError(f"{path} is not the record of run {key} (its content is another run's)")
        if record.get("digest") != record_digest(record):
            why = "has no digest (an older sync-env wrote it)" if "digest" not in record else "was edited"
            raise RecordError(f"{path} {why}: its fields do not match the digest it was written with")
        bad = _bad_metrics(record["metrics"])
        if bad:
            raise RecordError(f"{path} has malformed metrics ({bad})")
        return record

    def save(self, record: dict[str, Any]) -> None:
        record = {k: v for k, v in record.items() if k != "digest"}
        write_record(self.path(record["key"]), {**record, "digest": record_digest(record)})


def _bad_metrics(metrics: Any) -> str | None:
    """What is wrong with a record's metrics (a table of numbers; non-finite ones as
    "nan", "inf", "-inf"), or None."""
    if not isinstance(metrics, dict):
        return f"a {type(metrics).__name__}, not a table of numbers"
    for name, value in metrics.items():
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not number and value not in ("nan", "inf", "-inf"):
            return f"{name} = {value!r} is not a number"
        if number and not math.isfinite(value):
            return f"{name} = {value!r}"
    return None


def write_record(path: Path, obj: Any) -> None:
    """The benchmark's JSON files: one-space indent, UTF-8 text as it is."""
    write_json(path, obj, indent=1, ensure_ascii=False)
