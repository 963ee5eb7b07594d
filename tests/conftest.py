"""Shared fixtures and markers for the tests (plain helpers, e.g. ``rollout``, are in
helpers.py). Hypothesis tests build their envs inside the test instead (a
function-scoped fixture is not reset between Hypothesis examples).

Markers:
    slow: longer runs, deselected by the fast tier ``pytest -m "not slow"``.
    needs_jit: skipped when the numba kernels are unavailable or disabled
        (``@pytest.mark.needs_jit``, or ``pytest.param(..., marks=pytest.mark.needs_jit)``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from helpers import random_actions

import sync_env
from sync_env import SyncParallelEnv, kernels


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "needs_jit: needs the numba kernels (skipped without them)")


# module fixtures that run whole trainings or long rollouts: every test using one is slow
SLOW_FIXTURES = frozenset({"trained_run", "adaptive_runs", "paper_case"})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
    reason = kernels.jit_unavailable_reason()
    if reason is None:
        return
    skip = pytest.mark.skip(reason=f"numba kernels unavailable: {reason}")
    for item in items:
        if item.get_closest_marker("needs_jit") is not None:
            item.add_marker(skip)


@pytest.fixture
def rng() -> np.random.Generator:
    """A fixed-seed generator, so every test draws the same numbers on every run."""
    return np.random.default_rng(20240611)


@pytest.fixture
def make_env() -> Iterator[Callable[..., SyncParallelEnv]]:
    """Factory ``make_env(scenario, **overrides)``; every env it made is closed at teardown."""
    made: list[SyncParallelEnv] = []

    def factory(scenario: Any = "paper", **overrides: Any) -> SyncParallelEnv:
        env = sync_env.parallel_env(scenario, **overrides)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


@pytest.fixture
def actions_for() -> Callable[..., dict]:
    """``actions_for(env, rng, fraction=1.0)``: a dict of random in-range torques."""
    return random_actions
