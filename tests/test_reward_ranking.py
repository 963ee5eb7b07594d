"""The env's default reward ranks policies the way the control objective does.

On ``rl`` over five evaluation seeds the episode return must strictly order: the
exact backstepping law > the same law with its torque scaled by 0.99 > by 0.95 > PD
> zero torque (docs/theory/index.md §The RL task). Round one's quadratic reward failed the first step (the
0.99-scaled law scored better), because it charged the torque that holds the arms up.
A divergence must never pay: its charge is worse than any continuation.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from helpers import rollout, run_episode
from hypothesis import given, settings
from hypothesis import strategies as st
from sync_env.agents.residual import make_law
from sync_env.agents.scaled import ScaledPolicy

from sync_env import describe_agents, make_scenario
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.reward import Reward

SEEDS = (0, 1, 2, 3, 4)


def returns(policy, scenario) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Per seed, the episode return per follower (mean over followers)."""
    return np.array([run_episode(policy, scenario, seed=s).returns.mean() for s in SEEDS])


@pytest.fixture(scope="module")
def ranked() -> dict[str, np.ndarray]:
    sc = make_scenario("rl")
    specs = describe_agents(sc)
    law = make_law("backstepping", specs, scenario="rl")
    policies = {
        "backstepping": law,
        "backstepping x 0.99": ScaledPolicy(make_law("backstepping", specs, scenario="rl"), 0.99),
        "backstepping x 0.95": ScaledPolicy(make_law("backstepping", specs, scenario="rl"), 0.95),
        "pd": make_law("pd", specs, scenario="rl"),
        "zero torque": lambda obs: np.zeros((obs.shape[0], 3, 2)),
    }
    return {name: returns(p, sc) for name, p in policies.items()}


@pytest.mark.slow
def test_default_return_strictly_ranks_the_control_objective(ranked: dict[str, np.ndarray]) -> None:
    order = list(ranked)
    means = [ranked[name].mean() for name in order]
    assert all(a > b for a, b in itertools.pairwise(means)), dict(zip(order, means, strict=True))
    # and on every seed, not only on average
    for k, seed in enumerate(SEEDS):
        per_seed = [ranked[name][k] for name in order]
        assert all(a > b for a, b in itertools.pairwise(per_seed)), (seed, per_seed)


@pytest.mark.slow
def test_quadratic_reward_ranks_wrongly_which_is_why_it_is_not_the_default() -> None:
    """The comparison the new default fixes: under round one's quadratic reward the
    law scaled by 0.99 (100x the tracking error) scores a better return."""
    sc = make_scenario("rl", reward={"shape": "quadratic", "tracking": 1.0, "sync": 0.5, "effort": 1e-4})
    specs = describe_agents(sc)
    exact = returns(make_law("backstepping", specs, scenario="rl"), sc).mean()
    scaled = returns(ScaledPolicy(make_law("backstepping", specs, scenario="rl"), 0.99), sc).mean()
    assert scaled > exact


def test_default_reward_is_bounded_per_step() -> None:
    """Random torques at the limit (arms thrown about, some networks diverging and
    resetting): every step's reward without the divergence term lies in [-1, 0], and
    the divergence term is non-zero exactly on the diverging steps."""
    rng = np.random.default_rng(0)
    vec = SyncVectorEnv("rl", num_envs=16, horizon=2.0)
    vec.reset(seed=0)
    push = rng.choice([-50.0, 50.0], (16, 1, 1))  # a steady push per env spins its arms up
    diverged_steps = 0

    def torques(_obs: np.ndarray) -> np.ndarray:
        return np.where(rng.random((16, 1, 1)) < 0.8, push, rng.uniform(-50.0, 50.0, (16, 3, 2)))

    for _, reward, terminated, _, info in rollout(vec, 400, torques):
        terms = info["reward_terms"]
        bounded = reward - terms["divergence"]
        assert np.all(bounded >= -1.0 - 1e-12) and np.all(bounded <= 0.0)
        np.testing.assert_array_equal(terms["divergence"] < 0, terminated)
        diverged_steps += int(terminated[:, 0].sum())
    assert diverged_steps > 0  # the check above saw divergences too


class SwitchAt:
    """The backstepping law until control step ``at``, then ``then`` N·m on every joint."""

    def __init__(self, law, at: int, then: float) -> None:  # type: ignore[no-untyped-def]
        self.law, self.at, self.then, self.k = law, at, then, 0

    def reset(self, **kwargs) -> None:  # type: ignore[no-untyped-def]
        self.law.reset(**kwargs)
        self.k = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.k += 1
        return np.full((obs.shape[0], 3, 2), self.then) if self.k > self.at else self.law(obs)


@pytest.mark.parametrize("switch_at", [10, 500, 990])
def test_diverging_never_beats_continuing(switch_at: int) -> None:
    """Drive the arms past the speed bound at some step: the return is below that of
    the worst sensible continuation, zero torque, from the same state."""
    sc = make_scenario("rl", torque_limit=None, reward={"effort_scale": 50.0})
    law = make_law("backstepping", describe_agents(sc), scenario="rl")
    diverged = run_episode(SwitchAt(law, switch_at, 1e6), sc, seed=0)
    continued = run_episode(SwitchAt(law, switch_at, 0.0), sc, seed=0)
    assert diverged.diverged[0] and not continued.diverged[0]
    assert diverged.returns.mean() < continued.returns.mean() - 1.0


@settings(max_examples=200, deadline=None)
@given(
    steps_left=st.integers(1, 100_000),
    discount=st.floats(0.5, 0.9999),
    step_rewards=st.lists(st.floats(-1.0, 0.0), min_size=1, max_size=50),
)
def test_divergence_charge_is_worse_than_any_continuation(
    steps_left: int, discount: float, step_rewards: list[float]
) -> None:
    """Whatever the continuation's per-step rewards in [-1, 0] (repeated to fill the
    steps left), the charge is strictly below its undiscounted sum and its discounted
    sum bootstrapped with the worst value -1/(1 - γ) past the horizon."""
    charge = float(Reward(discount=discount).divergence_charge(np.array([steps_left]))[0])
    rewards = np.resize(np.array(step_rewards), steps_left)
    assert charge < rewards.sum()
    discounted = np.sum(rewards * discount ** np.arange(steps_left))
    worst_tail = -(discount**steps_left) / (1 - discount)
    assert charge < discounted + worst_tail
