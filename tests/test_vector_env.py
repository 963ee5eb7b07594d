"""The batched vector env and the speed work under it.

- the vector env against the PettingZoo ParallelEnv, step for step;
- per-env autoreset through a mask, with the final observation kept;
- seeding: one seed, a reproducible batch whose envs differ;
- one implementation of the physics: the elementwise two-link RK4 equals the generic
  ``rk4_zoh``, and the numba kernels equal the numpy path bit for bit;
- the JIT is optional: disabled or missing, the core falls back to numpy.
"""

from __future__ import annotations

import importlib.util
import pickle
import sys
from typing import Any

import numpy as np
import pytest

from sync_env import SyncCore, SyncParallelEnv, TwoLinkParams, graph, kernels, make_scenario
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.integrator import rk4_two_link, rk4_zoh
from sync_env.perturbations import StepDisturbance
from sync_env.reward import REWARD_TERMS
from sync_env.robot import TWO_LINK_ARM
from sync_env.topology import TopologySchedule


def _short_rl(**overrides: Any) -> Any:
    """The "rl" preset (random starts, 50 N·m limit) with 30-step episodes."""
    return make_scenario("rl", horizon=0.3, **overrides)


# ----------------------------------------------------------------------------- one physics


def test_elementwise_rk4_equals_rk4_zoh_bit_for_bit(rng: np.random.Generator) -> None:
    B, m = 5, 3
    q, qd = rng.uniform(-2, 2, (B, m, 2)), rng.uniform(-3, 3, (B, m, 2))
    tau = rng.uniform(-60, 60, (B, m, 2))
    robots = (TwoLinkParams(), TwoLinkParams(m1=1.5, l2=0.6), TwoLinkParams(m2=0.5, l1=1.2))
    per_env = np.stack([TWO_LINK_ARM.stack_params(robots) * rng.uniform(0.8, 1.2) for _ in range(B)])
    for params in (TWO_LINK_ARM.stack_params(robots), per_env):
        for substeps in (1, 10):
            ref = rk4_zoh(TWO_LINK_ARM, q, qd, tau, params, 0.01, substeps)
            # the compiled backend's scalar RK4, run un-compiled on component arrays
            p = [params[..., k] for k in range(5)]
            got = rk4_two_link(
                q[..., 0],
                q[..., 1],
                qd[..., 0],
                qd[..., 1],
                tau[..., 0],
                tau[..., 1],
                *p,
                0.01 / substeps,
                substeps,
            )
            np.testing.assert_array_equal(np.stack(got[:2], -1), ref[0])
            np.testing.assert_array_equal(np.stack(got[2:], -1), ref[1])


def _scenarios() -> dict[str, Any]:
    topo = TopologySchedule(((0.05, graph.ring(3)), (0.12, graph.line(3))))
    return {
        "paper": make_scenario("paper", torque_limit=20.0, initial={"q_spread": 0.2}),
        "rl": make_scenario("rl"),
        "random_graph": make_scenario("rl", graph=graph.random_connected(30, seed=1, average_degree=6.0)),
        "mismatch": make_scenario("rl", mismatch={"mass": 0.2, "length": 0.1, "random": True}),
        "topology": make_scenario("rl", topology=topo),
        "friction_unlimited": make_scenario(
            "rl", friction={"coefficient": (0.3, 0.2)}, torque_limit=None, reward={"effort_scale": 50.0}
        ),
        "unlimited": make_scenario("rl", torque_limit=None, reward={"effort_scale": 50.0}),
        "disturbed": make_scenario("rl", disturbances=(StepDisturbance(magnitude=(2.0, -1.0), start=0.05),)),
    }


@pytest.mark.needs_jit
@pytest.mark.parametrize("name", list(_scenarios()))
def test_numba_kernels_equal_the_numpy_path(name: str, rng: np.random.Generator) -> None:
    """Every output of a step, over 25 steps with torques beyond the limit, bit for bit."""
    scenario = _scenarios()[name]
    B = 4
    fast = SyncCore(scenario, num_envs=B, backend="numba")
    slow = SyncCore(scenario, num_envs=B, backend="numpy")
    assert (fast.backend, slow.backend) == ("numba", "numpy")
    np.testing.assert_array_equal(fast.reset(seed=2), slow.reset(seed=2))
    m, n = fast.m, fast.n
    for _ in range(25):
        tau = rng.uniform(-80, 80, (B, m, n))
        a, b = fast.step(tau), slow.step(tau)
        np.testing.assert_array_equal(fast.q, slow.q)
        np.testing.assert_array_equal(fast.qd, slow.qd)
        assert a.obs.dtype == b.obs.dtype == np.float32
        assert_same_observations(fast.layout, a.obs, b.obs)
        assert_same_rewards(a, b)
        for field in ("terminated", "truncated", "torque", "clipped", "obs_clipped"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert np.abs(fast.q).max() > 0.1  # the arms moved


@pytest.mark.needs_jit
@pytest.mark.parametrize(
    ("B", "m", "overrides"),
    [
        (200, 3, {}),  # 600 arms: blocks of 240 (whole followers and vectors) and a remainder
        (9, 33, {}),  # lcm(33, 8) > ARM_BLOCK: blocks of 256 arms across followers
        (70, 3, {"mismatch": {"mass": 0.2, "random": True}}),  # parameters per env
        (40, 5, {"disturbances": (StepDisturbance(magnitude=(2.0, -1.0), start=0.0),)}),
    ],
)
def test_the_advance_and_reward_kernels_equal_numpy_across_their_blocks(
    B: int, m: int, overrides: dict[str, Any], rng: np.random.Generator
) -> None:
    """Batches of several blocks (ARM_BLOCK) and a partial last one, with shared or
    per-env parameters: state, clipping, divergence and rewards bit for bit, envs diverging."""
    sc = make_scenario(
        "rl",
        graph=graph.ring(m),
        initial={"q_spread": 0.5, "qd_spread": 1.0},
        torque_limit=300.0,
        **overrides,
    )
    fast = SyncCore(sc, num_envs=B, backend="numba")
    slow = SyncCore(sc, num_envs=B, backend="numpy")
    fast.reset(seed=5), slow.reset(seed=5)
    diverged = 0
    for _ in range(12):
        tau = rng.uniform(-400, 400, (B, m, 2))  # beyond the limit; strong enough to diverge
        a, b = fast.step(tau), slow.step(tau)
        np.testing.assert_array_equal(fast.q, slow.q)
        np.testing.assert_array_equal(fast.qd, slow.qd)
        for field in ("terminated", "torque", "clipped"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        assert_same_rewards(a, b)  # the reward kernel's blocks too
        diverged += int(a.terminated.sum())
    assert diverged > 0  # the divergence check is exercised


# The symlog features and the log-shaped reward terms use sync_env.fastmath.log1p, the
# same operations on both backends (numpy's log1p and libm's differ in the last bit for
# about 1% of arguments), so both paths agree bit for bit.


def assert_same_observations(layout: Any, a: np.ndarray, b: np.ndarray) -> None:
    """Bit for bit, field by field."""
    for name in layout.names:
        np.testing.assert_array_equal(layout.get(a, name), layout.get(b, name), err_msg=name)


def assert_same_rewards(a: Any, b: Any) -> None:
    """Every reward term and the reward, bit for bit."""
    for key in REWARD_TERMS:
        np.testing.assert_array_equal(a.reward_terms[key], b.reward_terms[key], err_msg=key)
    np.testing.assert_array_equal(a.reward, b.reward)


@pytest.mark.needs_jit
def test_numba_kernels_write_float64_observations_too(rng: np.random.Generator) -> None:
    scenario = make_scenario("rl")
    fast = SyncCore(scenario, num_envs=2, obs_dtype=np.float64, backend="numba")
    slow = SyncCore(scenario, num_envs=2, obs_dtype=np.float64, backend="numpy")
    np.testing.assert_array_equal(fast.reset(seed=1), slow.reset(seed=1))
    for _ in range(5):
        tau = rng.uniform(-50, 50, (2, 3, 2))
        a, b = fast.step(tau), slow.step(tau)
        assert a.obs.dtype == np.float64
        assert_same_observations(fast.layout, a.obs, b.obs)


@pytest.mark.needs_jit
def test_a_diverging_env_is_reported_alike_by_both_backends() -> None:
    scenario = make_scenario("rl", torque_limit=None, reward={"effort_scale": 50.0})
    fast = SyncCore(scenario, num_envs=3, backend="numba")
    slow = SyncCore(scenario, num_envs=3, backend="numpy")
    fast.reset(seed=4)
    slow.reset(seed=4)
    tau = np.zeros((3, 3, 2))
    tau[1] = 1e4  # N·m: env 1 runs away
    for _ in range(30):
        a, b = fast.step(tau), slow.step(tau)
        assert_same_observations(fast.layout, a.obs, b.obs)
        assert_same_rewards(a, b)
        for field in ("terminated", "truncated", "torque", "clipped", "obs_clipped"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        np.testing.assert_array_equal(fast.q, slow.q)
        if a.terminated.any():
            break
    np.testing.assert_array_equal(a.terminated, [False, True, False])
    assert a.obs_clipped[1] and np.all(np.isfinite(a.obs))


@pytest.mark.needs_jit
def test_numba_divergence_check_equals_numpy() -> None:
    """NaN, inf and values just over either bound count as diverged in both paths."""
    fast = SyncCore(make_scenario("rl"), num_envs=6, backend="numba")
    slow = SyncCore(make_scenario("rl"), num_envs=6, backend="numpy")
    for core in (fast, slow):
        core.reset(seed=0)
        core.q[1, 0, 0] = np.nan
        core.qd[2, 2, 1] = -np.inf
        core.qd[3, 1, 0] = np.nextafter(core.scenario.speed_bound, np.inf)
        core.q[4, 2, 1] = -np.nextafter(core.position_bound, np.inf)
        core.qd[5, 0, 0] = core.scenario.speed_bound  # on the bound: not diverged
    expected = [False, True, True, True, True, False]
    np.testing.assert_array_equal(fast._diverged(), expected)
    np.testing.assert_array_equal(slow._diverged(), expected)


def test_a_pickled_core_rebinds_its_kernels_and_steps_identically(rng: np.random.Generator) -> None:
    core = SyncCore(make_scenario("rl"), num_envs=2)
    core.reset(seed=0)
    twin = pickle.loads(pickle.dumps(core))
    assert twin.backend == core.backend
    for _ in range(5):
        tau = rng.uniform(-60, 60, (2, 3, 2))
        np.testing.assert_array_equal(core.step(tau).obs, twin.step(tau).obs)


def test_jit_can_be_disabled(monkeypatch: pytest.MonkeyPatch) -> None:
    for variable in (kernels.DISABLE_ENV, "NUMBA_DISABLE_JIT"):
        monkeypatch.setenv(variable, "1")
        assert variable in (kernels.jit_unavailable_reason() or "")
        assert SyncCore(make_scenario("paper")).backend == "numpy"
        with pytest.raises(RuntimeError, match=variable):
            SyncCore(make_scenario("paper"), backend="numba")
        env = SyncParallelEnv("paper")
        env.reset(seed=0)
        obs, *_ = env.step({a: np.ones(2) for a in env.possible_agents})
        assert env.core.backend == "numpy" and np.all(np.isfinite(obs["follower_1"]))
        monkeypatch.delenv(variable)
    with pytest.raises(ValueError, match="backend must be"):
        SyncCore(make_scenario("paper"), backend="cuda")


def test_missing_numba_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(kernels.DISABLE_ENV, raising=False)
    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba now raises ImportError
    assert "pip install numba" in (kernels.jit_unavailable_reason() or "")


def test_kernel_cache_is_keyed_on_every_inlined_source(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Any
) -> None:
    """A cached kernel must never outlive an edit of the dynamics it compiled in."""
    modules = {m.__name__ for m in kernels._INLINED_MODULES}
    for fn in kernels._INLINED_FUNCTIONS:
        assert fn.__module__ in modules, (
            f"{fn.__qualname__} is compiled in but its file does not key the cache"
        )
    source = tmp_path / "dynamics.py"
    source.write_text("A = 1\n")
    spec = importlib.util.spec_from_file_location("dynamics", source)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    monkeypatch.setattr(kernels, "_INLINED_MODULES", (module,))
    before = kernels.sources_digest()
    source.write_text("A = 2\n")
    assert kernels.sources_digest() != before
    if kernels.jit_unavailable_reason() is None:
        monkeypatch.undo()
        compiled = kernels.load()
        assert compiled is not None
        if compiled.cache == "disk":
            stamp = compiled.advance_two_link._cache._impl.locator.get_source_stamp()
            assert stamp == kernels.sources_digest()


# ----------------------------------------------------------------------------- vector env


def _parallel_step(env: SyncParallelEnv, tau: np.ndarray) -> tuple:
    return env.step({a: tau[i] for i, a in enumerate(env.possible_agents)})


def test_one_env_matches_the_parallel_env_step_for_step_through_autoresets(rng: np.random.Generator) -> None:
    """Same seed, same actions: identical observations, rewards, ends and infos, also
    across the autoresets (the vector env) and resets (the ParallelEnv) of 3 episodes."""
    scenario = _short_rl()
    vec, par = SyncVectorEnv(scenario, num_envs=1), SyncParallelEnv(scenario)
    obs_v, _ = vec.reset(seed=11)
    obs_p, _ = par.reset(seed=11)
    agents = par.possible_agents
    episodes = 0
    for _ in range(3 * scenario.max_steps):
        np.testing.assert_array_equal(obs_v[0], np.stack([obs_p[a] for a in agents]))
        np.testing.assert_array_equal(vec.state()[0], par.state())
        tau = rng.uniform(-60, 60, (1, 3, 2))
        obs_v, rew_v, term_v, trunc_v, info_v = vec.step(tau)
        obs_p, rew_p, term_p, trunc_p, info_p = _parallel_step(par, tau[0])
        np.testing.assert_array_equal(rew_v[0], [rew_p[a] for a in agents])
        np.testing.assert_array_equal(term_v[0], [term_p[a] for a in agents])
        np.testing.assert_array_equal(trunc_v[0], [trunc_p[a] for a in agents])
        for i, a in enumerate(agents):
            np.testing.assert_array_equal(info_v["torque"][0, i], info_p[a]["torque"])
            assert info_v["torque_clipped"][0, i] == info_p[a]["torque_clipped"]
            for key in REWARD_TERMS:
                assert info_v["reward_terms"][key][0, i] == info_p[a][f"reward_{key}"]
        if info_v["done"][0]:
            episodes += 1
            np.testing.assert_array_equal(info_v["final_obs"][0], np.stack([obs_p[a] for a in agents]))
            assert not par.agents
            obs_p, _ = par.reset()  # continues the seeded generator, as the autoreset does
    assert episodes == 3


def test_each_env_of_a_batch_matches_a_parallel_env_from_its_start(rng: np.random.Generator) -> None:
    B = 4
    vec = SyncVectorEnv("rl", num_envs=B)
    vec.reset(seed=5)
    singles = [SyncParallelEnv("rl") for _ in range(B)]
    for b, env in enumerate(singles):
        env.reset(options={"q": vec.core.q[b], "qd": vec.core.qd[b]})
    for _ in range(40):
        tau = rng.uniform(-60, 60, (B, 3, 2))
        obs, rew, *_ = vec.step(tau)
        for b, env in enumerate(singles):
            obs_b, rew_b, *_ = _parallel_step(env, tau[b])
            np.testing.assert_array_equal(obs[b], np.stack([obs_b[a] for a in env.possible_agents]))
            np.testing.assert_array_equal(rew[b], list(rew_b.values()))


def test_autoreset_resets_only_the_done_envs_and_keeps_their_final_obs() -> None:
    scenario = make_scenario(
        "rl", torque_limit=None, reward={"effort_scale": 50.0}
    )  # unlimited: env 1 can be driven to diverge
    auto, manual = SyncVectorEnv(scenario, num_envs=3), SyncVectorEnv(scenario, num_envs=3, autoreset=False)
    auto.reset(seed=1)
    manual.reset(seed=1)
    tau = np.zeros((3, 3, 2))
    tau[1] = 1e4  # N·m: env 1 runs away past the 50 rad/s speed bound within a few steps
    step = 0
    while step < 50:
        step += 1
        obs, _, term, trunc, info = auto.step(tau)
        obs_m, *_ = manual.step(tau)
        if info["done"].any():
            break
    np.testing.assert_array_equal(info["done"], [False, True, False])
    np.testing.assert_array_equal(info["diverged"], [False, True, False])
    assert term[1].all() and not term[[0, 2]].any() and not trunc.any()
    assert term.shape == trunc.shape == (3, 3)
    np.testing.assert_array_equal(info["final_obs"][1], obs_m[1])  # the terminal observation
    assert np.all(np.isfinite(info["final_obs"][1]))
    np.testing.assert_array_equal(obs[[0, 2]], obs_m[[0, 2]])  # the others run on untouched
    np.testing.assert_array_equal(auto.core.steps, [step, 0, step])
    np.testing.assert_array_equal(obs[1], auto.core.observe()[1])  # a fresh start at t = 0
    assert np.abs(auto.core.qd[1]).max() <= scenario.initial.qd_spread
    np.testing.assert_array_equal(info["final_state"][1], manual.state()[1])


def test_one_seed_gives_a_reproducible_batch_whose_envs_differ(rng: np.random.Generator) -> None:
    a, b = SyncVectorEnv("rl", num_envs=4), SyncVectorEnv("rl", num_envs=4)
    obs_a, _ = a.reset(seed=3)
    obs_b, _ = b.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    starts = a.core.q.reshape(4, -1)
    assert len({tuple(row) for row in starts}) == 4  # every env drew its own start
    tau = rng.uniform(-50, 50, (4, 3, 2))
    np.testing.assert_array_equal(a.step(tau)[0], b.step(tau)[0])
    other, _ = SyncVectorEnv("rl", num_envs=4).reset(seed=4)
    assert not np.array_equal(other, obs_a)


def test_infos_are_arrays_with_a_leading_env_axis() -> None:
    B = 3
    vec = SyncVectorEnv("paper", num_envs=B)
    obs, info0 = vec.reset(seed=0)
    assert obs.shape == (B, 3, vec.layout.dim) and obs.dtype == np.float32
    assert info0["t"].shape == (B,)
    obs, rew, term, trunc, info = vec.step(np.ones((B, 3, 2)))
    assert rew.shape == term.shape == trunc.shape == (B, 3)
    assert info["torque"].shape == (B, 3, 2)
    assert info["torque_clipped"].shape == (B, 3) and info["torque_clipped"].dtype == np.bool_
    for key in ("t", "diverged", "obs_clipped", "done"):
        assert isinstance(info[key], np.ndarray) and info[key].shape == (B,), key
    assert set(info["reward_terms"]) == set(REWARD_TERMS)
    assert "final_obs" not in info  # nothing ended
    np.testing.assert_allclose(info["t"], 1e-3)


def test_reset_mask_and_bad_input() -> None:
    vec = SyncVectorEnv("rl", num_envs=3)
    vec.reset(seed=0)
    vec.step(np.zeros((3, 3, 2)))
    before = vec.core.q.copy()
    vec.reset(options={"mask": np.array([False, True, False])})
    np.testing.assert_array_equal(vec.core.steps, [1, 0, 1])
    np.testing.assert_array_equal(vec.core.q[[0, 2]], before[[0, 2]])
    with pytest.raises(ValueError, match=r"reset mask must have shape \(3,\)"):
        vec.reset(options={"mask": [True, False]})
    with pytest.raises(ValueError, match=r"torque batch must have shape \(3, 3, 2\)"):
        vec.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="not finite"):
        vec.step(np.full((3, 3, 2), np.nan))
    np.testing.assert_array_equal(vec.core.steps, [1, 0, 1])  # bad actions left the state alone


def test_vector_env_refuses_an_integer_reset_mask_and_stepping_past_an_episode_end() -> None:
    vec = SyncVectorEnv("rl", num_envs=3, autoreset=False, horizon=0.02)  # 2 control steps
    vec.reset(seed=0)
    with pytest.raises(TypeError, match="reset mask must be booleans"):
        vec.reset(options={"mask": np.array([0, 2])})  # indices, not a mask
    tau = np.zeros((3, 3, 2))
    vec.step(tau)
    _, _, _, truncated, _ = vec.step(tau)
    assert truncated.all()
    with pytest.raises(RuntimeError, match=r"envs \[0, 1, 2\] have ended their episodes"):
        vec.step(tau)
    vec.reset(options={"mask": np.array([True, True, True])})
    vec.step(tau)  # a fresh episode steps again
