"""The nominal-model computed-torque consensus law (sync_env.agents.computed_torque): it
synchronises the paper network, with exact nominal parameters it follows its linear
closed loop ë = −K_d H ė − K_p H e, and it is stable on any pinned graph."""

from __future__ import annotations

import numpy as np
import pytest
import sync_env.agents as agents
from hypothesis import given, settings
from hypothesis import strategies as st
from sync_env.agents.computed_torque import ComputedTorqueController
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

import sync_env
from sync_env.fronts.vector_env import SyncVectorEnv


@pytest.fixture(scope="module")
def paper_run():
    sc = sync_env.make_scenario("paper", horizon=6.0)
    law = ComputedTorqueController(sync_env.describe_agents(sc))
    return sc, law, run(law, sc)


def test_it_synchronises_the_paper_network(paper_run):
    """Measured: 1.7e-3 rad at 1 s, 9.7e-6 at 2 s, ≤ 2.8e-6 from 5 s on, within 1e-3 rad
    from 1.10 s; peak 649 N·m, below backstepping's 737."""
    _, _, r = paper_run
    track = metrics.network(metrics.tracking_error(r))[:, 0]
    at1, at2 = metrics.value_at(r.t, track, [1.0, 2.0])
    assert 1e-3 < at1 < 3e-3 and at2 < 2e-5
    assert metrics.max_after(r.t, track, 5.0) < 5e-6
    assert metrics.settling_time(r.t, track, 1e-3) == pytest.approx(1.10, abs=0.03)
    assert metrics.peak_torque(r).max() < 737


def linear_prediction(A: np.ndarray, x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """exp(A t) x0 for each t, through A's eigendecomposition: (T, 2m, n)."""
    lam, V = np.linalg.eig(A)
    c = np.linalg.solve(V, x0.astype(complex))  # (2m, n)
    return np.einsum("ij,tj,jn->tin", V, np.exp(np.outer(t, lam)), c).real


def test_with_exact_nominal_params_it_follows_its_closed_loop_prediction(paper_run):
    """The tracking errors e = q − q0 of the run against exp(A t)[e(0); ė(0)] of the
    closed loop A = [[0, I], [−K_p H, −K_d H]]: within 3e-5 rad (1e-4 of |e(0)| = 0.35
    rad) over 6 s; measured 2.0e-5 rad, at the start, where the hold lags."""
    sc, law, r = paper_run
    e = r.q[:, 0] - r.q0[:, None, :]
    ed = r.qd[:, 0] - r.qd0[:, None, :]
    A = law.closed_loop_matrix(sc.graph.h_matrix)
    pred = linear_prediction(A, np.concatenate([e[0], ed[0]]), r.t)[:, : law.m]
    assert np.abs(e[0]).max() > 0.3
    assert np.abs(pred - e).max() < 3e-5
    # and the decay is the predicted slowest rate (fit over the decaying part)
    measured = metrics.decay_rate(r.t, metrics.network(metrics.tracking_error(r)))[0]
    assert measured == pytest.approx(law.convergence_rate(sc.graph.h_matrix), rel=0.1)


def test_the_convergence_rate_is_the_slowest_root_over_the_modes_of_h():
    """Common gains: each mode λ of H is s² + K_d λ s + K_p λ; the paper graph's slowest
    rate 5.29 1/s comes from λmin's underdamped pair, K_d λmin / 2."""
    sc = sync_env.make_scenario("paper")
    law = ComputedTorqueController(sync_env.describe_agents(sc))
    H = sc.graph.h_matrix
    roots = [np.roots([1.0, 40.0 * lam, 200.0 * lam]) for lam in np.linalg.eigvalsh(H)]
    assert law.convergence_rate(H) == pytest.approx(min(-r.real.max() for r in roots))
    assert law.convergence_rate(H) == pytest.approx(40.0 * np.linalg.eigvalsh(H)[0] / 2, rel=0.05)
    with pytest.raises(ValueError, match="h_matrix must be H = L \\+ B of shape \\(3, 3\\)"):
        law.closed_loop_matrix(np.eye(4))


@settings(max_examples=40, deadline=None)
@given(
    m=st.integers(2, 6),
    seed=st.integers(0, 10_000),
    ratio=st.floats(0.5, 20.0),
)
def test_gains_with_a_common_ratio_are_stable_on_any_pinned_graph(m, seed, ratio):
    """K_p,i = ratio·K_d,i with any K_d,i > 0 and any H = L + B positive definite: every
    eigenvalue of the closed loop has a negative real part."""
    rng = np.random.default_rng(seed)
    g = sync_env.graph.random_connected(m, seed=seed, pinned=[int(rng.integers(m))])
    sc = sync_env.make_scenario("paper", graph=g, initial={"q": np.zeros(2)})
    kd = rng.uniform(1.0, 50.0, m)
    law = ComputedTorqueController(sync_env.describe_agents(sc), kp=ratio * kd, kd=kd)
    assert law.convergence_rate(g.h_matrix) > 0


def test_batches_and_masked_resets():
    """B = 3 envs give each env's B = 1 torques; a masked reset returns only that env's
    hold memory to the start (its next torque is a fresh controller's)."""
    env = SyncVectorEnv("paper", num_envs=3, obs_dtype="float64")
    obs, _ = env.reset(seed=4)
    batch = ComputedTorqueController(env.agent_specs)
    singles = [ComputedTorqueController(env.agent_specs) for _ in range(3)]
    for _ in range(4):
        tau = batch(obs)
        for b, single in enumerate(singles):
            np.testing.assert_allclose(single(obs[b : b + 1])[0], tau[b], rtol=1e-13, atol=1e-12)
        obs, *_ = env.step(tau)
    batch.reset(mask=np.array([False, True, False]))
    assert batch.state.has_prev.tolist() == [True, False, True]
    out = batch(obs)
    np.testing.assert_allclose(out[1], ComputedTorqueController(env.agent_specs)(obs[1:2])[0], rtol=1e-13)


def test_the_rl_preset_synchronises_the_rl_scenario():
    """Measured on 5 starts: RMS ≈ 9e-5 rad over 5–10 s, under 1% of the steps clipped."""
    sc = sync_env.make_scenario("rl")
    law = agents.make_controller("computed-torque", sync_env.describe_agents(sc), preset="rl")
    r = run(law, sc, num_envs=3, seed=0)
    assert not r.diverged.any()
    assert metrics.rms_tracking(r, (5.0, 10.0)).max() < 2e-4
    assert metrics.clip_fraction(r).mean() < 0.02


def test_what_each_follower_needs_from_the_leader():
    """q̈0 everywhere (the reference); q0 and q̇0 only at pinned followers: the paper's
    default broadcast (q0 to pinned followers only) is enough."""
    ComputedTorqueController(sync_env.describe_agents(sync_env.make_scenario("paper")))
    blind = sync_env.make_scenario("paper", broadcast={"acceleration": False})
    with pytest.raises(ValueError, match="acceleration q̈0 at follower_1, follower_2, follower_3"):
        ComputedTorqueController(sync_env.describe_agents(blind))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kp": 0.0}, "kp must be > 0"),
        ({"kd": -2.0}, "kd must be > 0"),
        ({"kd": [1.0, 2.0]}, "one value per follower"),
        ({"preset": "fast"}, "unknown computed-torque preset"),
    ],
)
def test_bad_gains_are_refused_with_what_to_fix(kwargs, match):
    specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    with pytest.raises(ValueError, match=match):
        ComputedTorqueController(specs, **kwargs)


def test_gains_too_fast_for_the_hold_warn():
    specs = sync_env.describe_agents(sync_env.make_scenario("rl"))
    with pytest.warns(UserWarning, match="dt·K_d·d_i"):
        ComputedTorqueController(specs, kd=100.0)
