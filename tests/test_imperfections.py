"""The imperfection options: noise, delay, loss, disturbances, friction, mismatch,
switching topology. Each test drives the core open-loop with the same torques in a
perfect and an imperfect scenario, so any difference is the option's doing."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import rollout, run_steps

from sync_env import graph
from sync_env.core import SyncCore
from sync_env.fronts.parallel_env import SyncParallelEnv
from sync_env.leader import PointToPointLeader, SinusoidLeader
from sync_env.options import CommDelay, MeasurementNoise, PacketLoss
from sync_env.perturbations import (
    ImpulseDisturbance,
    ModelMismatch,
    NoiseDisturbance,
    SinusoidDisturbance,
    StepDisturbance,
    ViscousFriction,
    disturbance_torque,
)
from sync_env.robot import TwoLinkParams
from sync_env.scenario import InitialState, make_scenario
from sync_env.spec import describe_agents
from sync_env.tables import observation_layout
from sync_env.topology import TopologySchedule

STEPS = 40


def torques(B: int, m: int, steps: int = STEPS, seed: int = 1) -> np.ndarray:
    """A fixed open-loop torque sequence (steps, B, m, 2), N·m, big enough to move the arms."""
    return np.random.default_rng(seed).uniform(-20.0, 20.0, (steps, B, m, 2))


def record(scenario, B: int = 2, seed: int = 0, steps: int = STEPS):  # type: ignore[no-untyped-def]
    """Under the open-loop :func:`torques`: the core, observations (steps + 1, B, m,
    dim) and true states (steps + 1, B, m, 2) x 2."""
    core = SyncCore(scenario, num_envs=B, obs_dtype=np.float64)
    obs = [core.reset(seed=seed).copy()]
    qs, qds = [core.q.copy()], [core.qd.copy()]
    sequence = iter(torques(B, core.m, steps))
    for res in rollout(core, steps, lambda _: next(sequence)):
        obs.append(res.obs.copy())
        qs.append(core.q.copy())
        qds.append(core.qd.copy())
    return core, np.array(obs), np.array(qs), np.array(qds)


def paper(**kw):  # type: ignore[no-untyped-def]
    # a random start, so that every env differs and the generator is in use
    return make_scenario("paper", initial=InitialState(q_spread=0.3, qd_spread=0.3), horizon=1.0, **kw)


# ----------------------------------------------------------------------------- all off


def test_explicit_off_options_are_bit_identical_to_defaults() -> None:
    base = paper()
    off = paper(
        noise=MeasurementNoise(0.0, 0.0, 0.0, 0.0),
        delay=CommDelay(steps=0),
        loss=PacketLoss(probability=0.0),
        disturbances=(),
        friction=ViscousFriction(0.0),
        mismatch=ModelMismatch(mass=0.0, length=0.0),
    )
    core, obs_a, q_a, _ = record(base)
    core_off, obs_b, q_b, _ = record(off)
    assert core_off.channel is None and core_off.plant_model is core_off.model
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(q_a, q_b)
    assert core.layout == core_off.layout


# ----------------------------------------------------------------------------- noise


def test_zero_noise_on_a_field_leaves_it_bit_identical_and_noise_has_its_std() -> None:
    _, obs_true, _, _ = record(paper())
    core, obs, _, _ = record(paper(noise=MeasurementNoise(nbr_q=0.01, nbr_qd=0.0, own_qd=0.2)))
    get = core.layout.get
    for name in ("own_q", "leader_q", "leader_qd", "leader_qdd", "nbr_weight", "nbr_mask"):
        np.testing.assert_array_equal(get(obs, name), get(obs_true, name), err_msg=name)
    real = core.nbr_mask.astype(bool)  # (m, K): padding slots stay exactly 0
    np.testing.assert_array_equal(get(obs, "nbr_qd")[..., real, :], get(obs_true, "nbr_qd")[..., real, :])
    assert np.all(get(obs, "nbr_q")[..., ~real, :] == 0.0)
    nbr_err = (get(obs, "nbr_q") - get(obs_true, "nbr_q"))[..., real, :]
    own_err = get(obs, "own_qd") - get(obs_true, "own_qd")
    assert nbr_err.std() == pytest.approx(0.01, rel=0.1)
    assert own_err.std() == pytest.approx(0.2, rel=0.1)
    assert abs(nbr_err.mean()) < 0.002 and abs(own_err.mean()) < 0.04


def test_noise_is_reproducible_with_the_seed_and_does_not_touch_the_plant() -> None:
    noisy = paper(noise=MeasurementNoise(own_q=0.05, nbr_q=0.05))
    _, obs_a, q_a, _ = record(noisy, seed=3)
    _, obs_b, q_b, _ = record(noisy, seed=3)
    _, obs_c, _, _ = record(noisy, seed=4)
    _, _, q_true, _ = record(paper(), seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert not np.array_equal(obs_a[1:], obs_c[1:])
    # open loop: the noise only reaches the observations, never the plant
    np.testing.assert_array_equal(q_a, q_true)
    np.testing.assert_array_equal(q_b, q_true)


# ----------------------------------------------------------------------------- delay


@pytest.mark.parametrize("d", [1, 3, 7])
def test_delay_of_d_steps_shifts_received_data_by_exactly_d_steps(d: int) -> None:
    _, obs_true, _, _ = record(paper())
    core, obs, _, _ = record(paper(delay=CommDelay(steps=d)))
    get = core.layout.get
    for name in ("nbr_q", "nbr_qd", "leader_q", "leader_qd", "leader_qdd"):
        late, true = get(obs, name), get(obs_true, name)
        np.testing.assert_array_equal(late[d:], true[:-d], err_msg=name)
        # before d steps have passed the receiver still sees the initial data
        np.testing.assert_array_equal(late[:d], np.broadcast_to(true[0], late[:d].shape), err_msg=name)
    for name in ("own_q", "own_qd", "nbr_weight", "nbr_mask", "leader_mask"):  # never late
        np.testing.assert_array_equal(get(obs, name), get(obs_true, name), err_msg=name)


def test_delay_can_spare_the_leader() -> None:
    _, obs_true, _, _ = record(paper())
    core, obs, _, _ = record(paper(delay=CommDelay(steps=2, leader=False)))
    get = core.layout.get
    np.testing.assert_array_equal(get(obs, "leader_q"), get(obs_true, "leader_q"))
    np.testing.assert_array_equal(get(obs, "nbr_q")[2:], get(obs_true, "nbr_q")[:-2])


def test_random_delay_is_per_link_and_each_link_is_shifted_by_its_own_delay() -> None:
    sc = paper(
        graph=graph.random_connected(8, seed=2, average_degree=3.0), delay=CommDelay(steps=1, max_steps=6)
    )
    _, obs_true, _, _ = record(sc.replace(delay=CommDelay()), B=3)
    core, obs, _, _ = record(sc, B=3)
    delays = core.channel.nbr_delay  # (B, m, K), drawn at reset
    real = np.broadcast_to(core.nbr_mask.astype(bool), delays.shape)
    assert delays.min() >= 1 and delays.max() <= 6 and len(np.unique(delays[real])) > 3
    get = core.layout.get
    late, true = get(obs, "nbr_q"), get(obs_true, "nbr_q")  # (T, B, m, K, n)
    s = np.arange(STEPS + 1)[:, None, None, None]
    source = np.maximum(s - delays[None], 0)  # the step each link's packet was sent at
    b, i, k = np.indices(delays.shape)
    expected = true[source, b[None], i[None], k[None]]
    np.testing.assert_array_equal(late, expected)
    lead_late = get(obs, "leader_qd")  # every follower receives q̇0 with its own delay
    leader_delay = core.channel.leader_delay
    assert len(np.unique(leader_delay)) > 1
    t_sent = np.maximum(s[..., 0] - leader_delay[None], 0) * sc.dt  # (T, B, m)
    np.testing.assert_array_equal(lead_late, sc.leader.evaluate(t_sent.ravel())[1].reshape(lead_late.shape))


def test_random_delays_are_seeded_and_redrawn_per_reset() -> None:
    core = SyncCore(paper(delay=CommDelay(steps=0, max_steps=20)), num_envs=2)
    core.reset(seed=5)
    first = core.channel.nbr_delay.copy()
    core.reset()
    assert not np.array_equal(first, core.channel.nbr_delay)
    core.reset(seed=5)
    np.testing.assert_array_equal(first, core.channel.nbr_delay)


# ----------------------------------------------------------------------------- loss


def test_loss_probability_one_holds_the_last_value_forever_and_flags_it_stale() -> None:
    core, obs, _, _ = record(paper(loss=PacketLoss(probability=1.0)))
    get = core.layout.get
    for name in ("nbr_q", "nbr_qd", "leader_q", "leader_qd", "leader_qdd"):
        held = get(obs, name)
        np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape), err_msg=name)
    real = core.nbr_mask.astype(bool)
    stale = get(obs, "nbr_stale")
    assert np.all(stale[0] == 0.0)  # every link delivers at reset
    assert np.all(stale[1:][..., real] == 1.0) and np.all(stale[..., ~real] == 0.0)
    receives = core.leader_mask.max(axis=-1)  # (m,): follower 3 of the paper gets q̇0, q̈0
    np.testing.assert_array_equal(
        get(obs, "leader_stale")[1:, ..., 0], np.broadcast_to(receives, (STEPS, 2, 3))
    )
    # own state is never lost
    assert not np.array_equal(get(obs, "own_q")[-1], get(obs, "own_q")[0])


def test_partial_loss_delivers_fresh_data_or_holds_the_previous_value() -> None:
    core, obs, _, _ = record(paper(loss=PacketLoss(probability=0.4)), steps=200)
    get = core.layout.get
    stale = get(obs, "nbr_stale")[..., None].astype(bool)  # (T, B, m, K, 1)
    late = get(obs, "nbr_q")
    _, obs_true, _, _ = record(paper(), steps=200)
    true = get(obs_true, "nbr_q")
    np.testing.assert_array_equal(np.where(stale, 0.0, late), np.where(stale, 0.0, true))
    np.testing.assert_array_equal(late[1:][stale[1:, ..., 0]], late[:-1][stale[1:, ..., 0]])
    real = core.nbr_mask.astype(bool)
    assert stale[1:, :, real].mean() == pytest.approx(0.4, abs=0.05)


def test_loss_layout_has_stale_fields_everywhere_and_observations_stay_in_the_space() -> None:
    sc = paper(loss=PacketLoss(0.3), noise=MeasurementNoise(own_qd=0.5, nbr_qd=0.5), delay=CommDelay(2))
    env = SyncParallelEnv(sc)
    layout = observation_layout(sc)
    assert "nbr_stale" in layout.fields and env.layout == layout
    assert all(spec.layout == layout for spec in describe_agents(sc))
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())

    def act(_obs: dict) -> dict:
        return {a: rng.uniform(-5, 5, 2).astype(np.float32) for a in env.agents}

    for obs, *_ in rollout(env, 30, act):
        assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert "nbr_stale" not in observation_layout(paper()).fields


# ----------------------------------------------------------------------------- disturbances


def test_step_disturbance_acts_like_the_same_extra_torque() -> None:
    sc = paper()
    extra = np.array([3.0, -2.0])
    core_a = SyncCore(sc.replace(disturbances=(StepDisturbance(magnitude=extra, start=0.0),)), 1)
    core_b = SyncCore(sc, 1)
    core_a.reset(seed=1)
    core_b.reset(seed=1)
    for tau in torques(1, 3, 20):
        core_a.step(tau)
        core_b.step(tau + extra)
    np.testing.assert_array_equal(core_a.q, core_b.q)
    np.testing.assert_array_equal(core_a.qd, core_b.qd)


def test_disturbance_profiles() -> None:
    dt, rng = 0.01, np.random.default_rng(0)
    steps = np.arange(300)
    shape = (300, 4, 2)
    step = disturbance_torque((StepDisturbance((2.0,), start=0.5, followers=(1,)),), steps, dt, shape, rng)
    assert np.all(step[:50] == 0) and np.all(step[50:, 1] == 2.0) and np.all(step[:, [0, 2, 3]] == 0)
    imp = disturbance_torque((ImpulseDisturbance((0.3, -0.1), time=1.234),), steps, dt, shape, rng)
    assert np.flatnonzero(imp[:, 0, 0]).tolist() == [123]
    np.testing.assert_allclose(imp.sum(axis=0)[0] * dt, [0.3, -0.1])  # the angular impulse, N·m·s
    sine = disturbance_torque(
        (SinusoidDisturbance((1.0, 2.0), (0.5, 1.0), (0.0, 0.3)),), steps, dt, shape, rng
    )
    t = steps * dt
    np.testing.assert_allclose(sine[:, 2, 1], 2.0 * np.sin(2 * np.pi * t + 0.3))
    white = disturbance_torque((NoiseDisturbance((0.5, 1.5)),), steps, dt, (4000, 4, 2), rng)
    assert white[..., 0].std() == pytest.approx(0.5, rel=0.05) and white[..., 1].std() == pytest.approx(
        1.5, rel=0.05
    )
    assert abs(np.corrcoef(white[1:, 0, 0], white[:-1, 0, 0])[0, 1]) < 0.05  # white: uncorrelated


def test_impulse_changes_the_generalised_momentum_by_the_impulse() -> None:
    sc = make_scenario("paper", dt=1e-3, initial=InitialState(q=np.zeros(2)), graph=graph.line(1))
    J = np.array([0.05, -0.02])  # [N·m·s]
    core = SyncCore(sc.replace(disturbances=(ImpulseDisturbance(J, time=0.0),)), 1)
    ref = SyncCore(sc, 1)
    core.reset()
    ref.reset()
    core.step(np.zeros((1, 1, 2)))
    ref.step(np.zeros((1, 1, 2)))
    M = sc.model.mass_matrix(core.q, core.plant_params)[0, 0]
    np.testing.assert_allclose(M @ (core.qd - ref.qd)[0, 0], J, rtol=2e-3)


# ----------------------------------------------------------------------------- friction


@pytest.mark.slow
def test_friction_makes_the_energy_decrease_with_zero_torque() -> None:
    c = np.array([0.4, 0.2])  # [N·m·s/rad]
    sc = make_scenario(
        "paper", initial=InitialState(q=np.deg2rad([30.0, -40.0])), friction=ViscousFriction(c)
    )
    core = SyncCore(sc, num_envs=1)
    free = SyncCore(sc.replace(friction=ViscousFriction()), num_envs=1)
    core.reset()
    free.reset()
    energy, energy_free, dissipated = [core.energy()], [free.energy()], [0.0]
    zero = np.zeros((1, 3, 2))
    for _ in range(3000):
        power = np.sum(c * core.qd**2)  # q̇ᵀ diag(c) q̇ [W], summed over followers
        core.step(zero)
        free.step(zero)
        dissipated.append(dissipated[-1] + 0.5 * (power + np.sum(c * core.qd**2)) * sc.dt)
        energy.append(core.energy())
        energy_free.append(free.energy())
    e = np.array(energy)[:, 0].sum(axis=-1)
    e_free = np.array(energy_free)[:, 0].sum(axis=-1)
    assert np.all(np.diff(e) <= 1e-12)  # never increases
    assert e[-1] < e[0] - 1.0  # and loses a lot in 3 s
    assert np.ptp(e_free) < 1e-6 * abs(e_free[0])  # without friction it is conserved
    np.testing.assert_allclose(e[0] - e, dissipated, rtol=1e-3, atol=1e-6)  # Ė = −q̇ᵀ c q̇


# ----------------------------------------------------------------------------- mismatch


def test_fixed_mismatch_controllers_see_the_nominal_model_the_plant_the_true_one() -> None:
    nominal = TwoLinkParams()
    sc = paper(mismatch=ModelMismatch(mass=0.3, length=-0.1))
    true = nominal.scaled(mass_factor=1.3, length_factor=0.9)
    for spec in describe_agents(sc):
        np.testing.assert_array_equal(spec.nominal_params, sc.model.stack_params((nominal,))[0])
    core = SyncCore(sc, 1)
    np.testing.assert_allclose(core.plant_params, np.tile(sc.model.stack_params((true,)), (3, 1)))
    # the plant really moves as the true robot does
    _, _, q_mis, _ = record(sc)
    _, _, q_true, _ = record(paper(robots=(true,)))
    np.testing.assert_array_equal(q_mis, q_true)


def test_mismatch_keeps_an_explicit_nominal_model() -> None:
    plant, nominal = TwoLinkParams(m1=2.0), TwoLinkParams(m1=1.5)
    sc = paper(robots=(plant,), nominal_robots=(nominal,), mismatch=ModelMismatch(mass=0.1))
    assert describe_agents(sc)[0].nominal_params[0] == 1.5
    assert sc.plant_params[0, 0] == pytest.approx(2.2)


def test_random_mismatch_is_drawn_per_env_and_reset_within_its_bounds_and_seeded() -> None:
    sc = paper(mismatch=ModelMismatch(mass=0.3, length=0.1, random=True))
    core = SyncCore(sc, num_envs=4)
    core.reset(seed=9)
    first = core.plant_params.copy()  # (B, m, P)
    base = sc.nominal_params
    ratio = first / base
    assert first.shape == (4, 3, 5)
    assert np.all(np.abs(ratio[..., :2] - 1) <= 0.3) and np.all(np.abs(ratio[..., 2:4] - 1) <= 0.1)
    np.testing.assert_array_equal(ratio[..., 4], 1.0)  # g0 is not a mass or a length
    assert len(np.unique(ratio[..., 0])) == 12  # every env and follower differs
    core.reset(mask=np.array([True, False, False, False]))
    np.testing.assert_array_equal(core.plant_params[1:], first[1:])
    assert not np.array_equal(core.plant_params[0], first[0])
    core.reset(seed=9)
    np.testing.assert_array_equal(core.plant_params, first)
    for spec in describe_agents(sc):  # the controllers still get the nominal model
        np.testing.assert_array_equal(spec.nominal_params, base[spec.index])


# ----------------------------------------------------------------------------- topology


def test_switching_topology_changes_weights_gains_and_reward_at_the_switch() -> None:
    g0 = graph.line(4)  # 0-1-2-3, pinned 0
    g1 = graph.star(4, pinned=[2], weight=2.0)  # hub 0, pinned 2
    sc = make_scenario("paper", graph=g0, initial=InitialState(q=np.zeros(2), q_spread=0.2), horizon=1.0)
    sw = sc.replace(topology=TopologySchedule(((0.01, g1),)))
    core = SyncCore(sw, num_envs=1, obs_dtype=np.float64)
    obs0 = core.reset(seed=0)
    get = core.layout.get
    index = core.nbr_index  # slots of the union graph
    rows = np.arange(4)[:, None]
    np.testing.assert_array_equal(get(obs0, "nbr_weight")[0], g0.adjacency[rows, index] * core.nbr_mask)
    np.testing.assert_array_equal(describe_agents(sw)[1].neighbour_weights, get(obs0, "nbr_weight")[0, 1])
    static = SyncCore(sc.replace(graph=g1), num_envs=1)
    static.reset(seed=0)
    zero = np.zeros((1, 4, 2))
    for k in range(1, 15):
        res = core.step(zero)
        ref = static.step(zero)
        weight, gain = get(res.obs, "nbr_weight")[0], get(res.obs, "leader_gain")[0, :, 0]
        graph_now = g0 if k < 10 else g1
        np.testing.assert_array_equal(
            weight, graph_now.adjacency[rows, index] * (graph_now.adjacency[rows, index] > 0)
        )
        np.testing.assert_array_equal(gain, graph_now.pinning)
        np.testing.assert_array_equal(get(res.obs, "leader_mask")[0, :, 0], graph_now.pinning > 0)
        if k >= 10:  # same state, so the same reward as on the fixed star graph
            np.testing.assert_allclose(res.reward, ref.reward, rtol=1e-12)


def test_switching_topology_observations_stay_in_the_space() -> None:
    sc = make_scenario("rl", topology=TopologySchedule(((0.05, graph.line(3, weight=3.0)),)))
    env = SyncParallelEnv(sc)
    obs, _ = env.reset(seed=0)
    obs, *_ = run_steps(env, 10)
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())


# ----------------------------------------------------------------------------- leaders


@pytest.mark.parametrize(
    "leader",
    [SinusoidLeader(amplitude=(0.5, 0.2), frequency=(0.5, 1.0)), PointToPointLeader((0.0, 0.0), (1.0, -0.5))],
)
def test_other_leaders_run_in_the_core(leader) -> None:  # type: ignore[no-untyped-def]
    core, obs, _, _ = record(paper(leader=leader))
    q0 = core.layout.get(obs, "leader_q")[:, :, 0]  # follower 1 is pinned
    t = np.arange(STEPS + 1) * 1e-3
    np.testing.assert_array_equal(q0[:, 0], leader.evaluate(t)[0])


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: MeasurementNoise(own_q=-0.1), r"MeasurementNoise.own_q must be >= 0 \(rad\)"),
        (lambda: MeasurementNoise(nbr_qd=float("nan")), "MeasurementNoise.nbr_qd must be a finite number"),
        (lambda: CommDelay(steps=1.5), "CommDelay.steps must be an integer >= 0"),
        (lambda: CommDelay(steps=4, max_steps=2), r"max_steps \(2\) must be >= steps \(4\)"),
        (lambda: PacketLoss(probability=1.5), r"must lie in \[0, 1\]"),
        (lambda: StepDisturbance(magnitude="big"), "StepDisturbance.magnitude must be a number or a list"),
        (lambda: ImpulseDisturbance(time=-1.0), "ImpulseDisturbance.time must be >= 0"),
        (lambda: SinusoidDisturbance(frequency=(-1.0,)), "frequency must be >= 0 Hz"),
        (lambda: NoiseDisturbance(std=(-1.0,)), "std must be >= 0"),
        (lambda: StepDisturbance(followers=(0, 0)), "repeated indices"),
        (lambda: ViscousFriction(coefficient=(-0.1,)), r"ViscousFriction.coefficient must be >= 0"),
        (lambda: ModelMismatch(mass=-1.0), "must be > −1"),
        (lambda: ModelMismatch(mass=1.2, random=True), r"must be in \[0, 1\)"),
        (lambda: TopologySchedule(()), "non-empty list"),
        (lambda: TopologySchedule(((0.0, graph.line(3)),)), "must be > 0 and strictly increasing"),
        (lambda: TopologySchedule(((2.0, graph.line(3)), (1.0, graph.ring(3)))), "strictly increasing"),
        (
            lambda: paper(disturbances=(StepDisturbance((1.0, 2.0, 3.0)),)),
            "has 3 entries but the robots have 2",
        ),
        (lambda: paper(disturbances=(StepDisturbance(followers=(5,)),)), "beyond the 3 in the graph"),
        (lambda: paper(disturbances=("step",)), "holds a str"),
        (lambda: paper(friction=ViscousFriction((0.1, 0.2, 0.3))), "has 3 entries"),
        (lambda: paper(topology=TopologySchedule(((1.0, graph.line(4)),))), "has 4 followers"),
        (lambda: paper(noise={"own_x": 0.1}), r"unknown MeasurementNoise option\(s\) \['own_x'\]"),
        (lambda: paper(delay=3), "Scenario.delay must be a CommDelay"),
    ],
)
def test_bad_options_raise_clear_errors(build, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises((ValueError, TypeError), match=match):
        build()


def test_noisy_velocities_beyond_the_speed_bound_are_clipped_and_flagged() -> None:
    bound = 5.0
    env = SyncParallelEnv("paper", speed_bound=bound, noise=MeasurementNoise(own_qd=50.0))
    env.reset(seed=0)
    zero = {a: np.zeros(2) for a in env.agents}
    obs, _, _, _, infos = env.step(zero)
    space = env.observation_space("follower_1")
    assert all(space.contains(o) for o in obs.values())
    assert all(np.abs(env.layout.get(o, "own_qd")).max() <= bound for o in obs.values())
    assert infos["follower_1"]["obs_clipped"] and not infos["follower_1"]["diverged"]
    quiet = SyncParallelEnv("paper", speed_bound=bound, noise=MeasurementNoise(own_qd=1e-6))
    quiet.reset(seed=0)
    _, _, _, _, infos = quiet.step(zero)
    assert not infos["follower_1"]["obs_clipped"]
