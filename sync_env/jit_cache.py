"""numba's environment and its disk cache, made safe to start from: bad ``NUMBA_*``
variables are named in one line, and a corrupt cache entry heals itself.

- :func:`import_prange` imports numba after checking the variables that would make the
  import, or the first threaded kernel, fail with a raw traceback (``NUMBA_NUM_THREADS``
  that is not a whole number >= 1, a ``NUMBA_THREADING_LAYER`` that is unknown or not
  installed). With one of those set, numba is not used in this process: one line on
  stderr names the variable, and the numpy backend (the same numbers) runs instead. A
  numba setting that numba cannot parse (it falls back to its default) is reported in
  one line too, instead of numba's multi-line warning.
- :func:`healing` wraps numba's per-function cache class: an entry that cannot be read
  (a truncated index gives ``EOFError``, a half-written data file ``UnpicklingError``,
  e.g. after a process was killed while writing it) is removed, the function compiled
  again and the fresh entry saved, with one line on stderr saying so. Its index key
  hashes a closure's cells so that a compiled law in a closure (a numba dispatcher
  there) gets the same key in every process: numba's own key pickles the dispatcher,
  whose pickle carries a random per-process id, so such a kernel missed the cache and
  was compiled again (and one more data file written) in every run.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import os
import pickle
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from types import CodeType, FunctionType
from typing import Any

THREADING_LAYERS = {
    "default": (),
    "workqueue": ("workqueue",),
    "omp": ("omppool",),
    "tbb": ("tbbpool",),
    "safe": ("tbbpool",),  # numba's "safe" is TBB only
    "forksafe": ("tbbpool", "omppool"),
    "threadsafe": ("tbbpool", "omppool"),
}
"""numba's threading layers -> the pool modules that can provide one (any of them)."""

_problem: list[str] = []  # why numba is not used in this process (set by import_prange)


def problem() -> str | None:
    """Why numba is not used in this process because of its environment, or None."""
    return _problem[0] if _problem else None


def _say(line: str) -> None:
    print(f"sync-env: {line}", file=sys.stderr)


def environment_problem(environ: Any = None) -> str | None:
    """What is wrong with the ``NUMBA_*`` variables that numba cannot start or thread
    with, naming the variable, or None. Checked before numba is imported."""
    env = os.environ if environ is None else environ
    threads = env.get("NUMBA_NUM_THREADS")
    if threads is not None and threads.strip() != "":
        try:
            ok = int(threads) >= 1
        except ValueError:
            ok = False
        if not ok:
            return f"NUMBA_NUM_THREADS={threads!r} must be a whole number >= 1 (or unset)"
    layer = env.get("NUMBA_THREADING_LAYER")
    if layer is not None and layer.strip() != "" and layer.strip().lower() not in THREADING_LAYERS:
        return f"NUMBA_THREADING_LAYER={layer!r} is not one of numba's layers {sorted(THREADING_LAYERS)}"
    return None


def _layer_problem(layer: str) -> str | None:
    """The threading layer's pool cannot be loaded (``tbb`` without libtbb), or None."""
    pools = THREADING_LAYERS[layer.strip().lower()]
    errors = []
    for pool in pools:
        try:
            importlib.import_module(f"numba.np.ufunc.{pool}")
            return None
        except ImportError as exc:
            errors.append(str(exc).splitlines()[0])
    if not pools:
        return None
    why = "; ".join(errors)
    return f"NUMBA_THREADING_LAYER={layer!r} is not installed here ({why}): unset it or pick another"


def import_prange() -> Any:
    """numba's ``prange`` (``range`` when numba is absent or its environment is bad;
    :func:`problem` then says why)."""
    reason = environment_problem()
    if reason is None:
        with warnings.catch_warnings(record=True) as caught:  # the others pass on as they came
            warnings.filterwarnings("always", message="Environment variable 'NUMBA_", category=RuntimeWarning)
            try:
                from numba import prange
            except ImportError:
                return range
        for w in caught:  # numba's own parse failures: it keeps its default
            text = str(w.message)
            if text.startswith("Environment variable 'NUMBA_"):
                name = text.split("'")[1]
                value = os.environ.get(name)
                _say(f"{name}={value!r} could not be parsed; numba uses its default (fix or unset it)")
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        layer = os.environ.get("NUMBA_THREADING_LAYER", "").strip()
        reason = _layer_problem(layer) if layer else None
        if reason is None:
            return prange
    _problem.append(f"{reason}; numba is not used in this process (numpy gives the same numbers)")
    _say(_problem[0])
    return range


def _cache_files(cache: Any) -> list[Path]:
    """The index and data files of one function's cache entry (numba's naming)."""
    cache_file = cache._cache_file
    folder = Path(cache_file._cache_path)
    base = cache_file._index_name[: -len(".nbi")]
    return [folder / cache_file._index_name, *folder.glob(f"{base}.*.nbc")]


_MAX_DEPTH = 8  # closures of closures: deeper than any kernel factory nests


def _code_digest(code: CodeType) -> str:
    """sha256 of a code object's bytecode, names and constants (nested code objects
    recursively; a frozenset's items sorted): the same in every process (marshal's bytes
    are not: they depend on reference counts)."""

    def const(c: Any) -> str:
        if isinstance(c, CodeType):
            return _code_digest(c)
        if isinstance(c, frozenset):
            return "frozenset" + repr(sorted(repr(x) for x in c))
        if isinstance(c, tuple):
            return "(" + ",".join(const(x) for x in c) + ")"
        return repr(c)

    parts = (code.co_code.hex(), repr(code.co_names), repr(code.co_varnames), const(code.co_consts))
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def _stable(value: Any, depth: int = 0) -> Any:
    """``value`` with every function (and numba dispatcher) replaced by what its compiled
    code depends on (module, name, code, defaults and closure, recursively),
    so that it pickles to the same bytes in every process; other values as they are."""
    py_func = getattr(value, "py_func", None)
    if isinstance(py_func, FunctionType) and not isinstance(value, FunctionType):  # a dispatcher
        return ("numba dispatcher", _stable(py_func, depth))
    if isinstance(value, FunctionType):
        if depth >= _MAX_DEPTH:
            return ("function", value.__module__, value.__qualname__)
        code = _code_digest(value.__code__)
        cells = tuple(_stable(c.cell_contents, depth + 1) for c in value.__closure__ or ())
        defaults = _stable(value.__defaults__, depth + 1)
        return ("function", value.__module__, value.__qualname__, code, defaults, cells)
    if isinstance(value, (tuple, list)):
        return (type(value).__qualname__, tuple(_stable(v, depth + 1) for v in value))
    return value


def closure_digest(fn: FunctionType) -> str:
    """sha256 of what ``fn``'s closure holds, the same in every process for the same
    contents (the cache index key's closure part)."""
    if fn.__closure__ is None:
        return hashlib.sha256(b"").hexdigest()
    cells = tuple(c.cell_contents for c in fn.__closure__)
    try:
        data = pickle.dumps(_stable(cells), protocol=4)
    except (pickle.PicklingError, TypeError, AttributeError):  # a cell pickle cannot take
        from numba.core.serialize import dumps

        data = dumps(cells)  # numba's own key (stable unless a cell holds a dispatcher)
    return hashlib.sha256(data).hexdigest()


@contextlib.contextmanager
def _writer_lock(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder``'s cache while one entry is saved: numba reads
    the index, names the new data file by the index's length and writes both, so two
    processes saving at once (benchmark workers compiling different laws on a cold
    cache) could give two keys one data file name. Unlocked where flock or the folder
    is not available (a read-only cache saves nothing anyway)."""
    try:
        import fcntl

        handle = open(folder / ".sync-env-cache.lock", "a")
    except (ImportError, OSError):
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def healing(cache_class: type) -> type:
    """``cache_class`` (a numba ``FunctionCache``) whose unreadable entries are removed
    and recompiled, with one line on stderr, instead of failing every later run."""

    class HealingCache(cache_class):  # type: ignore[misc, valid-type]
        def _index_key(self, sig: Any, codegen: Any) -> Any:
            """numba's key (signature, target, bytecode hash, closure hash) with the
            closure hashed by :func:`closure_digest`."""
            code = hashlib.sha256(self._py_func.__code__.co_code).hexdigest()
            return (sig, codegen.magic_tuple(), (code, closure_digest(self._py_func)))

        def _load_overload(self, sig: Any, target_context: Any) -> Any:
            try:
                return super()._load_overload(sig, target_context)
            except Exception as exc:  # whatever the garbled bytes raise on unpickling
                self._heal(exc)
                return None  # numba compiles, then saves a fresh entry

        def _save_overload(self, sig: Any, data: Any) -> None:
            with _writer_lock(Path(self._cache_path)):
                self._save_locked(sig, data)

        def _save_locked(self, sig: Any, data: Any) -> None:
            try:
                super()._save_overload(sig, data)
            except (
                EOFError,
                ValueError,
                TypeError,
                AttributeError,
                ImportError,
                IndexError,
                KeyError,
            ) as exc:
                self._heal(exc)  # an index garbled since it was read: start it afresh
                super()._save_overload(sig, data)

        def _heal(self, exc: Exception) -> None:
            removed = []
            for path in _cache_files(self):
                try:
                    path.unlink()
                    removed.append(path)
                except FileNotFoundError:
                    pass
            where = removed[0].parent if removed else self._cache_path
            fn = getattr(self, "_py_func", None)
            name = f"{fn.__module__}.{fn.__qualname__}" if fn is not None else "a kernel"
            _say(
                f"the compiled-code cache of {name} was unreadable "
                f"({type(exc).__name__}); removed {len(removed)} file(s) in {where} and compiling it again"
            )

    HealingCache.__name__ = HealingCache.__qualname__ = f"Healing{cache_class.__name__}"
    return HealingCache
