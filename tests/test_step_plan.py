"""The core's one step sequence over its bound plan: every binding gives the numpy
backend's bits, step after step, through a divergence and past the leader table; each
configuration binds the stages it should; the state is one explicit value."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from sync_env import kernels
from sync_env.core import SyncCore
from sync_env.options import MeasurementNoise
from sync_env.perturbations import StepDisturbance, ViscousFriction
from sync_env.scenario import make_scenario
from sync_env.state import SimState

needs_jit = pytest.mark.skipif(kernels.jit_unavailable_reason() is not None, reason="numba is not available")


def _pair(scenario, num_envs: int = 1) -> tuple[SyncCore, SyncCore]:
    """A compiled core and a numpy core on the same scenario and seed."""
    compiled, plain = (
        SyncCore(scenario, num_envs=num_envs),
        SyncCore(scenario, num_envs=num_envs, backend="numpy"),
    )
    for core in (compiled, plain):
        core.reset(seed=3)
    return compiled, plain


def _assert_same(a, b) -> None:
    for field in ("obs", "reward", "terminated", "truncated", "torque", "clipped", "obs_clipped"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        assert getattr(a, field).dtype == getattr(b, field).dtype, field
    assert list(a.reward_terms) == list(b.reward_terms)
    for k in a.reward_terms:
        np.testing.assert_array_equal(a.reward_terms[k], b.reward_terms[k], err_msg=k)


@needs_jit
@pytest.mark.parametrize(
    ("preset", "overrides", "num_envs"),
    [
        ("paper", {}, 1),
        ("paper", {"torque_limit": None, "reward": {"effort_scale": 100.0}}, 1),
        ("rl", {}, 1),
        ("rl", {"friction": ViscousFriction((0.1,))}, 4),
        ("paper", {"disturbances": (StepDisturbance(),)}, 2),
        ("paper", {"neighbour_obs": "aggregated"}, 2),
        ("rl", {"noise": MeasurementNoise(own_q=0.01)}, 2),
    ],
)
def test_every_binding_gives_the_numpy_backends_bits(
    preset: str, overrides: dict, num_envs: int, rng: np.random.Generator
) -> None:
    compiled, plain = _pair(make_scenario(preset, **overrides), num_envs)
    limit = 2.0 * (50.0 if compiled.torque_limit is None else float(compiled.torque_limit.max()))
    for _ in range(25):
        tau = rng.uniform(-limit, limit, (num_envs, compiled.m, compiled.n))
        _assert_same(compiled.step_checked(tau), plain.step_checked(tau))
        np.testing.assert_array_equal(compiled.q, plain.q)
        np.testing.assert_array_equal(compiled.t, plain.t)


@needs_jit
def test_a_divergence_and_the_tables_end_give_the_same_bits() -> None:
    """The step that diverges (sanitised state, divergence charge) and a step count past
    the leader table give the same result on both backends."""
    compiled, plain = _pair(make_scenario("paper"))
    tau = np.full((1, compiled.m, compiled.n), 4000.0)
    for _ in range(200):
        a, b = compiled.step_checked(tau), plain.step_checked(tau)
        _assert_same(a, b)
        if a.terminated[0]:
            break
    assert a.terminated[0] and a.reward_terms["divergence"].min() < 0, "the arms never diverged"
    for core in (compiled, plain):
        core.reset(seed=3)
        core.steps[:] = core.tables.leader_table.shape[0] - 1  # the next step leaves the table
    zero = np.zeros((1, compiled.m, compiled.n))
    _assert_same(compiled.step_checked(zero), plain.step_checked(zero))


@needs_jit
@pytest.mark.parametrize(
    ("overrides", "advance", "observe"),
    [
        ({}, "fused two-link kernel", "padded kernel, fixed graph"),
        ({"disturbances": (StepDisturbance(),)}, "fused two-link kernel", "padded kernel, fixed graph"),
        ({"neighbour_obs": "aggregated"}, "fused two-link kernel", "aggregated (numba)"),
        ({"noise": MeasurementNoise(own_q=0.01)}, "fused two-link kernel", "padded (numba)"),
    ],
)
def test_each_configuration_binds_its_stages(overrides: dict, advance: str, observe: str) -> None:
    core = SyncCore(make_scenario("paper", **overrides))
    assert core.plan.names["advance"] == advance
    assert core.plan.names["observe"] == observe
    numpy_core = SyncCore(make_scenario("paper", **overrides), backend="numpy")
    assert numpy_core.plan.names["advance"] == "numpy RK4"


def test_the_state_is_one_value_apart_from_the_configuration() -> None:
    """q, q̇, t, steps, the generator and the channel live in core.sim; a copy of it
    restored into the core replays the same steps bit for bit."""
    core = SyncCore(make_scenario("rl", noise=MeasurementNoise(own_q=1e-3)), num_envs=3)
    core.reset(seed=1)
    assert isinstance(core.sim, SimState)
    assert core.q is core.sim.q and core.steps is core.sim.steps and core.channel is core.sim.channel
    tau = np.random.default_rng(0).uniform(-20, 20, (3, core.m, core.n))
    core.step(tau)
    saved = core.sim.copy()
    first = [core.step(tau) for _ in range(5)]
    core.sim = saved
    again = [core.step(tau) for _ in range(5)]
    for a, b in zip(first, again, strict=True):
        _assert_same(a, b)
    clone = copy.deepcopy(core)
    _assert_same(clone.step(tau), core.step(tau))
