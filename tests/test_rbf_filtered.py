"""Filtered composite learning of the RBF law (agents/rbf_filter.py, learning="filtered";
issue 22): the split of the features into direct and momentum parts, the filtered torque
identity it regresses on, the law's state handling, its validation, the gradient term
with the covariance gain, and what it reaches on rl with and without measurement noise."""

from __future__ import annotations

import numpy as np
import pytest
from sync_env.agents import RBFAdaptiveController
from sync_env.agents.backstepping import BacksteppingController
from sync_env.agents.rbf_filter import FilteredRegressor, filter_weights, identity_step
from sync_env.agents.rbf_network import (
    GridBlock,
    RBFNetwork,
    leader_structured_network,
    structured_network,
    working_network,
)
from sync_env.baselines import metrics
from sync_env.baselines.runner import run
from test_rbf_composite import true_h

import sync_env
from sync_env.core import SyncCore
from sync_env.options import MeasurementNoise

NOISE = {"own_q": 1e-4, "nbr_q": 1e-4, "own_qd": 1e-3, "nbr_qd": 1e-3}  # rad, rad/s


def rl_specs():
    return sync_env.describe_agents(sync_env.make_scenario("rl"))


def per_start(r, window=(5.0, 10.0)):
    """RMS tracking error over the window per start, (B,), rad."""
    return np.sqrt(np.mean(metrics.rms_tracking(r, window) ** 2, axis=1))


def offset_network() -> RBFNetwork:
    """Two joints; α̇ factors with an offset, a linear q factor, a Gaussian over q̇ in a
    direct block: every branch of the split."""
    z, one = np.zeros(1), np.ones(1)
    gauss = np.linspace(-1.0, 1.0, 3)
    return RBFNetwork(
        ("q", "qd", "alpha", "alpha_dot"),
        2,
        (
            GridBlock((6, 0, 1), (0.5 * one, gauss, gauss), (3.0, 1.0, 1.0), (True, False, False)),
            GridBlock((7, 1, 0), (-0.2 * one, 0.3 * one, gauss), (2.0, 1.5, 1.0), (True, True, False)),
            GridBlock((2, 4), (np.linspace(-2.0, 2.0, 3), z), (2.0, 1.0), (False, True)),
        ),
    )


@pytest.mark.parametrize(
    "network",
    [
        structured_network(2),
        structured_network(3, q_low=-0.3, q_high=0.9),
        leader_structured_network(np.full(6, -1.0), np.full(6, 0.5), 0.5, 0.6, coriolis=True),
        offset_network(),
    ],
    ids=["structured", "structured-joint", "leader-structured", "offsets"],
)
def test_the_features_are_the_direct_part_plus_the_rate_of_the_momentum_part(network):
    """φ(q, q̇, q̇, q̈) = D(q, q̇) + dY/dt along a motion (dY/dt by central differences)."""
    reg = FilteredRegressor(network)
    n = network.n
    w = np.linspace(0.7, 1.9, n)

    def motion(t):
        return 0.4 * np.sin(w * t) - 0.2, 0.4 * w * np.cos(w * t), -0.4 * w * w * np.sin(w * t)

    h = 1e-5
    for t in (0.0, 0.37, 1.3):
        q, qd, qdd = motion(t)
        direct, _ = reg.direct_and_momentum(q, qd)
        ahead = reg.direct_and_momentum(*motion(t + h)[:2])[1]
        rate = (ahead - reg.direct_and_momentum(*motion(t - h)[:2])[1]) / (2 * h)
        phi = network.features(np.concatenate([q, qd, qd, qdd]))
        np.testing.assert_allclose(direct + rate, phi, atol=1e-8)
    assert reg.momentum.sum() < network.num_features  # some features are direct only


def test_networks_whose_alpha_dot_is_not_one_linear_factor_are_refused():
    with pytest.raises(ValueError, match="one linear factor of α̇ times factors of q only"):
        FilteredRegressor(working_network(2))  # Gaussians over α̇
    with pytest.raises(ValueError, match="network='structured'"):
        RBFAdaptiveController(rl_specs(), preset="rl", network="working")


def test_the_filtered_identity_holds_on_the_arm(rng):
    """The identity the law regresses on, with the true model in place of the network
    (D = (C − Ṁ) q̇ + g, Y = M q̇, Ṁ = C + Cᵀ): F[τ] = ψ to the quadrature of D (measured
    ≤ 0.005 N·m at λ = 10 1/s, dt = 10 ms, against ≤ 0.03 for the sampled identity)."""
    sc = sync_env.make_scenario("rl")
    core = SyncCore(sc, num_envs=32, obs_dtype=np.float64)
    core.reset(seed=1)
    model, params = sc.model, sc.model.stack_params(sc.robots)

    def parts(q, qd):
        M, C = model.mass_matrix(q, params), model.coriolis_matrix(q, qd, params)
        direct = np.einsum("...ij,...j->...i", -np.swapaxes(C, -1, -2), qd) + model.gravity(q, params)
        return direct, np.einsum("...ij,...j->...i", M, qd)

    w = filter_weights(10.0, sc.dt)
    q, qd = core.q.copy(), core.qd.copy()
    last, torque, psi = parts(q, qd), np.zeros_like(q), np.zeros_like(q)
    errors = []
    for k in range(300):
        ref = 0.5 * np.sin(0.02 * k + np.arange(2))
        tau = model.gravity(q, params) + 30.0 * (ref - q) - 3.0 * qd + rng.uniform(-2.0, 2.0, q.shape)
        core.step(tau)
        q, qd = core.q.copy(), core.qd.copy()
        now = parts(q, qd)
        torque, psi = identity_step(w, sc.dt, torque, psi, tau, last, now)
        last = now
        errors.append(np.max(np.abs(psi - torque)))
    assert max(errors) < 0.01
    assert max(errors) > 0.0


def test_the_filter_passes_the_noise_of_the_velocities_times_lambda_not_one_over_dt(rng):
    """White noise of std σ on q̇ (Y = q̇, D = 0): the filtered regressor's noise is about
    λσ·√(1 + (1 − a)/(1 + a)), the finite difference's √2·σ/dt."""
    dt, rate, sigma = 0.01, 10.0, 1e-3
    w = filter_weights(rate, dt)
    y = rng.normal(0.0, sigma, (20_000, 64))
    zero = np.zeros(64)
    psi, out = zero, []
    for k in range(1, len(y)):
        _, psi = identity_step(w, dt, zero, psi, zero, (zero, y[k - 1]), (zero, y[k]))
        out.append(psi)
    measured = np.std(out[100:])
    a = w.decay
    assert measured == pytest.approx(w.hold / dt * sigma * np.sqrt(1 + (1 - a) / (1 + a)), rel=0.05)
    assert measured < 0.1 * np.sqrt(2) * sigma / dt


def test_filter_weights_validate_and_hold_exactly():
    w = filter_weights(10.0, 0.01)
    assert w.decay == pytest.approx(np.exp(-0.1)) and w.decay + w.hold == pytest.approx(1.0)
    for bad in (0.0, -1.0, float("inf"), True):
        with pytest.raises(ValueError, match="filter_rate must be"):
            filter_weights(bad, 0.01)


def test_a_step_leaves_its_state_alone_and_reset_restores_the_selected_envs():
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=3, obs_dtype=np.float64)
    obs = core.reset(seed=2)
    law = RBFAdaptiveController(specs, preset="rl")
    assert law.learning == "filtered" and law.gradient_gain == "covariance" and float(law.gamma[0]) > 0
    state = law.init_state(3)
    for _ in range(5):
        state, tau = law.step(state, obs)
        obs = core.step(tau).obs
    c = state.law.composite
    assert (c.count >= 1).all() and c.sent is not None and np.any(c.regressor)
    fields = ("cov", "torque", "regressor", "last_direct", "last_momentum", "sent", "error")
    snapshot = [state.law.W.copy()] + [getattr(c, f).copy() for f in fields]
    a = law.step(state, obs)
    b = law.step(state, obs)
    np.testing.assert_array_equal(a[1], b[1])  # a pure function of (state, obs)
    for before, now in zip(snapshot, [state.law.W] + [getattr(c, f) for f in fields], strict=True):
        np.testing.assert_array_equal(before, now)
    assert not np.array_equal(a[0].law.composite.cov, c.cov)  # it did learn
    mask = np.array([False, True, False])
    reset = law.reset_state(a[0], mask)
    rc = reset.law.composite
    N = law.network.num_features
    np.testing.assert_array_equal(rc.cov[1], np.broadcast_to(law.covariance * np.eye(N), rc.cov[1].shape))
    np.testing.assert_array_equal(rc.cov[[0, 2]], a[0].law.composite.cov[[0, 2]])
    assert rc.count.tolist()[1] == 0 and not np.any(rc.error[1]) and not np.any(reset.law.W[1])
    # the reset env starts its filters afresh: no least-squares step on its first sample
    after, _ = law.step(reset, obs)
    assert not np.any(after.law.composite.regressor[1]) and not np.any(after.law.composite.error[1])
    assert np.any(after.law.composite.regressor[0]) and np.any(after.law.composite.error[0])


def test_the_first_step_after_a_reset_takes_no_least_squares_step():
    """No period has been held yet: P stays P(0)·I, and without the gradient term Ŵ stays 0."""
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=2, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    for gamma in (1.0, 0.0):
        law = RBFAdaptiveController(specs, preset="rl", gamma=gamma)
        state, _ = law.step(law.init_state(2), obs)
        c = state.law.composite
        N = law.network.num_features
        np.testing.assert_array_equal(c.cov, np.broadcast_to(law.covariance * np.eye(N), c.cov.shape))
        assert not np.any(c.error) and np.any(state.law.W) == (gamma > 0)


def test_the_prediction_error_falls_and_the_estimate_approaches_h():
    """After 3 s on rl the filtered identity is predicted to a few 0.01 N·m, against tens
    in the first periods, and Ŵᵀφ at the law's inputs is within 0.5 N·m of the true H."""
    sc = sync_env.make_scenario("rl", horizon=3.0)
    law = RBFAdaptiveController(sync_env.describe_agents(sc), preset="rl")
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
        if 2 <= k < 7:
            first.append(error)
        if k >= sc.max_steps - 50:
            late.append(error)
            late_h.append(np.abs(law.estimate - h))
        obs = core.step(tau).obs
    assert np.median(late) < 0.05 and np.median(late) < 0.01 * np.median(first)
    assert np.max(late_h) < 0.5


def test_under_measurement_noise_the_rl_preset_stays_near_backstepping():
    """Issue 22 on 4 starts (the 16-start figures: docs/errata.md): under 1e-4 rad /
    1e-3 rad/s noise the filtered law is within 2× backstepping's RMS over 5–10 s, the
    sampled identity's law (rl-sampled) 5× off it."""
    sc = sync_env.make_scenario("rl", noise=NOISE)
    specs = sync_env.describe_agents(sc)
    filtered = run(RBFAdaptiveController(specs, preset="rl"), sc, num_envs=4, seed=3)
    sampled = run(RBFAdaptiveController(specs, preset="rl-sampled"), sc, num_envs=4, seed=3)
    model = run(BacksteppingController(specs, gains="rl"), sc, num_envs=4, seed=3)
    assert not filtered.diverged.any()
    assert np.median(per_start(filtered)) <= 2.0 * np.median(per_start(model))
    assert np.median(per_start(sampled)) >= 5.0 * np.median(per_start(model))


def test_filtered_learning_validates_its_options():
    specs = rl_specs()
    with pytest.raises(ValueError, match="learning must be 'gradient', 'composite' or 'filtered'"):
        RBFAdaptiveController(specs, learning="newton")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="filter_rate must be"):
        RBFAdaptiveController(specs, preset="rl", filter_rate=0.0)
    with pytest.raises(ValueError, match="gradient_gain must be"):
        RBFAdaptiveController(specs, preset="rl", gradient_gain="diagonal")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="use it with learning='composite' or 'filtered'"):
        RBFAdaptiveController(specs, gradient_gain="covariance")  # the working preset: gradient only
    cfg = RBFAdaptiveController(specs, preset="rl").config()
    assert (cfg["learning"], cfg["filter_rate"], cfg["gradient_gain"]) == ("filtered", 10.0, "covariance")
    assert "window" not in cfg and RBFAdaptiveController(specs).config()["gradient_gain"] == "constant"


def test_the_covariance_gain_moves_the_weights_along_p_phi():
    """One gradient step with gradient_gain="covariance" is −dtΓ z (Pφ)ᵀ/P(0): with P = P(0)·I
    (no sample learned yet) it is the paper's constant-gain step, bit for bit up to the sum order."""
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=2, obs_dtype=np.float64)
    obs = core.reset(seed=4)
    options = {"learning": "filtered", "gamma": 2.0, "learn_limit": 0.1, "clip_estimate": False}
    cov_gain = RBFAdaptiveController(specs, preset="rl", **options, gradient_gain="covariance")
    constant = RBFAdaptiveController(specs, preset="rl", **options, gradient_gain="constant")
    a, _ = cov_gain.step(cov_gain.init_state(2), obs)  # the first step learns nothing by RLS
    b, _ = constant.step(constant.init_state(2), obs)
    assert np.any(a.law.W)
    np.testing.assert_allclose(a.law.W, b.law.W, rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_the_rl_preset_meets_issue_22_over_16_starts():
    """Issue 22 over 16 starts (seed 0, never used in tuning): noise-free within 1.2× of
    4.8e-5 rad (the sampled preset's), none diverges; under 1e-4 rad / 1e-3 rad/s noise
    within 2× backstepping's median and maximum."""
    sc = sync_env.make_scenario("rl")
    specs = sync_env.describe_agents(sc)
    clean = run(RBFAdaptiveController(specs, preset="rl"), sc, num_envs=16, seed=0)
    assert not clean.diverged.any() and np.median(per_start(clean)) <= 1.2 * 4.8e-5
    noisy_sc = sync_env.make_scenario("rl", noise=NOISE)
    noisy = per_start(run(RBFAdaptiveController(specs, preset="rl"), noisy_sc, num_envs=16, seed=0))
    model = per_start(run(BacksteppingController(specs, gains="rl"), noisy_sc, num_envs=16, seed=0))
    assert np.median(noisy) <= 2.0 * np.median(model) and noisy.max() <= 2.0 * model.max()


@pytest.mark.slow
def test_the_gradient_term_with_the_covariance_gain_is_stable_where_the_constant_gain_is_not():
    """Γ = 30 (30× the preset's) with the covariance gain: no start of 16 diverges and the
    RMS stays within 1.2× of 4.8e-5 rad (measured: median 4.9e-5); the paper's constant
    gain at Γ = 3 pulls against the least-squares step (measured: median 2.2e-4, worst
    5.5e-4; on seed 11 it lost the leader, 0.40 rad)."""
    sc = sync_env.make_scenario("rl")
    specs = sync_env.describe_agents(sc)
    strong = per_start(run(RBFAdaptiveController(specs, preset="rl", gamma=30.0), sc, num_envs=16, seed=0))
    assert np.median(strong) <= 1.2 * 4.8e-5 and np.all(strong < 1e-4)
    constant = RBFAdaptiveController(specs, preset="rl", gamma=3.0, gradient_gain="constant")
    assert np.median(per_start(run(constant, sc, num_envs=16, seed=0))) >= 3.0 * np.median(strong)


def test_the_identity_from_angle_differences_starts_a_period_later():
    """identity_velocity="differences": the first sample gives no midpoint, the second
    starts the filters, the third takes the first least-squares step."""
    specs = rl_specs()
    core = SyncCore(sync_env.make_scenario("rl"), num_envs=2, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    law = RBFAdaptiveController(specs, preset="rl", gamma=0.0, identity_velocity="differences")
    state, learned = law.init_state(2), []
    for _ in range(4):
        state, tau = law.step(state, obs)
        learned.append(bool(np.any(state.law.W)))
        obs = core.step(tau).obs
    assert learned == [False, False, True, True]
    assert law.config()["identity_velocity"] == "differences"
    with pytest.raises(ValueError, match="identity_velocity must be 'measured' or 'differences'"):
        RBFAdaptiveController(specs, preset="rl", identity_velocity="estimated")  # type: ignore[arg-type]


def test_under_encoder_sensing_the_identity_from_angle_differences_keeps_the_accuracy():
    """Velocities estimated from 17-bit encoder counts (MeasurementNoise.preset("encoder")):
    the identity on the measured velocities learns the estimator's errors (measured on 4
    starts: 4.3e-3 rad RMS over 5–10 s), the one on the angles' differences does not
    (2.8e-4; backstepping 1.0e-4)."""
    sc = sync_env.make_scenario("rl", noise=MeasurementNoise.preset("encoder"))
    specs = sync_env.describe_agents(sc)
    measured = run(RBFAdaptiveController(specs, preset="rl"), sc, num_envs=4, seed=3)
    differences = run(
        RBFAdaptiveController(specs, preset="rl", identity_velocity="differences"), sc, num_envs=4, seed=3
    )
    model = run(BacksteppingController(specs, gains="rl"), sc, num_envs=4, seed=3)
    assert not differences.diverged.any()
    assert np.median(per_start(differences)) <= 4.0 * np.median(per_start(model))
    assert np.median(per_start(measured)) >= 5.0 * np.median(per_start(differences))


@pytest.mark.slow
def test_the_ur5_preset_stays_below_1e_2_rad_under_measurement_noise():
    """Issue 22 on one start (16 of seed 0: 1.3e-3 to 3.7e-3 rad, docs/errata.md 27):
    under 1e-4 rad / 1e-3 rad/s noise the largest error after 5 s is below 1e-2 rad."""
    pytest.importorskip("pinocchio", reason="the urdf extra is not installed")
    sc = sync_env.make_scenario("ur5", noise=NOISE)
    law = RBFAdaptiveController(sync_env.describe_agents(sc), preset="ur5")
    assert law.network.num_features == 126 and law.learning == "filtered"
    r = run(law, sc, num_envs=1, seed=5)
    assert not r.diverged.any()
    assert metrics.tracking_error(r)[r.t >= 5.0].max() < 1e-2
