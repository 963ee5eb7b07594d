"""The one check of what a caller hands a front: actions, seeds, counts and indices.

Every front (the ParallelEnv, the vector env, the SB3 adapter, the single-agent view
and the AEC view) checks its inputs here, so they all accept and refuse the same
things with the same words:

- an action is an array of real numbers (float or int) of exactly the expected shape;
  numpy would otherwise read ``True`` as 1, ``"0.5"`` as 0.5 and reshape a transposed
  or flattened batch without a word, so bool, string, complex and object entries
  (also a bool inside a list of floats) and any other shape are refused;
- a seed is None or an integer >= 0 (a Python or numpy int), never a bool or a list;
- a count or an index is an integer (Python or numpy), never a bool;
- an observation dtype is float32 or float64, named when numpy cannot read it;
- reset options are None or a mapping (unknown keys are flagged by the fronts, not
  refused: PettingZoo's API test passes ``{"options": 1}``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from sync_env.arrays import FloatArray


class NonFiniteError(ValueError):
    """An array given to the env (an action, a torque batch, a state) holds NaN or ±inf.

    A ValueError, so existing handlers keep working; its own class so a trainer can tell
    a policy that produced non-finite actions from any other bad input."""


def _holds_a_bool(value: Any) -> bool:
    """A list or tuple with a bool anywhere in it ([True, 1.0] would become [1.0, 1.0])."""
    if isinstance(value, (list, tuple)):
        return any(isinstance(v, (bool, np.bool_)) or _holds_a_bool(v) for v in value)
    return False


def is_integer(value: Any) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def real_array(value: Any, shape: tuple[int, ...], name: str, axes: str, unit: str) -> FloatArray:
    """``value`` as a float64 array of exactly ``shape``; TypeError or ValueError naming
    ``name`` otherwise. Real numbers only (floats and ints; not bool, str, complex or
    objects), no reshaping, every entry finite.

    Args:
        value: an array or nested list.
        shape: the exact shape expected.
        name: what the value is, as the message's subject ("action of follower_1").
        axes: the meaning of the axes, for the message ("envs, followers, joints").
        unit: the unit of the entries ("N·m").
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # a ragged list, an object numpy cannot read
        raise TypeError(
            f"{name} must be an array of shape {shape} ({axes}) in {unit}, got {value!r}"
        ) from exc
    if arr.dtype.kind not in "fiu" or _holds_a_bool(value):  # bool, complex, str, bytes, object
        with_bool = " with a bool in it" if arr.dtype.kind in "fiu" else ""
        raise TypeError(f"{name} must be real numbers in {unit}, got dtype {arr.dtype}{with_bool}: {value!r}")
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape} ({axes}), got {arr.shape}")
    out = arr.astype(np.float64, copy=False)
    finite = np.isfinite(out)
    if not finite.all():
        at = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise NonFiniteError(f"{name} is not finite at ({axes}) = {at}: give finite numbers in {unit}")
    return out


def seed_value(seed: Any, name: str = "seed") -> int | None:
    """``seed`` as an int >= 0, or None; TypeError/ValueError naming ``name`` otherwise
    (``True`` would silently be seed 1, and ``[1, 2]`` an entropy pool nobody asked for)."""
    if seed is None:
        return None
    if not is_integer(seed):
        raise TypeError(f"{name} must be None or an integer >= 0, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {seed}")
    return int(seed)


def count(value: Any, name: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum``; ``True`` is not a count of one."""
    if not is_integer(value) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def index(value: Any, name: str, size: int) -> int:
    """``value`` as an int in [0, size); ``True`` is not index 1."""
    if not is_integer(value) or not 0 <= value < size:
        raise ValueError(f"{name} must be an integer index in [0, {size}), got {value!r}")
    return int(value)


def indices(values: Iterable[Any], name: str, size: int) -> tuple[int, ...]:
    """Distinct indices in [0, size), sorted; each checked as :func:`index` checks one."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise ValueError(f"{name} must be a list of integer indices in [0, {size}), got {values!r}")
    out = tuple(sorted(index(v, name, size) for v in values))
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has repeated indices: {list(values)!r}")
    return out


def options_value(options: Any, name: str = "options") -> dict[str, Any] | None:
    """Reset ``options`` as a dict, or None; TypeError naming ``name`` for anything that
    is not a mapping (a list would fail deep inside with a message about sequences)."""
    if options is None:
        return None
    if not isinstance(options, Mapping):
        raise TypeError(
            f"{name} must be None or a dict such as {{'q': (m, n) rad, 'qd': (m, n) rad/s}}, "
            f"got {type(options).__name__} {options!r}"
        )
    return dict(options)


def obs_dtype_value(obs_dtype: Any) -> type:
    """``obs_dtype`` as numpy's float32 or float64 type; TypeError/ValueError naming
    ``obs_dtype`` otherwise (numpy's own message, "data type 'x' not understood", does not
    say which argument it was)."""
    try:
        dtype = np.dtype(obs_dtype)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"obs_dtype must be 'float32' or 'float64', got {obs_dtype!r}") from exc
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"obs_dtype must be 'float32' or 'float64', got {obs_dtype!r}")
    return dtype.type
