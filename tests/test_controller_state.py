"""Controllers as small systems: explicit state, a pure step, and the one law registry."""

from __future__ import annotations

import ast
import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import sync_env.agents as agents
from sync_env.agents import kernels, layout, registry
from sync_env.agents.base import for_followers
from sync_env.agents.learned import MixedTeam
from sync_env.agents.residual import law_names, make_law, preset_options

import sync_env
from sync_env.fronts.vector_env import SyncVectorEnv


def batches(name: str, num_envs: int = 3, steps: int = 6) -> tuple[agents.Controller, np.ndarray]:
    """A controller ``name`` and the observations (steps, B, m, dim) it sees driving the env."""
    env = SyncVectorEnv("paper", num_envs=num_envs, obs_dtype="float64", broadcast={"position": "all"})
    policy = agents.make_controller(name, env.agent_specs)
    obs, _ = env.reset(seed=2)
    out = []
    for _ in range(steps):
        out.append(obs.copy())
        obs, *_ = env.step(policy(obs))
    return agents.make_controller(name, env.agent_specs), np.stack(out)


def arrays(state: agents.State) -> list[np.ndarray]:
    # every array of the law's own state (a dataclass: RBF's weights, PID's integral)
    law = [] if state.law is None else [getattr(state.law, f.name) for f in dataclasses.fields(state.law)]
    return [state.prev_tau, state.has_prev, *law]


def same_state(a: agents.State, b: agents.State) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(arrays(a), arrays(b), strict=True))


@pytest.mark.parametrize("name", sorted(agents.CONTROLLERS))
def test_the_step_is_pure_and_the_wrapper_runs_it(name):
    """step(state, obs) leaves ``state`` as it was and gives what the stateful call gives."""
    policy, obs = batches(name)
    state = policy.init_state(obs.shape[1])
    for batch in obs:
        before, kept = state, copy.deepcopy(state)
        state, tau = policy.step(state, batch)
        assert same_state(before, kept)  # untouched
        np.testing.assert_array_equal(policy(batch), tau)  # the wrapper, on its own state
        assert same_state(policy.state, state)


@pytest.mark.parametrize("name", ["backstepping", "rbf"])
def test_masked_reset_state_returns_only_those_envs_to_the_start(name):
    policy, obs = batches(name)
    state = policy.init_state(obs.shape[1])
    for batch in obs:
        state, _ = policy.step(state, batch)
    mask = np.array([False, True, False])
    reset = policy.reset_state(state, mask)
    fresh = policy.init_state(obs.shape[1])
    assert reset.has_prev.tolist() == [True, False, True]
    assert state.has_prev.all()  # the given state is left as it was
    if reset.law is not None:
        np.testing.assert_array_equal(reset.law.W[1], fresh.law.W[1])
        np.testing.assert_array_equal(reset.law.W[0], state.law.W[0])
        assert np.any(state.law.W[1] != 0)
    with pytest.raises(ValueError, match="reset mask must have shape"):
        policy.reset_state(state, np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match="reset\\(num_envs=5\\)"):
        policy.step(state, np.zeros((5, *obs.shape[2:])))


def test_one_registry_serves_every_command():
    assert sorted(registry.LAWS) == sorted(agents.CONTROLLERS) == law_names()
    assert preset_options("backstepping-paper", "rl") == {"gains": "rl"}
    assert preset_options("rbf", "paper") == {}  # the paper's network is a reproduction case
    assert preset_options("rbf", "rl") == {"preset": "rl"}
    assert preset_options("rbf-paper", "rl") == {}  # it fixes its own preset
    assert preset_options("pd", "nosuch") == {}
    assert registry.class_paths() == {
        "backstepping": "sync_env.agents.backstepping:BacksteppingController",
        "rbf": "sync_env.agents.rbf:RBFAdaptiveController",
        "pd": "sync_env.agents.pd:PDController",
        "pid": "sync_env.agents.pid:PIDController",
        "computed-torque": "sync_env.agents.computed_torque:ComputedTorqueController",
    }
    specs = sync_env.describe_agents(sync_env.make_scenario("rl"))
    law = make_law("pd", specs, scenario="rl")
    assert (law.preset, law.kp.tolist()) == ("rl", [120.0] * 3)
    with pytest.raises(ValueError, match="unknown controller 'lqr'"):
        agents.make_controller("lqr", specs)


def test_presets_for_other_team_sizes_use_the_middle_follower():
    assert for_followers((1.0, 2.0, 3.0), 3) == (1.0, 2.0, 3.0)
    assert for_followers((1.0, 2.0, 3.0), 5) == (2.0,) * 5
    specs = sync_env.describe_agents(
        sync_env.make_scenario("paper", graph=sync_env.graph.ring(5, pinned=[0]), initial={"q": np.zeros(2)})
    )
    bs = agents.BacksteppingController(specs)
    rbf = agents.RBFAdaptiveController(specs, preset="rl-gradient")
    assert bs.k.tolist() == [40.0] * 5 and bs.p.tolist() == [100.0] * 5
    assert rbf.k_z.tolist() == [6.0] * 5 and rbf.gamma.tolist() == [7.0] * 5


def test_a_mixed_team_steps_its_members_states():
    """The team's state holds each distinct member's; its torques are the members' own."""
    rbf, obs = batches("rbf")
    pd = agents.make_controller("pd", rbf.specs)
    team = MixedTeam(rbf.specs, [rbf, pd, rbf])
    solo = [agents.make_controller(name, rbf.specs) for name in ("rbf", "pd")]
    state = team.init_state(obs.shape[1])
    for batch in obs:
        kept = copy.deepcopy(state)
        state, tau = team.step(state, batch)
        assert same_state(kept.law[0], copy.deepcopy(kept).law[0])
        expected = [policy(batch) for policy in solo]
        np.testing.assert_array_equal(tau[:, [0, 2]], expected[0][:, [0, 2]])
        np.testing.assert_array_equal(tau[:, 1], expected[1][:, 1])
    assert rbf.state is None  # the member's own wrapper state is left alone
    np.testing.assert_array_equal(state.law[0].law.W, solo[0].state.law.W)
    signals = team.signals_of(state)["weight_norm"]
    assert np.isnan(signals[:, 1]).all()
    np.testing.assert_array_equal(signals[:, [0, 2]], solo[0].signals()["weight_norm"][:, [0, 2]])


def test_the_compile_machinery_imports_no_law():
    """sync_env.agents.kernels and sync_env.agents.layout sit under the laws: they import none of them
    (each law hands kernels its Jit), so agents has no import circle."""
    laws = {
        "sync_env.agents.backstepping",
        "sync_env.agents.errors",
        "sync_env.agents.pd",
        "sync_env.agents.rbf",
        "sync_env.agents.registry",
    }
    for module in (kernels, layout):
        tree = ast.parse(Path(module.__file__).read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not imported & laws, module.__name__
