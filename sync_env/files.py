"""Atomic file writes with the usual file mode: the one writer every result, checkpoint
and weight file goes through.

A file is written to a temporary name beside its target and renamed into place, so a
reader (or a crash, or a signal) sees the old file or the new one, never half of one.
The temporary file gets the mode a plain ``open(path, "w")`` would give (0666 less the
umask), not tempfile's private 0600.
"""

from __future__ import annotations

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


def write_atomic(path: str | os.PathLike[str], data: str | bytes | Writer) -> Path:
    """Write ``data`` to ``path`` through a temporary file beside it and a rename;
    creates the parent folder. ``data``: text (UTF-8), bytes, or a function that writes
    to the open binary file (``fig.savefig``, ``np.savez``). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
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
