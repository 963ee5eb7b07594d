"""What every experiment command writes: JSON with one NaN/inf convention, atomic files
and figures, and results folders that are replaced whole.

Every file goes through :func:`sync_env.files.write_atomic` (a temporary file beside
the target, then a rename), so a reader, a crash or a signal sees the old file or the
new one, never half of one.

JSON convention: strict JSON (``allow_nan=False``). A non-finite float is written as
the string ``"nan"``, ``"inf"`` or ``"-inf"`` (``float()`` reads each back), numpy
scalars and arrays as plain numbers and lists, tuples as lists, and any other object
as its ``repr``.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sync_env.files import sibling_name, umask_mode, write_atomic

if TYPE_CHECKING:  # matplotlib is imported only when a figure is written
    from matplotlib.figure import Figure

__all__ = [
    "FolderLock",
    "FolderLockError",
    "json_text",
    "jsonable",
    "png_bytes",
    "require_new_folder",
    "save_figure",
    "stamped_sibling",
    "write_atomic",
    "write_folder",
    "write_json",
]


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON types under the module's convention (non-finite floats as
    "nan", "inf", "-inf")."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else str(float(obj))
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if obj is None or isinstance(obj, str):
        return obj
    return repr(obj)


def json_text(obj: Any, indent: int | None = 2, ensure_ascii: bool = True, sort_keys: bool = False) -> str:
    """``obj`` as strict JSON text (no trailing newline)."""
    return json.dumps(
        jsonable(obj), indent=indent, ensure_ascii=ensure_ascii, sort_keys=sort_keys, allow_nan=False
    )


def write_json(path: str | os.PathLike[str], obj: Any, indent: int = 2, ensure_ascii: bool = True) -> Path:
    """Write ``obj`` as a JSON file (with a final newline), atomically."""
    return write_atomic(path, json_text(obj, indent=indent, ensure_ascii=ensure_ascii) + "\n")


# ----------------------------------------------------------------------------- figures


def _agg_canvas(fig: Figure) -> None:
    """Attach an Agg canvas to a figure built without pyplot (pyplot's already has one)."""
    if not hasattr(fig.canvas, "print_png"):
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)


def png_bytes(fig: Figure, dpi: float | None = None) -> bytes:
    """``fig`` as PNG bytes (``dpi``: default the figure's)."""
    _agg_canvas(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **({} if dpi is None else {"dpi": dpi}))
    return buf.getvalue()


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: float | None = None) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically."""
    _agg_canvas(fig)
    options = {} if dpi is None else {"dpi": dpi}
    return write_atomic(path, lambda f: fig.savefig(f, format="png", **options))


# ----------------------------------------------------------------------------- folders


def require_new_folder(path: Path, advice: str) -> None:
    """FileExistsError (with ``advice``) if ``path`` exists: results are never overwritten."""
    if path.exists():
        raise FileExistsError(f"{path} already exists; {advice}")


def stamped_sibling(path: Path, tag: str = "") -> Path:
    """A new path beside ``path``: NAME[tag]-YYYYmmdd-HHMMSS, then -2, -3, ... if taken
    (NAME shortened, with a hash of it, where the whole would not fit a file name)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    candidate = path.with_name(sibling_name(path.name, suffix=f"{tag}-{stamp}", room=8))
    n = 2
    while candidate.exists():
        candidate = path.with_name(sibling_name(path.name, suffix=f"{tag}-{stamp}-{n}", room=8))
        n += 1
    return candidate


class FolderLockError(RuntimeError):
    """Another process holds the lock of a folder."""


class FolderLock:
    """An exclusive lock on a folder that a command writes, held while this object is
    open (and released when the process ends, however it ends).

    The lock is the file ``.NAME.lock`` beside the folder *as resolved*: a folder
    reached through a symlink, or by another spelling of its path, has one lock, and the
    lock stays put when the folder itself is moved aside or replaced. Where there is no
    ``flock`` (not POSIX), commands run unlocked.

    Args:
        folder: the folder (it need not exist yet; its parent is created).
        holder: who is asking, for the message ("sync-env train").
    """

    def __init__(self, folder: str | os.PathLike[str], holder: str) -> None:
        self.folder = Path(folder).resolve()
        self.path = self.folder.parent / sibling_name(self.folder.name, ".", ".lock")
        self._handle: Any = None
        try:
            import fcntl
        except ImportError:  # no flock on this platform: run unlocked
            return
        self.folder.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a")  # kept open: it is the lock
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BaseException as exc:  # a busy lock, or an interrupt right here: do not leak the file
            handle.close()
            if not isinstance(exc, BlockingIOError):
                raise
            raise FolderLockError(
                f"another {holder} is writing to {self.folder} (it holds {self.path}); wait for it to "
                "finish, or choose another folder"
            ) from None
        self._handle = handle

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_folder(out: Path, files: Mapping[str, bytes], overwrite: bool) -> None:
    """Write all ``files`` (name -> bytes) into a temporary folder beside ``out``, then
    move it into place in one rename; with ``overwrite`` the old folder is removed only
    after the new one is complete. FileExistsError if, without ``overwrite``, a
    non-empty ``out`` appeared meanwhile."""
    out = out.resolve()  # through a symlink: replace the folder it points to, keep the link
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=sibling_name(out.name, ".", ".tmp-", room=12)))
    try:
        tmp.chmod(umask_mode(directory=True))  # mkdtemp's folder is private (0700)
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        if out.exists():
            if not overwrite and any(out.iterdir()):
                raise FileExistsError(f"{out} appeared while running; not overwriting it")
            old = out.with_name(sibling_name(out.name, ".", f".old-{os.getpid()}"))
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
