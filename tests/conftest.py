"""Shared fixtures for the core's tests: envs that are closed afterwards, and a
seeded generator. Hypothesis tests build their envs inside the test instead (a
function-scoped fixture is not reset between Hypothesis examples)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

import sync_env
from sync_env import SyncParallelEnv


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


def random_actions(env: SyncParallelEnv, rng: np.random.Generator, fraction: float = 1.0) -> dict:
    """Uniform torques in ``fraction`` of each agent's action box, as the space's dtype."""
    out = {}
    for agent in env.possible_agents:
        space = env.action_space(agent)
        out[agent] = (fraction * rng.uniform(space.low, space.high)).astype(space.dtype)
    return out


@pytest.fixture
def actions_for() -> Callable[..., dict]:
    """``actions_for(env, rng, fraction=1.0)``: a dict of random in-range torques."""
    return random_actions
