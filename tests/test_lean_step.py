"""The core's lean step (issue 13 part 5): where it applies it gives the general path's
bits, step after step, through a divergence and past the leader table; where the
configuration needs the general path it is not taken."""

from __future__ import annotations

import numpy as np
import pytest

from sync_env import kernels
from sync_env.core import SyncCore
from sync_env.options import MeasurementNoise
from sync_env.perturbations import StepDisturbance, ViscousFriction
from sync_env.scenario import make_scenario

pytestmark = pytest.mark.skipif(kernels.jit_unavailable_reason() is not None, reason="numba is not available")


def _pair(scenario, num_envs: int = 1) -> tuple[SyncCore, SyncCore]:
    """Two cores on the same scenario and seed; the second never takes the lean step."""
    lean, general = (SyncCore(scenario, num_envs=num_envs) for _ in range(2))
    for core in (lean, general):
        core.reset(seed=3)
    general._lean = None  # None: the general path
    return lean, general


def _assert_same(a, b) -> None:
    for field in ("obs", "reward", "terminated", "truncated", "torque", "clipped", "obs_clipped"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        assert getattr(a, field).dtype == getattr(b, field).dtype, field
    assert a.reward_terms.keys() == b.reward_terms.keys()
    for k in a.reward_terms:
        np.testing.assert_array_equal(a.reward_terms[k], b.reward_terms[k], err_msg=k)


@pytest.mark.parametrize(
    ("preset", "overrides", "num_envs"),
    [
        ("paper", {}, 1),
        ("paper", {"torque_limit": None, "reward": {"effort_scale": 100.0}}, 1),
        ("rl", {}, 1),
        ("rl", {"friction": ViscousFriction((0.1,))}, 4),
    ],
)
def test_the_lean_step_gives_the_general_paths_bits(
    preset: str, overrides: dict, num_envs: int, rng: np.random.Generator
) -> None:
    lean, general = _pair(make_scenario(preset, **overrides), num_envs)
    limit = 2.0 * (50.0 if lean.torque_limit is None else float(lean.torque_limit.max()))  # some clipped
    for _ in range(25):
        tau = rng.uniform(-limit, limit, (num_envs, lean.m, lean.n))
        _assert_same(lean.step_checked(tau), general.step_checked(tau))
        np.testing.assert_array_equal(lean.q, general.q)
        np.testing.assert_array_equal(lean.t, general.t)
    assert lean._lean is not None and lean._lean is not False  # the lean path ran


def test_a_divergence_and_the_tables_end_go_through_the_general_path() -> None:
    """The step that diverges (sanitised state, divergence charge) and a step count past
    the leader table give the general path's result on a core that steps lean."""
    lean, general = _pair(make_scenario("paper"))
    tau = np.full((1, lean.m, lean.n), 4000.0)
    for _ in range(200):
        a, b = lean.step_checked(tau), general.step_checked(tau)
        _assert_same(a, b)
        if a.terminated[0]:
            break
    assert a.terminated[0] and a.reward_terms["divergence"].min() < 0, "the arms never diverged"
    for core in (lean, general):
        core.reset(seed=3)
        core.steps[:] = core.tables.leader_table.shape[0] - 1  # the next step leaves the table
    zero = np.zeros((1, lean.m, lean.n))
    _assert_same(lean.step_checked(zero), general.step_checked(zero))


@pytest.mark.parametrize(
    "overrides",
    [
        {"disturbances": (StepDisturbance(),)},
        {"neighbour_obs": "aggregated"},
        {"noise": MeasurementNoise(own_q=0.01)},
    ],
)
def test_configurations_the_lean_step_does_not_cover_take_the_general_path(overrides: dict) -> None:
    core = SyncCore(make_scenario("paper", **overrides))
    core.reset(seed=0)
    core.step(np.zeros((1, core.m, core.n)))
    assert core._lean is None
