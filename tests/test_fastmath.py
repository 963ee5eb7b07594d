"""The branch-free log1p: accuracy against numpy's, special values, and the same bits
from numba's compiled loop as from numpy."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sync_env import fastmath, kernels

DOMAIN = st.floats(min_value=0.0, max_value=1.7976931348623157e308, allow_nan=False, allow_infinity=False)


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b) / np.spacing(np.abs(b))


@settings(max_examples=500, deadline=None)
@given(st.lists(DOMAIN, min_size=1, max_size=64))
def test_log1p_within_one_ulp_of_numpy(values: list[float]) -> None:
    x = np.array(values)
    assert _ulps(fastmath.log1p(x), np.log1p(x)).max() <= 1.0


def test_log1p_within_one_ulp_on_every_decade() -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([10.0 ** rng.uniform(-320, 308, 200_000), rng.uniform(0, 4, 200_000)])
    got = fastmath.log1p(x)
    assert _ulps(got, np.log1p(x)).max() <= 1.0
    assert np.all(np.diff(fastmath.log1p(np.sort(x))) >= 0)  # monotone


def test_log1p_special_values() -> None:
    x = np.array([0.0, 5e-324, 1e-300, 1.0, np.inf, np.nan])
    got = fastmath.log1p(x)
    assert got[0] == 0.0 and got[1] == 5e-324 and got[2] == 1e-300
    assert got[3] == np.log1p(1.0)
    assert got[4] == np.inf and np.isnan(got[5])
    assert fastmath.log1p(0.5) == np.log1p(0.5)  # scalars too


def test_bit_casts_round_trip() -> None:
    x = np.array([0.0, -0.0, 1.5, -2.25, np.inf, 5e-324])
    bits = fastmath.float_bits(x)
    assert bits.dtype == np.int64 and bits[0] == 0 and bits[1] == np.int64(-(2**63))
    assert np.array_equal(fastmath.bits_float(bits), x)


@pytest.mark.needs_jit
@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(DOMAIN, st.just(np.inf), st.just(np.nan)), min_size=1, max_size=64))
def test_compiled_log1p_has_numpys_bits(values: list[float]) -> None:
    assert kernels.load() is not None  # registers the numba implementations
    x = np.array(values)
    np.testing.assert_array_equal(_compiled_log1p()(x), fastmath.log1p(x))


_COMPILED: list = []


def _compiled_log1p():  # type: ignore[no-untyped-def]
    if not _COMPILED:
        import numba

        @numba.njit(error_model="numpy")
        def loop(x):  # type: ignore[no-untyped-def]
            out = np.empty_like(x)
            for i in range(x.shape[0]):
                out[i] = fastmath.log1p(x[i])
            return out

        _COMPILED.append(loop)
    return _COMPILED[0]


@pytest.mark.needs_jit
def test_compiled_log1p_loop_is_vectorised_without_calls() -> None:
    assert kernels.load() is not None
    loop = _compiled_log1p()
    loop(np.ones(4))
    asm = next(iter(loop.inspect_asm().values()))
    # packed double arithmetic: the same loop over libm's log1p has none (a call per element)
    assert re.search(r"v(add|mul|div)pd\s+%[yz]mm", asm)
