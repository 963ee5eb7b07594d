"""Small validators shared by the scenario option dataclasses (clear messages, no magic)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def finite_nonneg(owner: str, name: str, value: Any, unit: str = "") -> float:
    """``value`` as a float, or a ValueError naming ``owner.name`` and what to give."""
    if not is_number(value) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be a finite number{_unit(unit)}, got {value!r}")
    if value < 0:
        raise ValueError(f"{owner}.{name} must be >= 0{_unit(unit)}, got {value}")
    return float(value)


def probability(owner: str, name: str, value: Any) -> float:
    p = finite_nonneg(owner, name, value)
    if p > 1:
        raise ValueError(f"{owner}.{name} is a probability and must lie in [0, 1], got {value}")
    return p


def nonneg_int(owner: str, name: str, value: Any, unit: str = "") -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"{owner}.{name} must be an integer >= 0{_unit(unit)}, got {value!r}")
    return int(value)


def finite_tuple(
    owner: str, name: str, value: Any, unit: str = "", nonneg: bool = False, bound: float | None = None
) -> tuple[float, ...]:
    """A scalar or a sequence of finite numbers, as a tuple (a scalar becomes a 1-tuple);
    with ``bound``, each at most ``bound`` in magnitude."""
    items = (value,) if is_number(value) else value
    if isinstance(items, np.ndarray) and items.ndim == 1:
        items = items.tolist()
    if not isinstance(items, Sequence) or isinstance(items, str) or len(items) == 0:
        raise ValueError(f"{owner}.{name} must be a number or a list of numbers{_unit(unit)}, got {value!r}")
    out = []
    for v in items:
        if not is_number(v) or not math.isfinite(v):
            raise ValueError(f"{owner}.{name} must hold finite numbers{_unit(unit)}, got {value!r}")
        if nonneg and v < 0:
            raise ValueError(f"{owner}.{name} must be >= 0{_unit(unit)}, got {value!r}")
        if bound is not None and abs(v) > bound:
            raise ValueError(
                f"{owner}.{name} must be at most {bound:g} in magnitude{_unit(unit)}, got {value!r}"
            )
        out.append(float(v))
    return tuple(out)


def follower_indices(owner: str, value: Any) -> tuple[int, ...] | None:
    """``None`` (every follower) or a tuple of distinct 0-based follower indices."""
    if value is None:
        return None
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) == 0:
        raise ValueError(
            f"{owner}.followers must be None (all) or a non-empty list of indices, got {value!r}"
        )
    for v in value:
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(
                f"{owner}.followers must hold 0-based follower indices (int >= 0), got {value!r}"
            )
    if len(set(value)) != len(value):
        raise ValueError(f"{owner}.followers has repeated indices: {value!r}")
    return tuple(int(v) for v in value)


def _unit(unit: str) -> str:
    return f" ({unit})" if unit else ""
