"""The laws converge as docs/theory/index.md says: end-to-end runs through the experiment runner and
its metrics (so, unlike the controllers' unit tests, these import ``baselines``)."""

from __future__ import annotations

import numpy as np
import pytest
import sync_env.agents as agents
from sync_env.agents import BacksteppingController, PDController, RBFAdaptiveController, sampling_ratio
from sync_env.agents.rbf_network import paper_network
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

import sync_env
from sync_env.leader import SinusoidLeader

ALL_BROADCAST = {"position": "all"}


# ----------------------------------------------------------------------------- backstepping


@pytest.fixture(scope="module")
def paper_case():
    sc = sync_env.make_scenario("paper")
    return run(BacksteppingController(sync_env.describe_agents(sc)), sc)


def test_default_backstepping_converges_in_the_paper_case(paper_case):
    """Tracking error under 1e-5 rad by t = 3 s and kept there to 20 s; the reference
    behaviour of docs/theory/index.md §Backstepping at 1 s, for the settling time and the peak torque."""
    r = paper_case
    track = metrics.network(metrics.tracking_error(r))[:, 0]
    assert metrics.max_after(r.t, track, 3.0) < 1e-5
    assert 5e-4 < metrics.value_at(r.t, track, [1.0])[0] < 1e-3  # reference ≈ 7e-4
    assert metrics.settling_time(r.t, track, 1e-3) == pytest.approx(0.94, abs=0.02)
    assert metrics.peak_torque(r).max() == pytest.approx(737, abs=1.0)  # at t = 0
    assert np.nanmax(metrics.sync_error(r)[r.t >= 3.0]) < 1e-5


def test_lyapunov_function_never_increases(paper_case):
    """V(t) of docs/theory/index.md §Backstepping decreases at every control step while it is above the floor
    that sampling leaves (V ≈ 1e-14 rad² here); any later increase is within 1e-12·V(0)."""
    V = paper_case.signals["V"][:, 0]
    dV = np.diff(V)
    assert V[0] > 10  # the paper's start is far from the leader
    assert np.all(dV[V[:-1] > 1e-10] < 0)
    assert np.all(dV <= 1e-12 * V[0])
    assert V[-1] < 1e-12


@pytest.mark.slow
def test_plain_zero_order_hold_leaves_a_floor_proportional_to_dt():
    """Without hold compensation the half-period lag of the hold leaves ≈ 1e-4 rad at
    1 kHz (linear in dt); the compensation removes 99% of it."""
    sc = sync_env.make_scenario("paper", horizon=6.0)
    specs = sync_env.describe_agents(sc)
    plain = run(BacksteppingController(specs, hold_compensation=False), sc)
    comp = run(BacksteppingController(specs), sc)
    floor = {
        k: metrics.max_after(r.t, metrics.network(metrics.tracking_error(r))[:, 0], 4.0)
        for k, r in (("plain", plain), ("comp", comp))
    }
    assert 5e-5 < floor["plain"] < 3e-4
    assert floor["comp"] < 0.01 * floor["plain"]


def test_table1_is_unstable_on_the_rl_preset_and_rl_gains_converge():
    sc = sync_env.make_scenario("rl")
    specs = sync_env.describe_agents(sc)
    with pytest.warns(UserWarning, match="sampled-data limit"):
        table1 = BacksteppingController(specs, gains="paper")
    assert sampling_ratio(specs, table1.k, table1.k_z).max() > 2
    bad = run(table1, sc, num_envs=4, seed=3)
    tuned = run(BacksteppingController(specs, gains="rl"), sc, num_envs=4, seed=3)
    late = {
        k: metrics.max_after(r.t, metrics.network(metrics.tracking_error(r)), 5.0)
        for k, r in (("bad", bad), ("tuned", tuned))
    }
    assert np.all(late["bad"] > 0.01)  # chattering at the 50 N·m limit
    assert metrics.clip_fraction(bad).mean() > 0.3
    assert not tuned.diverged.any()
    assert np.all(late["tuned"] < 1e-3)


# ----------------------------------------------------------------------------- RBF


def test_paper_network_is_switched_off():
    """Two Gaussians at 100 with γ² = 50 give φ ≈ 1e-259 at every reachable input."""
    net = paper_network(2)
    x = np.random.default_rng(0).uniform(-3, 3, (1000, 6))  # far beyond |q|, |q̇| reached
    phi = net.features(x)
    assert phi.max() < 1e-230
    assert net.features(np.zeros((1, 6)))[0, 0] == pytest.approx(np.exp(-600.0), rel=1e-9)  # ≈ 2.6e-261
    sc = sync_env.make_scenario("paper", horizon=2.0, broadcast=ALL_BROADCAST)
    r = run(RBFAdaptiveController(sync_env.describe_agents(sc), preset="paper", variant="paper"), sc)
    assert np.nanmax(r.signals["weight_norm"]) < 1e-250


@pytest.fixture(scope="module")
def adaptive_runs():
    sc = sync_env.make_scenario("paper", horizon=10.0)
    specs = sync_env.describe_agents(sc)
    learning = RBFAdaptiveController(specs)
    return learning, run(learning, sc), run(RBFAdaptiveController(specs, gamma=0.0), sc)


def test_working_network_beats_its_own_network_switched_off(adaptive_runs):
    _, on, off = adaptive_runs
    window = (6.3, 10.0)  # after one period of the leader (2π s)
    rms_on = metrics.rms_tracking(on, window).max()
    rms_off = metrics.rms_tracking(off, window).max()
    assert rms_on < 0.05 * rms_off
    w = on.signals["weight_norm"][:, 0]  # (K+1, m)
    assert np.all(w[0] == 0) and np.all(w[-1] > 1.0)  # it learned something
    assert np.all(off.signals["weight_norm"] == 0)
    # after one period the network, not the feedback, supplies the torque: Ŵᵀφ ≈ τ
    late = on.t[:-1] >= 6.3
    tau, part = on.tau[late, 0], on.signals["estimate"][1:][late, 0]
    assert np.sqrt(np.mean((tau - part) ** 2)) < 0.05 * np.sqrt(np.mean(tau**2))


def test_weights_save_restore_and_reset(adaptive_runs, tmp_path):
    learned, _, _ = adaptive_runs
    path = learned.save_weights(tmp_path / "w.npz")
    with pytest.raises(FileExistsError):
        learned.save_weights(path)
    specs = learned.specs
    fresh = RBFAdaptiveController(specs)
    fresh.load_weights(path, num_envs=3)
    assert fresh.weights.shape == (3, *learned.weights.shape[1:])
    np.testing.assert_array_equal(fresh.weights[2], learned.weights[0])
    # a masked reset returns only the chosen env to the loaded Ŵ(0)
    fresh.weights[:] += 1.0
    fresh.reset(mask=np.array([False, True, False]))
    np.testing.assert_array_equal(fresh.weights[1], learned.weights[0])
    np.testing.assert_array_equal(fresh.weights[0], learned.weights[0] + 1.0)
    with pytest.raises(ValueError, match="different network"):
        small = agents.grid_network(("q",), 2, {"q": (-1.0, 1.0, 3)})
        RBFAdaptiveController(specs, network=small).load_weights(path)
    # corrupt or poisoned files are refused with the path in the message
    with np.load(path) as data:
        arrays = dict(data)
    arrays["weights"] = arrays["weights"].copy()
    arrays["weights"][0, 0, 0, 0] = np.nan
    poisoned = tmp_path / "nan.npz"
    np.savez(poisoned, **arrays)
    truncated = tmp_path / "cut.npz"
    truncated.write_bytes(path.read_bytes()[:100])
    missing = tmp_path / "missing.npz"
    np.savez(missing, weights=arrays["weights"])
    for bad, match in (
        (poisoned, "not a finite"),
        (truncated, "not an RBF weight file"),
        (missing, "network"),
    ):
        with pytest.raises(ValueError, match=match) as info:
            RBFAdaptiveController(specs).load_weights(bad)
        assert str(bad) in str(info.value)


# ----------------------------------------------------------------------------- PD


def test_pd_converges_to_its_gravity_bound():
    """With the leader at rest the PD law settles where −K_p ξ = g(q) (no gravity
    compensation), so ‖e‖∞ ≤ ‖H⁻¹‖∞ · max|g| / K_p = 0.24 rad with max|g| = 23.9 N·m."""
    hold = SinusoidLeader(amplitude=(0.0, 0.0), offset=(0.3, -0.4))
    sc = sync_env.make_scenario("paper", leader=hold, horizon=6.0)
    r = run(PDController(sync_env.describe_agents(sc)), sc)
    gmax = 1.8 * 9.81 * 1.0 + 0.8 * 9.81 * 0.8  # (m1 + m2) g0 l1 + m2 g0 l2, N·m
    bound = agents.quasi_static_bound(sc.graph.h_matrix, 400.0, gmax)
    assert bound == pytest.approx(0.24, abs=0.005)
    final = np.abs(r.q[-1, 0] - r.q0[-1]).max()
    assert 0.01 < final < bound  # bounded, but not zero: gravity is not compensated
    assert np.abs(r.qd[-1]).max() < 1e-4  # at rest: converged to the equilibrium
    xi = sc.graph.h_matrix @ (r.q[-1, 0] - r.q0[-1])
    # the equilibrium of τ = −K_p ξ against gravity, to 0.01 N·m (still creeping in)
    np.testing.assert_allclose(-400.0 * xi, sc.model.gravity(r.q[-1, 0], sc.plant_params), atol=0.01)


def test_pd_on_the_paper_trajectory_stays_bounded():
    """On the moving trajectory the PD error is bounded (≤ 0.6 rad) but far from the
    model-based laws (it never enters 1e-3 rad)."""
    sc = sync_env.make_scenario("paper", horizon=8.0)
    r = run(PDController(sync_env.describe_agents(sc)), sc)
    track = metrics.network(metrics.tracking_error(r))[:, 0]
    assert track.max() < 0.6
    assert track[r.t >= 2].min() > 1e-3
