"""The fused step (advance, sanitise, rewards and observe as one compiled call, one
pool hand-off when threaded) gives the staged step's bits and the numpy backend's, with
divergences, at one thread and on the pool; the compiled sanitiser is numpy's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sync_env import kernels
from sync_env.core import SyncCore
from sync_env.scenario import make_scenario

needs_jit = pytest.mark.skipif(kernels.jit_unavailable_reason() is not None, reason="numba is not available")

B = 4096  # B·m ≥ PARALLEL_MIN_AGENTS with 3 followers: the batch the fused step is bound for


def _forced(monkeypatch: pytest.MonkeyPatch, threaded: bool) -> None:
    """Every ThreadChoice call serial, or threaded on 2 threads."""
    monkeypatch.setattr(kernels.Kernels, "threads", staticmethod(lambda: 2 if threaded else 1))
    monkeypatch.setattr(kernels._Workload, "pick", lambda self: (threaded, "forced"))
    monkeypatch.setattr(kernels._Workload, "record", lambda self, *a: None)


def _assert_same(a, b) -> None:  # type: ignore[no-untyped-def]
    for field in ("obs", "reward", "terminated", "truncated", "torque", "clipped", "obs_clipped"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    for name, term in a.reward_terms.items():
        np.testing.assert_array_equal(term, b.reward_terms[name], err_msg=name)


@needs_jit
@pytest.mark.parametrize("preset", ["paper", "rl"])
@pytest.mark.parametrize("threaded", [False, True])
def test_the_fused_step_gives_the_staged_and_numpy_bits(
    monkeypatch: pytest.MonkeyPatch, preset: str, threaded: bool
) -> None:
    _forced(monkeypatch, threaded)
    scenario = make_scenario(preset)
    scenario = make_scenario(preset, horizon=12 * scenario.dt)  # 12 steps
    fused = SyncCore(scenario, num_envs=B)
    assert fused.plan.fused is not None, fused.plan.names
    staged = SyncCore(scenario, num_envs=B)
    staged.plan = dataclasses.replace(staged.plan, fused=None)
    plain = SyncCore(scenario, num_envs=B, backend="numpy")
    cores = (fused, staged, plain)
    for core in cores:
        core.reset(seed=5)
    rng = np.random.default_rng(0)
    diverged = 0
    for t in range(14):  # through the horizon: truncation and restarts
        tau = rng.normal(0.0, 1.0, (B, fused.m, fused.n))
        if t in (2, 9):  # envs set to diverge in the step: far out, and too fast
            for core in cores:
                q, qd = core.q.copy(), core.qd.copy()
                q[7, 0, 0], q[300, 1, 1], qd[2000, 2, 0], qd[4095, 0, 1] = 1e7, -1e7, 1e9, -1e12
                core.q, core.qd = q, qd
        results = [core.step(tau) for core in cores]
        diverged += int(results[0].terminated.sum())
        for other in results[1:]:
            for field in ("obs", "reward", "terminated", "truncated", "torque", "clipped", "obs_clipped"):
                np.testing.assert_array_equal(
                    getattr(results[0], field), getattr(other, field), err_msg=field
                )
            for name, term in results[0].reward_terms.items():
                np.testing.assert_array_equal(term, other.reward_terms[name], err_msg=name)
        np.testing.assert_array_equal(fused.q, plain.q)
        np.testing.assert_array_equal(fused.qd, plain.qd)
        for core in cores:
            if (done := results[0].terminated | results[0].truncated).any():
                core.reset(mask=done)
    assert diverged >= 8  # the sanitiser ran


@needs_jit
def test_configurations_without_the_compiled_stages_run_staged() -> None:
    assert SyncCore(make_scenario("paper"), num_envs=8).plan.fused is None  # too few agents for threads
    assert SyncCore(make_scenario("paper"), num_envs=B, backend="numpy").plan.fused is None


_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, np.inf, -np.inf, np.nan])
)


@needs_jit
@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(_values, _values), min_size=1, max_size=6),
    st.floats(0.1, 1e3) | st.just(np.inf),
    st.floats(0.1, 1e3),
)
def test_the_compiled_sanitiser_is_numpys(values: list, position_bound: float, speed_bound: float) -> None:
    q = np.array([[v[0], v[1]] for v in values]).reshape(len(values), 1, 2)
    qd = -q[::-1]  # other values in the same envs
    diverged = np.ones(len(values), dtype=bool)
    diverged[::2] = False  # the others are left as they are
    expect_q, expect_qd = q.copy(), qd.copy()
    expect_q[diverged] = np.clip(np.nan_to_num(q[diverged], nan=0.0), -position_bound, position_bound)
    expect_qd[diverged] = np.clip(np.nan_to_num(qd[diverged], nan=0.0), -speed_bound, speed_bound)
    sanitise = kernels.load()._compile(kernels.sanitise_diverged)
    sanitise(q, qd, diverged, position_bound, speed_bound)
    np.testing.assert_array_equal(q, expect_q)
    np.testing.assert_array_equal(qd, expect_qd)
    np.testing.assert_array_equal(np.signbit(q), np.signbit(expect_q))
