"""Composite learning and the structured network of the RBF law (agents/rbf.py; issue 14,
the ``rl`` target): the torque identity it learns from, what it reaches on ``rl``, its
state handling, its validation, and the structured features' linearity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sync_env.agents import RBFAdaptiveController, kernels
from sync_env.agents.rbf import least_squares_step
from sync_env.agents.rbf_network import (
    GridBlock,
    RBFNetwork,
    law_step,
    leader_structured_network,
    structured_network,
)
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

import sync_env
from sync_env.core import SyncCore


def rl_specs():
    return sync_env.describe_agents(sync_env.make_scenario("rl"))


def true_h(model, params, q, qd, alpha, alpha_dot):
    """H = M(q) α̇ + C(q, q̇) α + g(q) of the simulated arm, (..., 2), N·m (test-only: the law has no model)."""
    shape = q.shape
    q, qd, alpha, alpha_dot = (a.reshape(-1, 2) for a in (q, qd, alpha, alpha_dot))
    M, C = model.mass_matrix(q, params), model.coriolis_matrix(q, qd, params)
    h = np.einsum("bij,bj->bi", M, alpha_dot) + np.einsum("bij,bj->bi", C, alpha) + model.gravity(q, params)
    return h.reshape(shape)


def test_the_torque_identity_holds_over_a_hold_period(rng):
    """What composite learning regresses on: with τ held over [t_k−1, t_k],
    H(q̄, q̄̇, q̄̇, (q̇_k − q̇_k−1)/dt) equals τ to O(dt²) (measured ≤ 0.03 N·m here at dt = 10 ms)."""
    sc = sync_env.make_scenario("rl")
    core = SyncCore(sc, num_envs=64, obs_dtype=np.float64)
    core.reset(seed=1)
    q0, qd0 = core.q.copy(), core.qd.copy()
    tau = rng.uniform(-20.0, 20.0, q0.shape)
    core.step(tau)
    q1, qd1 = core.q, core.qd
    mid = 0.5 * (qd0 + qd1)
    h = true_h(sc.model, sc.model.stack_params(sc.robots), 0.5 * (q0 + q1), mid, mid, (qd1 - qd0) / sc.dt)
    assert np.max(np.abs(h - tau)) < 0.05
    assert np.max(np.abs(h - tau)) > 0.0  # a midpoint rule, not an identity in floating point


@pytest.mark.slow
def test_rl_preset_tracks_within_the_issue_target_over_16_random_starts():
    """Issue 14: RMS ≤ 1e-3 rad over 5–10 s, no divergence, 16 starts (measured: at most
    6.1e-5 rad, median 4.7e-5; the gradient preset rl-gradient: 0.033)."""
    sc = sync_env.make_scenario("rl")
    r = run(RBFAdaptiveController(sync_env.describe_agents(sc), preset="rl-sampled"), sc, num_envs=16, seed=0)
    assert not r.diverged.any()
    per_start = np.sqrt(np.mean(metrics.rms_tracking(r, (5.0, 10.0)) ** 2, axis=1))
    assert np.all(per_start <= 1e-3)
    assert np.median(per_start) <= 1e-4


@pytest.mark.slow
def test_clipping_the_estimate_keeps_the_rl_preset_alive_under_torque_noise():
    """White torque noise of 5 N·m std is not in the torque the fit regresses on; without
    the clip 7 of these 16 starts diverged (measured), with it none does."""
    from sync_env.perturbations import NoiseDisturbance

    sc = sync_env.make_scenario("rl", disturbances=[NoiseDisturbance(std=(5.0, 5.0))])
    specs = sync_env.describe_agents(sc)
    clipped = run(RBFAdaptiveController(specs, preset="rl-sampled"), sc, num_envs=16, seed=0)
    assert not clipped.diverged.any()
    assert np.all(np.abs(clipped.signals["estimate"][10:]).max(axis=(0, 2, 3)) > 1.0)  # it learns
    unclipped_law = RBFAdaptiveController(specs, preset="rl-sampled", clip_estimate=False)
    unclipped = run(unclipped_law, sc, num_envs=16, seed=0)
    assert unclipped.diverged.sum() >= 2


def test_the_prediction_error_falls_and_the_estimate_approaches_h():
    """After 3 s on rl the network predicts the held torque to a few 0.01 N·m, against
    tens of N·m in the first periods, and its estimate Ŵᵀφ at the law's inputs is within
    0.5 N·m of the true H (measured: median 0.018 N·m, first periods ~50 N·m)."""
    sc = sync_env.make_scenario("rl", horizon=3.0)
    specs = sync_env.describe_agents(sc)
    law = RBFAdaptiveController(specs, preset="rl-sampled")
    core = SyncCore(sc, num_envs=2, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    law.reset(num_envs=2)
    params = sc.model.stack_params(sc.robots)
    first, late, late_h = [], [], []
    for k in range(sc.max_steps):
        x, err, _ = law.inputs(obs)
        h = true_h(sc.model, params, err.q, err.qd, x[..., 4:6], x[..., 6:8])
        tau = law(obs)
        error = law.signals()["prediction_error"]
        if 1 <= k < 6:  # the first five periods learned from
            first.append(error)
        if k >= sc.max_steps - 50:
            late.append(error)
            late_h.append(np.abs(law.estimate - h))
        obs = core.step(tau).obs
    assert np.median(late) < 0.05 and np.median(late) < 0.01 * np.median(first)
    assert np.max(late_h) < 0.5


def test_a_step_leaves_its_state_alone_and_reset_restores_the_selected_envs():
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=3, obs_dtype=np.float64)
    obs = core.reset(seed=2)
    law = RBFAdaptiveController(specs, preset="rl-sampled")
    state = law.init_state(3)
    for _ in range(5):
        state, tau = law.step(state, obs)
        obs = core.step(tau).obs
    c = state.law.composite
    assert c is not None and (c.count >= 1).all() and c.sent is not None
    snapshot = (state.law.W.copy(), c.cov.copy(), c.q.copy(), c.sent.copy())
    a = law.step(state, obs)
    b = law.step(state, obs)
    np.testing.assert_array_equal(a[1], b[1])  # a pure function of (state, obs)
    for before, now in zip(snapshot, (state.law.W, c.cov, c.q, c.sent), strict=True):
        np.testing.assert_array_equal(before, now)
    assert not np.array_equal(a[0].law.composite.cov, c.cov)  # it did learn
    mask = np.array([True, False, False])
    reset = law.reset_state(a[0], mask)
    rc = reset.law.composite
    N = law.network.num_features
    np.testing.assert_array_equal(rc.cov[0], np.broadcast_to(1000.0 * np.eye(N), rc.cov[0].shape))
    np.testing.assert_array_equal(rc.cov[1:], a[0].law.composite.cov[1:])
    assert (rc.count > 0).tolist() == [False, True, True]
    assert not np.any(reset.law.W[0]) and np.array_equal(reset.law.W[1:], a[0].law.W[1:])


def test_the_first_step_after_a_reset_does_not_learn():
    """No period has been held yet: the prediction error is 0 and Ŵ stays at Ŵ(0)."""
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=2, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    law = RBFAdaptiveController(specs, preset="rl-sampled")
    state, _ = law.step(law.init_state(2), obs)
    assert not np.any(state.law.W) and not np.any(state.law.composite.error)


def test_composite_learning_validates_its_options():
    specs = rl_specs()
    with pytest.raises(ValueError, match="learning must be"):
        RBFAdaptiveController(specs, learning="newton")  # type: ignore[arg-type]
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="covariance must be"):
            RBFAdaptiveController(specs, preset="rl-sampled", covariance=bad)
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="forgetting must be"):
            RBFAdaptiveController(specs, preset="rl-sampled", forgetting=bad)
    everyone = sync_env.describe_agents(sync_env.make_scenario("rl", broadcast={"position": "all"}))
    with pytest.raises(ValueError, match="network='structured'"):
        RBFAdaptiveController(everyone, preset="rl-sampled", network="paper")  # reads leader_q
    law = RBFAdaptiveController(specs, preset="rl-sampled")
    with pytest.raises(ValueError, match="GiB"):
        law.reset(num_envs=20_000)  # 20000 × 3 × 175² × 8 bytes = 13.7 GiB
    cfg = law.config()
    assert cfg["learning"] == "composite" and cfg["covariance"] == 1000.0 and cfg["forgetting"] == 0.999
    assert cfg["clip_estimate"] is True and RBFAdaptiveController(specs).config()["clip_estimate"] is False
    assert "covariance" not in RBFAdaptiveController(specs).config()


def test_forgetting_keeps_the_covariance_trace_bounded_without_excitation():
    """With λ < 1 and the same sample over and over (one direction excited), P would
    grow as λ^−k in the others; the trace stays at most its start value N·P(0)."""
    specs = rl_specs()
    law = RBFAdaptiveController(specs, preset="rl-sampled", forgetting=0.9)
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=1, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    state = law.init_state(1)
    for _ in range(200):  # the arms never move: the same observation every step
        state, _ = law.step(state, obs)
    cov = state.law.composite.cov
    N = law.network.num_features
    assert np.all(np.einsum("bmkk->bm", cov) <= 1000.0 * N * (1 + 1e-12))
    assert np.all(np.linalg.eigvalsh(cov[0]) > -1e-9)  # still a covariance


def test_saved_weights_of_the_structured_network_load_back(tmp_path):
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=1, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    law = RBFAdaptiveController(specs, preset="rl-sampled")
    for _ in range(20):
        obs = core.step(law(obs)).obs
    path = law.save_weights(tmp_path / "w.npz")
    other = RBFAdaptiveController(specs, preset="rl-sampled")
    other.load_weights(path)
    np.testing.assert_array_equal(other.weights, law.weights)
    with pytest.raises(ValueError, match="different network"):
        RBFAdaptiveController(specs, preset="rl-sampled", network="working").load_weights(path)


finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(finite, min_size=8, max_size=8), finite, finite, st.integers(0, 1), st.integers(0, 2**31))
def test_the_structured_features_are_linear_in_alpha_dot_and_bilinear_in_qd_alpha(x, a1, a2, joint, seed):
    """Ŵᵀφ is affine in each α̇_l and, for fixed q, in each q̇_k and each α_l (H's shape)."""
    net = structured_network(2)
    W = np.random.default_rng(seed).normal(size=(1, 1, 2, net.num_features))
    base = np.array(x)[None, None]

    def est(dim: int, value: float) -> np.ndarray:
        y = base.copy()
        y[..., dim] = value
        return law_step(net, W.copy(), np.ones(1), np.zeros((1, 1, 2)), y, (False, False), False)

    for dim in (6 + joint, 2 + joint, 4 + joint):  # α̇_l, q̇_k, α_l
        mid = est(dim, 0.5 * (a1 + a2))
        np.testing.assert_allclose(est(dim, a1) + est(dim, a2), 2.0 * mid, rtol=1e-9, atol=1e-9)


def test_structured_network_size_and_validation():
    assert structured_network(2).num_features == 25 * 7
    assert structured_network(3).num_features == 3 * 5 * (1 + 3 + 9)  # a 1-D basis per joint
    with pytest.raises(ValueError, match="q_points"):
        structured_network(2, q_points=1)
    with pytest.raises(ValueError, match="q_basis"):
        structured_network(2, q_basis="diagonal")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="q_low < q_high"):
        structured_network(2, q_low=1.0, q_high=-1.0)
    with pytest.raises(ValueError, match="exactly one axis point"):
        GridBlock((0,), (np.array([0.0, 1.0]),), (1.0,), (True,))
    with pytest.raises(ValueError, match="one flag per dimension"):
        GridBlock((0, 1), (np.zeros(1), np.zeros(1)), (1.0, 1.0), (True,))
    lin = RBFNetwork(("q",), 1, (GridBlock((0,), (np.array([0.5]),), (2.0,), (True,)),), floor=0.5)
    np.testing.assert_array_equal(lin.features(np.array([[-1.5], [0.5], [4.5]])), [[-1.0], [0.0], [2.0]])


@pytest.mark.skipif(not kernels.available(), reason="numba unavailable or disabled")
@pytest.mark.parametrize("forgetting", [1.0, 0.99, 0.5])
def test_compiled_least_squares_step_matches_numpy(forgetting, rng):
    """One step on random data, with envs that have no sample and (λ = 0.5) the trace cap hit."""
    B, m, n, N = 3, 2, 2, 30
    a = rng.normal(size=(B, m, N, N))
    cov = np.einsum("bmij,bmkj->bmik", a, a) + np.eye(N)  # symmetric positive definite
    W = rng.normal(size=(B, m, n, N))
    phi, applied = rng.uniform(0, 1, (B, m, N)), rng.normal(size=(B, m, n))
    has = np.array([True, False, True])
    cap = float(np.einsum("bmkk->bm", cov).mean())
    out = {}
    for compiled in (True, False):
        c, w = cov.copy(), W.copy()
        e = least_squares_step(c, w, phi, applied, has, forgetting, cap, compiled)
        out[compiled] = (c, w, e)
    for x, y in zip(out[True], out[False], strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    c, w, e = out[True]
    np.testing.assert_array_equal(c[1], cov[1])  # no sample: untouched
    assert not np.any(e[1])
    if forgetting < 1.0:
        assert np.all(np.einsum("bmkk->bm", c[has]) <= cap * (1 + 1e-12))


def test_leader_structured_network_spans_the_leader_range():
    lo, hi = np.array([-1.8, -0.2, 0.5]), np.array([-1.0, 0.4, 1.5])
    net = leader_structured_network(lo, hi, qd_max=[0.5, 0.2, 0.0], qdd_max=0.6, coriolis=True)
    assert net.num_features == 3 * 3 * (1 + 3 + 9)
    assert leader_structured_network(lo, hi, 0.5, 0.6).num_features == 3 * 3 * (1 + 3)
    q_blocks = [b for b in net.blocks if not any(b.linear)]
    assert [(b.dims, b.axes[0][0], b.axes[0][-1]) for b in q_blocks] == [
        ((c,), lo[c] - 0.2, hi[c] + 0.2) for c in range(3)
    ]
    scales = {(b.dims[0], b.widths[0]) for b in net.blocks if b.linear[0]}
    assert (9, 1.5 * 0.6) in scales and (3, 0.5) in scales  # α̇ by 1.5·max|q̈0|, q̇ by max|q̇0|
    with pytest.raises(ValueError, match="q_low <= q_high"):
        leader_structured_network([1.0], [0.0], 1.0, 1.0)


@pytest.mark.slow
def test_composite_learning_runs_the_ur5_network_without_clipping():
    """The reproduce row's law for 0.5 s (the full 10 s row: docs/reproduce-ur5): it
    learns, and stays in the limits."""
    pytest.importorskip("pinocchio")
    from sync_env.baselines.reproduce import UR5_RBF_COMPOSITE, leader_rbf

    sc = sync_env.make_scenario("ur5", horizon=0.5)
    law = leader_rbf("ur5", structured=True, **UR5_RBF_COMPOSITE)(sync_env.describe_agents(sc))
    assert law.learning == "composite" and law.network.num_features == 126
    r = run(law, sc)
    assert not r.diverged.any() and not r.clipped.any()
    error = r.signals["prediction_error"]
    assert np.median(error[-50:]) < 0.1 * np.median(error[2:12])


@pytest.mark.slow
def test_a_longer_window_averages_measurement_noise_out():
    """q, q̇ noise of 1e-3 rad, 1e-2 rad/s on rl: a 3-period window divides the
    acceleration's noise by 3 (measured over 16 starts: RMS 4.8e-3 against 5.5e-2 rad,
    the noise-free result 1.1e-4 against 4.7e-5)."""
    noise = {"own_q": 1e-3, "nbr_q": 1e-3, "own_qd": 1e-2, "nbr_qd": 1e-2}
    sc = sync_env.make_scenario("rl", noise=noise)
    specs = sync_env.describe_agents(sc)
    rms = {}
    for window in (1, 3):
        r = run(RBFAdaptiveController(specs, preset="rl-sampled", window=window), sc, num_envs=16, seed=0)
        assert not r.diverged.any()
        rms[window] = np.median(np.sqrt(np.mean(metrics.rms_tracking(r, (5.0, 10.0)) ** 2, axis=1)))
    assert rms[3] < 0.3 * rms[1]


def test_the_window_gates_learning_until_it_is_full():
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=2, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    law = RBFAdaptiveController(specs, preset="rl-sampled", window=3)
    state = law.init_state(2)
    learned = []
    for _ in range(5):
        state, tau = law.step(state, obs)
        learned.append(bool(np.any(state.law.W)))
        obs = core.step(tau).obs
    assert learned == [False, False, False, True, True]  # the 4th sample closes 3 periods
    assert law.config()["window"] == 3
    for bad in (0, 1.5, True, "3"):
        with pytest.raises(ValueError, match="window must be"):
            RBFAdaptiveController(specs, preset="rl-sampled", window=bad)  # type: ignore[arg-type]
