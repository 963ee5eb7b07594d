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

from sync_env.files import umask_mode, write_atomic

if TYPE_CHECKING:  # matplotlib is imported only when a figure is written
    from matplotlib.figure import Figure

__all__ = [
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
    """A new path beside ``path``: NAME[tag]-YYYYmmdd-HHMMSS, then -2, -3, ... if taken."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    candidate = path.with_name(f"{path.name}{tag}-{stamp}")
    n = 2
    while candidate.exists():
        candidate = path.with_name(f"{path.name}{tag}-{stamp}-{n}")
        n += 1
    return candidate


def write_folder(out: Path, files: Mapping[str, bytes], overwrite: bool) -> None:
    """Write all ``files`` (name -> bytes) into a temporary folder beside ``out``, then
    move it into place in one rename; with ``overwrite`` the old folder is removed only
    after the new one is complete. FileExistsError if, without ``overwrite``, a
    non-empty ``out`` appeared meanwhile."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.tmp-"))
    try:
        tmp.chmod(umask_mode(directory=True))  # mkdtemp's folder is private (0700)
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        if out.exists():
            if not overwrite and any(out.iterdir()):
                raise FileExistsError(f"{out} appeared while running; not overwriting it")
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
