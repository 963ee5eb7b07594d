"""Atomic file writes with the usual file mode: the one writer every result, checkpoint
and weight file goes through.

A file is written to a temporary name beside its target and renamed into place, so a
reader (or a crash, or a signal) sees the old file or the new one, never half of one.
The temporary file gets the mode a plain ``open(path, "w")`` would give (0666 less the
umask), not tempfile's private 0600.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

Writer = Callable[[BinaryIO], object]


def umask_mode(directory: bool = False) -> int:
    """0666 (0777 for a folder) less the process umask: what open() or mkdir() gives."""
    mask = os.umask(0)
    os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


NAME_MAX = 255
"""Bytes in one file name on the usual file systems (ext4, xfs, btrfs, tmpfs, APFS)."""
_RANDOM_TAIL = 12  # what mkstemp / mkdtemp add to a prefix and suffix (8 random characters), with room


def sibling_name(name: str, prefix: str = "", suffix: str = "", room: int = 0) -> str:
    """``prefix + name + suffix``, a name derived from file name ``name`` (a lock, a
    temporary file, a stamped copy) that fits NAME_MAX bytes with ``room`` to spare:
    when ``name`` is too long for that, it is cut and 12 hex digits of its sha256 are
    put in its place, so that a legal 250-byte name still gets its own derived names."""
    full = f"{prefix}{name}{suffix}"
    limit = NAME_MAX - room
    if len(full.encode("utf-8")) <= limit:
        return full
    tag = "~" + hashlib.sha256(name.encode("utf-8")).hexdigest()[:12]
    keep = limit - len(f"{prefix}{suffix}{tag}".encode())
    cut = name.encode("utf-8")[: max(keep, 0)].decode("utf-8", errors="ignore")
    return f"{prefix}{cut}{tag}{suffix}"


def write_atomic(path: str | os.PathLike[str], data: str | bytes | Writer) -> Path:
    """Write ``data`` to ``path`` through a temporary file beside it and a rename;
    creates the parent folder. ``data``: text (UTF-8), bytes, or a function that writes
    to the open binary file (``fig.savefig``, ``np.savez``). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix = sibling_name(path.name, ".", ".", room=len(".tmp") + _RANDOM_TAIL)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    try:
        os.fchmod(fd, umask_mode())
        with os.fdopen(fd, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode("utf-8") if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
