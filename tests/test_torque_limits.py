"""Per-joint torque limits and joint position limits (issue 14, part 2).

A scenario's torque limit is one number or one per joint; every path that clips (the
general and the lean step, the compiled and the numpy backend, the vector env, the SB3
adapter, the single-agent view) clips each joint to its own bound, the action boxes are
per joint, and one number gives the same bits as that number repeated per joint. The
ur5 preset takes the URDF's efforts and joint ranges; position limits are checked
against the leader and the starts and flagged per follower when a follower leaves them.
"""

from __future__ import annotations

import gymnasium.utils.env_checker as gym_checker
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from sync_env.agents import PIDController
from sync_env.agents.residual import make_law

import sync_env
from sync_env import describe_agents, make_scenario
from sync_env.core import SyncCore
from sync_env.fronts.parallel_env import INFO_KEYS, POSITION_LIMIT_KEY, SyncParallelEnv
from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv
from sync_env.fronts.single_agent import SingleAgentEnv, TeamActions
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.reward import effort_normaliser

LIMITS = (40.0, 15.0)  # N·m, joint 1 and joint 2 of the two-link arm
BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.needs_jit)]


def _rl(**overrides):  # type: ignore[no-untyped-def]
    return make_scenario("rl", torque_limit=LIMITS, **overrides)


def _steps(core: SyncCore, taus: list[np.ndarray]) -> list:
    return [core.step(t) for t in taus]


def _assert_same_results(a, b) -> None:  # type: ignore[no-untyped-def]
    for field in ("obs", "reward", "terminated", "truncated", "torque", "clipped", "obs_clipped"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    for k in a.reward_terms:
        np.testing.assert_array_equal(a.reward_terms[k], b.reward_terms[k], err_msg=k)


# ----------------------------------------------------------------------------- scenario


def test_a_scalar_limit_stays_a_float_and_a_sequence_becomes_a_per_joint_tuple() -> None:
    assert make_scenario("rl").torque_limit == 50.0
    np.testing.assert_array_equal(make_scenario("rl").torque_limits, [50.0, 50.0])
    sc = make_scenario("rl", torque_limit=np.array([40, 15]))
    assert sc.torque_limit == LIMITS and all(type(v) is float for v in sc.torque_limit)
    np.testing.assert_array_equal(sc.torque_limits, LIMITS)
    np.testing.assert_array_equal(sc.effort_scale, LIMITS)  # the effort term's τ_s per joint
    np.testing.assert_array_equal(_rl(reward={"effort_scale": 7.0}).effort_scale, [7.0, 7.0])
    assert make_scenario("rl", torque_limit=None, reward={"effort_scale": 5.0}).torque_limits is None


@pytest.mark.parametrize(
    ("limit", "error", "match"),
    [
        ((40.0, 15.0, 10.0), ValueError, r"3 per-joint entries but two_link_arm has 2 joints"),
        ((40.0,), ValueError, r"1 per-joint entries but two_link_arm has 2 joints"),
        (
            (40.0, 0.0),
            ValueError,
            r"each entry of Scenario.torque_limit must be a finite number > 0.*joint 2",
        ),
        ((-1.0, 15.0), ValueError, r"finite number > 0 N·m or None \(unlimited\), got -1.0 at joint 1"),
        ((40.0, float("inf")), ValueError, r"finite number > 0.*got inf at joint 2"),
        ((float("nan"), 15.0), ValueError, r"finite number > 0.*got nan at joint 1"),
        ((40.0, 1e31), ValueError, r"must be in \[1e-9, 1e30\] N·m, got 1e\+31 at joint 2"),
        ((40.0, "15"), TypeError, r"torque_limit must hold numbers"),
        ("50", TypeError, r"a number \(N·m, every joint\), a sequence of per-joint numbers or None"),
        (0.0, ValueError, r"Scenario.torque_limit must be a finite number > 0 N·m or None"),
    ],
)
def test_bad_torque_limits_say_what_to_fix(limit: object, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make_scenario("rl", torque_limit=limit)


def test_the_ur5_preset_takes_the_urdfs_efforts_and_ranges() -> None:
    pytest.importorskip("pinocchio")
    from sync_env.urdf_model import URDFModel

    sc = make_scenario("ur5")
    model = URDFModel("ur5")
    assert sc.torque_limit == tuple(model.effort_limit) == (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
    np.testing.assert_array_equal(sc.position_limits, model.position_limits)
    env = SyncParallelEnv(sc)
    space = env.action_space(env.possible_agents[0])
    np.testing.assert_array_equal(space.high, np.array(sc.torque_limit, dtype=np.float32))
    np.testing.assert_array_equal(space.low, -space.high)
    assert all(s.torque_limit == sc.torque_limit for s in describe_agents(sc))


# ----------------------------------------------------------------------------- the clip


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("neighbour_obs", ["padded", "aggregated"])
def test_one_limit_and_the_same_limit_per_joint_give_the_same_bits(backend: str, neighbour_obs: str) -> None:
    rng = np.random.default_rng(5)
    taus = [rng.uniform(-80, 80, (3, 3, 2)) for _ in range(30)]  # many clipped
    one, each = (
        SyncCore(make_scenario("rl", torque_limit=limit, neighbour_obs=neighbour_obs), 3, backend=backend)
        for limit in (50.0, (50.0, 50.0))
    )
    for core in (one, each):
        core.reset(seed=2)
    for a, b in zip(_steps(one, taus), _steps(each, taus), strict=True):
        _assert_same_results(a, b)
    np.testing.assert_array_equal(one.q, each.q)
    np.testing.assert_array_equal(one.qd, each.qd)


def test_one_limit_and_the_same_limit_per_joint_give_the_same_infos() -> None:
    envs = [SyncParallelEnv("paper", torque_limit=limit) for limit in (20.0, (20.0, 20.0))]
    outs = [env.reset(seed=1) for env in envs]
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = {a: rng.uniform(-40, 40, 2).astype(np.float32) for a in envs[0].possible_agents}
        outs = [env.step(actions) for env in envs]
        for agent in envs[0].possible_agents:
            x, y = outs[0][4][agent], outs[1][4][agent]
            assert tuple(x) == tuple(y) == INFO_KEYS
            for key in INFO_KEYS:
                np.testing.assert_array_equal(x[key], y[key], err_msg=key)
            np.testing.assert_array_equal(outs[0][0][agent], outs[1][0][agent])
            assert outs[0][1][agent] == outs[1][1][agent]


@pytest.mark.parametrize("backend", BACKENDS)
def test_each_joint_is_clipped_to_its_own_limit(backend: str) -> None:
    core = SyncCore(_rl(), 2, backend=backend)
    core.reset(seed=0)
    tau = np.array([[[30.0, 30.0], [-50.0, 10.0], [39.0, -14.0]], [[41.0, -16.0], [0.0, 0.0], [-45.0, 15.0]]])
    res = core.step(tau)
    want = np.clip(tau, -np.array(LIMITS), np.array(LIMITS))
    np.testing.assert_array_equal(res.torque, want)
    np.testing.assert_array_equal(res.clipped, [[True, True, False], [True, False, True]])


@pytest.mark.needs_jit
def test_the_compiled_step_clips_per_joint_with_the_numpy_steps_bits() -> None:
    rng = np.random.default_rng(9)
    lean, general = SyncCore(_rl(), 2), SyncCore(_rl(), 2, backend="numpy")
    for core in (lean, general):
        core.reset(seed=4)
    for _ in range(25):
        tau = rng.uniform(-60, 60, (2, 3, 2))
        a, b = lean.step_checked(tau), general.step_checked(tau)
        _assert_same_results(a, b)
        assert np.all(np.abs(a.torque) <= np.array(LIMITS))
    assert lean.plan.names["advance"] == "fused two-link kernel"


@pytest.mark.needs_jit
def test_the_planar_kernel_clips_per_joint_as_numpy_does() -> None:
    limits = (5.0, 4.0, 3.0, 2.0)
    sc = make_scenario("planar10").replace(
        robots=(sync_env.planar_arm.PlanarArmParams.uniform(4, mass=1.0, length=0.25, armature=0.05),),
        model=sync_env.planar_arm.PlanarArm(4),
        leader=sync_env.leader.SinusoidLeader(
            amplitude=(0.3,) * 4, frequency=(0.2,) * 4, phase=(0.0,) * 4, offset=(0.0,) * 4
        ),
        initial={"q": np.full(4, 0.0), "qd": np.zeros(4)},
        torque_limit=limits,
        horizon=0.05,
    )
    rng = np.random.default_rng(1)
    taus = [rng.uniform(-8, 8, (1, 4, 4)) for _ in range(10)]
    cores = [SyncCore(sc, 1, backend=b) for b in ("numba", "numpy")]
    for core in cores:
        core.reset(seed=0)
    for a, b in zip(*(_steps(c, taus) for c in cores), strict=True):
        np.testing.assert_array_equal(a.torque, b.torque)
        np.testing.assert_array_equal(a.clipped, b.clipped)
        assert np.all(np.abs(a.torque) <= np.array(limits)) and a.clipped.any()
    np.testing.assert_allclose(cores[0].q, cores[1].q, rtol=0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    limits=st.tuples(st.floats(0.5, 100.0), st.floats(0.5, 100.0)),
    tau=st.lists(st.floats(-200.0, 200.0), min_size=6, max_size=6),
)
def test_applied_torques_lie_within_each_joints_limit_and_the_flag_says_when_one_was_clipped(
    limits: tuple[float, float], tau: list[float]
) -> None:
    core = SyncCore(make_scenario("paper", torque_limit=limits), 1)
    core.reset(seed=0)
    command = np.array(tau).reshape(1, 3, 2)
    res = core.step(command)
    bound = np.array(limits)
    assert np.all(np.abs(res.torque) <= bound)
    np.testing.assert_array_equal(res.torque, np.clip(command, -bound, bound))
    np.testing.assert_array_equal(res.clipped, np.any(np.abs(command) > bound, axis=-1))


def test_the_vector_env_clips_per_joint() -> None:
    env = SyncVectorEnv(_rl(), num_envs=2)
    env.reset(seed=0)
    assert env.single_action_space.high.tolist() == list(LIMITS)
    _, _, _, _, info = env.step(np.full((2, 3, 2), 30.0))
    np.testing.assert_array_equal(info["torque"][..., 0], 30.0)
    np.testing.assert_array_equal(info["torque"][..., 1], 15.0)
    assert info["torque_clipped"].all()


def test_team_actions_scale_each_joint_to_its_limit() -> None:
    team = TeamActions(3, 2, LIMITS, learned=(0, 1, 2))
    tau = team(np.zeros((2, 3, 1)), np.tile([0.5, -1.0], (2, 3, 1)))
    np.testing.assert_array_equal(tau[..., 0], 20.0)
    np.testing.assert_array_equal(tau[..., 1], -15.0)
    with pytest.raises(ValueError, match=r"one number or 2 \(one per joint\)"):
        TeamActions(3, 2, (1.0, 2.0, 3.0), learned=(0, 1, 2))
    with pytest.raises(ValueError, match=r"finite and > 0 N·m on every joint"):
        TeamActions(3, 2, (1.0, -2.0), learned=(0, 1, 2))


def test_the_sb3_adapter_applies_the_per_joint_clip(monkeypatch: pytest.MonkeyPatch) -> None:
    law = make_law("backstepping", describe_agents(_rl()), scenario="rl")
    adapter = SyncSB3VecEnv(_rl(), num_envs=2, learned=(1,), scripted=law)
    adapter.reset()
    seen = []
    step = adapter.core.step
    monkeypatch.setattr(adapter.core, "step", lambda tau: seen.append(r := step(tau)) or r)
    adapter.step_async(np.tile(np.array([1.0, 1.0], dtype=np.float32), (2, 1)))
    adapter.step_wait()
    (res,) = seen
    np.testing.assert_array_equal(res.torque[:, 1], np.tile(LIMITS, (2, 1)))  # learned: ±τ_max,k
    assert np.all(np.abs(res.torque) <= np.array(LIMITS))


# ----------------------------------------------------------------------------- checkers


def test_per_joint_spaces_pass_pettingzoos_parallel_api_test() -> None:
    env = sync_env.parallel_env("rl", torque_limit=LIMITS, max_cycles=60)
    parallel_api_test(env, num_cycles=60)
    space = env.action_space(env.possible_agents[0])
    assert space.high.tolist() == list(LIMITS) and space.low.tolist() == [-40.0, -15.0]


def test_the_ur5_env_passes_the_parallel_api_test_with_its_per_joint_box_and_limit_flag() -> None:
    pytest.importorskip("pinocchio")
    env = sync_env.parallel_env("ur5", max_cycles=20)
    parallel_api_test(env, num_cycles=20)
    _, infos = env.reset(seed=0)
    assert list(infos["follower_1"]) == [*INFO_KEYS, POSITION_LIMIT_KEY]
    assert env.action_space("follower_1").high.tolist() == [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]


def test_per_joint_spaces_pass_gymnasium_and_sb3_checkers() -> None:
    sc = _rl()
    law = make_law("backstepping", describe_agents(sc), scenario="rl")
    gym_checker.check_env(SingleAgentEnv(sc, follower=1, scripted=law), skip_render_check=True)
    # warnings are errors (pyproject), so SB3's checker must have nothing to say
    sb3_check_env(SingleAgentEnv(sc, follower=0, scripted=law))
    env = SingleAgentEnv(sc, follower=0, scripted=law)
    env.reset(seed=0)
    info = env.step(np.array([1.0, 1.0], dtype=np.float32))[4]
    np.testing.assert_array_equal(info["torque"], LIMITS)


# ----------------------------------------------------------------------------- laws and reward


def test_pid_anti_windup_reads_each_joints_limit() -> None:
    pid = PIDController(describe_agents(_rl()), preset="rl")
    np.testing.assert_array_equal(pid.torque_limit, np.tile(LIMITS, (3, 1)))


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_effort_term_scales_each_joint_by_its_own_limit(backend: str) -> None:
    sc = _rl(reward={"tracking": 0.0, "sync": 0.0, "effort": 1.0})
    core = SyncCore(sc, 1, backend=backend)
    core.reset(seed=0)
    q = core.q.copy()
    g = sc.model.gravity(q, core.plant_params)
    extra = np.array([[[4.0, 3.0], [8.0, -1.5], [-2.0, 6.0]]])  # beyond the static load, N·m
    res = core.step(g + extra)
    want = -np.minimum(((extra / np.array(LIMITS)) ** 2).sum(-1) / 2, 1.0)
    np.testing.assert_allclose(res.reward_terms["effort"], want, rtol=1e-12)


def test_the_effort_normaliser_is_exact_for_one_scale() -> None:
    norm, ratio = effort_normaliser(np.array([50.0, 50.0]))
    assert norm == 2 * 50.0 * 50.0 and ratio.tolist() == [1.0, 1.0]
    norm, ratio = effort_normaliser(np.array(LIMITS))
    assert norm == 2 * 40.0 * 40.0 and ratio.tolist() == [1.0, 40.0 / 15.0]


# ----------------------------------------------------------------------------- position limits


def test_position_limits_are_checked_against_the_starts_and_the_leader() -> None:
    inside = np.array([[-1.0, -1.0], [1.0, 1.0]])
    sc = make_scenario("rl", position_limits=inside)
    assert sc.position_limits.flags.writeable is False
    with pytest.raises(
        ValueError, match=r"follower 1's initial joint 1 can start at -0.5 to 0.5 rad.*\[-0.4, 1\]"
    ):
        make_scenario("rl", position_limits=[[-0.4, -1.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match=r"the leader's joint 2 spans \[-0.\d+, 0.\d+\] rad.*keep it inside"):
        make_scenario("rl", initial={"q_spread": 0.1, "qd_spread": 0.0}, position_limits=[[-1, -0.3], [1, 1]])
    with pytest.raises(ValueError, match=r"shape \(2, 2\) \(lower, upper per joint, rad\), got \(2, 3\)"):
        make_scenario("rl", position_limits=np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"lower < upper on every joint"):
        make_scenario("rl", position_limits=[[-1.0, 1.0], [1.0, 1.0]])


def test_a_follower_outside_its_position_limits_is_flagged_in_info() -> None:
    limits = np.array([[-1.5, -1.5], [1.5, 1.5]])
    env = SyncParallelEnv("rl", position_limits=limits)
    _, infos = env.reset(seed=0)
    assert all(info[POSITION_LIMIT_KEY] is False for info in infos.values())
    assert list(infos["follower_1"]) == [*INFO_KEYS, POSITION_LIMIT_KEY]
    push = {a: np.array([50.0, 50.0], dtype=np.float32) for a in env.possible_agents}
    push["follower_2"] = np.array([0.0, 0.0], dtype=np.float32)
    flagged = {a: False for a in env.possible_agents}
    while env.agents and not flagged["follower_1"]:
        _, _, _, _, infos = env.step(push)
        for a, info in infos.items():
            q = env.core.q[0, env.possible_agents.index(a)]
            assert info[POSITION_LIMIT_KEY] == bool(np.any((q < limits[0]) | (q > limits[1])))
            flagged[a] |= info[POSITION_LIMIT_KEY]
    assert flagged["follower_1"]  # driven at the full torque, it swings past 1.5 rad
    vec = SyncVectorEnv(make_scenario("rl", position_limits=limits), num_envs=2)
    vec.reset(seed=0)
    assert vec.step(np.zeros((2, 3, 2)))[4]["outside_position_limits"].shape == (2, 3)
    assert POSITION_LIMIT_KEY not in SyncParallelEnv("rl").reset(seed=0)[1]["follower_1"]  # none: no key


@pytest.mark.needs_jit
@pytest.mark.parametrize("neighbour_obs", ["padded", "aggregated"])
def test_per_joint_limits_give_the_same_bits_on_both_backends(neighbour_obs: str) -> None:
    rng = np.random.default_rng(7)
    taus = [rng.uniform(-60, 60, (2, 3, 2)) for _ in range(30)]
    cores = [SyncCore(_rl(neighbour_obs=neighbour_obs), 2, backend=b) for b in ("numba", "numpy")]
    for core in cores:
        core.reset(seed=1)
    for a, b in zip(*(_steps(c, taus) for c in cores), strict=True):
        _assert_same_results(a, b)
        assert a.clipped.any()
