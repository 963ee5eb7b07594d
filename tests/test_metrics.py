"""The metrics module on hand-made rollouts whose answers are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest
from sync_env.agents import BacksteppingController
from sync_env.baselines import metrics
from sync_env.baselines.runner import Rollout, run

import sync_env


def rollout(q: np.ndarray, q0: np.ndarray, tau: np.ndarray | None = None, dt: float = 0.1, **kw) -> Rollout:
    """A Rollout of the paper scenario with given q (K+1, B, 3, 2) and q0 (K+1, 2)."""
    K1, B = q.shape[:2]
    tau = np.zeros((K1 - 1, B, 3, 2)) if tau is None else tau
    return Rollout(
        scenario=sync_env.make_scenario("paper"),
        t=np.arange(K1) * dt,
        q=q,
        qd=kw.get("qd", np.zeros_like(q)),
        q0=q0,
        qd0=kw.get("qd0", np.zeros_like(q0)),
        tau=tau,
        tau_cmd=tau,
        clipped=kw.get("clipped", np.zeros((K1 - 1, B, 3), dtype=bool)),
        signals={},
        diverged_at=np.full(B, np.nan),
        returns=np.zeros((B, 3)),
        dt=dt,
    )


def test_tracking_sync_and_velocity_errors_are_infinity_norms():
    q = np.zeros((1, 1, 3, 2))
    q[0, 0] = [[0.1, -0.3], [0.0, 0.2], [0.05, 0.05]]
    qd = np.zeros_like(q)
    qd[0, 0, 1] = [1.0, -2.0]
    r = rollout(q, np.array([[0.0, 0.1]]), qd=qd)
    np.testing.assert_allclose(metrics.tracking_error(r)[0, 0], [0.4, 0.1, 0.05])
    np.testing.assert_allclose(metrics.velocity_error(r)[0, 0], [0.0, 2.0, 0.0])
    # paper graph: 1–3 and 2–3 are the only links
    np.testing.assert_allclose(metrics.sync_error(r)[0, 0], [0.35, 0.15, 0.35])
    assert metrics.network(metrics.tracking_error(r))[0, 0] == pytest.approx(0.4)


def test_settling_time_rms_and_time_lookups():
    t = np.arange(11) * 0.1
    err = np.array([1.0, 0.5, 0.2, 0.05, 0.3, 0.01, 0.01, 0.0, 0.0, 0.0, 0.0])
    assert metrics.settling_time(t, err, 0.1) == pytest.approx(0.5)  # leaves again at 0.4 s
    assert metrics.settling_time(t, err, 2.0) == 0.0
    assert metrics.settling_time(t, np.r_[err[:-1], 1.0], 0.1) == np.inf
    assert metrics.settling_time(t, np.r_[err[:-1], np.nan], 0.1) == np.inf  # diverged
    assert metrics.value_at(t, err, [0.3])[0] == 0.05
    assert metrics.max_after(t, err, 0.35) == 0.3
    with pytest.raises(ValueError, match="within the run"):
        metrics.value_at(t, err, [2.0])
    # RMS over a window: q_i − q0 is 0.3 on one joint of every follower, 0 on the other
    q = np.zeros((11, 1, 3, 2))
    q[:, :, :, 0] = 0.3
    r = rollout(q, np.zeros((11, 2)))
    np.testing.assert_allclose(metrics.rms_tracking(r, (0.2, 0.8)), 0.3 / np.sqrt(2))
    np.testing.assert_allclose(metrics.rms_sync(r, (0.0, 1.0)), 0.0)
    with pytest.raises(ValueError, match="start < end"):
        metrics.rms_tracking(r, (0.5, 0.2))


def test_effort_peak_and_clip_fraction_under_a_zero_order_hold():
    """Held torques integrate exactly: ∫‖τ‖² dt = Σ_k ‖τ_k‖² dt."""
    K, dt = 4, 0.25
    tau = np.zeros((K, 1, 3, 2))
    tau[:, 0, 0] = [3.0, 4.0]  # ‖τ‖² = 25 over 1 s
    tau[2, 0, 2, 1] = -7.0
    clipped = np.zeros((K, 1, 3), dtype=bool)
    clipped[2, 0, 2] = True
    r = rollout(np.zeros((K + 1, 1, 3, 2)), np.zeros((K + 1, 2)), tau, dt=dt, clipped=clipped)
    np.testing.assert_allclose(metrics.effort(r)[0], [25.0, 0.0, 49.0 * dt])
    np.testing.assert_allclose(metrics.peak_torque(r)[0], [4.0, 0.0, 7.0])
    np.testing.assert_allclose(metrics.clip_fraction(r)[0], [0.0, 0.0, 0.25])


def test_lyapunov_matches_its_definition():
    """At rest on q̇0 = 0 with z = q̇ + kξ, V = ½eᵀ(H⊗I)e + Σ z_iᵀM_i z_i/(2p_i)."""
    sc = sync_env.make_scenario("paper")
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.5, 0.5, (1, 1, 3, 2))
    qd = rng.uniform(-1, 1, (1, 1, 3, 2))
    q0, qd0 = np.array([[0.2, -0.1]]), np.array([[0.3, 0.4]])
    r = rollout(q, q0, qd=qd, qd0=qd0)
    k, p = np.array([50.0, 40.0, 40.0]), np.array([100.0, 100.0, 200.0])
    H = sc.graph.h_matrix
    e = q[0, 0] - q0[0]
    expected = 0.5 * sum(H[i, j] * e[i] @ e[j] for i in range(3) for j in range(3))
    for i in range(3):
        z = qd[0, 0, i] - (qd0[0] - k[i] * (H[i] @ e))
        M = sc.model.mass_matrix(q[0, 0, i], sc.plant_params[i])
        expected += z @ M @ z / (2 * p[i])
    assert metrics.lyapunov(r, k, p)[0, 0] == pytest.approx(expected, rel=1e-12)


def test_summary_keys_units_and_per_follower_shapes():
    sc = sync_env.make_scenario("paper", horizon=1.0)
    r = run(BacksteppingController(sync_env.describe_agents(sc)), sc, num_envs=2)
    s = metrics.summarize(r, times=(0.5, 1.0), tol=1e-2)
    per = metrics.follower_summary(r, times=(0.5, 1.0), tol=1e-2)
    assert {"tracking_at_0.5s", "tracking_max_after_1s", "settling_time_0.01", "effort"} <= set(s)
    assert all(v.shape == (2,) for v in s.values())
    assert all(v.shape == (2, 3) for v in per.values())
    np.testing.assert_allclose(s["tracking_at_1s"], per["tracking_at_1s"].max(axis=1))
    np.testing.assert_allclose(s["effort"], per["effort"].sum(axis=1))
    assert metrics.metric_unit("settling_time_0.01") == "s"
    assert metrics.metric_unit("tracking_at_0.5s") == "rad"
    assert metrics.metric_unit("effort") == "N²·m²·s"
    assert "V" in r.signals and r.signals["V"].shape == (len(r.t), 2)


def test_runner_records_divergence_and_stride():
    """A policy that pushes the arms past the speed bound: the env is marked diverged
    and later samples are NaN; with stride the samples are every stride-th step."""
    sc = sync_env.make_scenario("paper", horizon=2.0, speed_bound=5.0)

    def push(obs: np.ndarray) -> np.ndarray:
        return np.full((obs.shape[0], 3, 2), 400.0)

    r = run(push, sc, num_envs=2, stride=10)
    assert r.diverged.all()
    step = np.searchsorted(r.t, r.diverged_at[0])
    assert np.all(np.isnan(r.q[step + 1 :])) and np.all(np.isfinite(r.q[:step]))
    assert r.t[1] == pytest.approx(10 * sc.dt)
    assert metrics.settling_time(r.t, metrics.network(metrics.tracking_error(r)), 1.0)[0] == np.inf
    with pytest.raises(ValueError, match="must return torques of shape"):
        run(lambda obs: np.zeros((1, 3)), sc)
    with pytest.raises(ValueError, match="multiple of stride"):
        run(push, sc, stride=7)


def test_sync_metrics_and_lyapunov_use_the_graph_in_force_under_switching_topology() -> None:
    """After a switch to a line graph 1–2–3 the sync error of follower 1 is its distance
    to follower 2 (its neighbour now), not to follower 3 (its neighbour before)."""
    from sync_env import TopologySchedule, graph

    line = graph.line(3, pinned=[0])
    sc = sync_env.make_scenario("paper", topology=TopologySchedule(((0.05, line),)), horizon=0.1)
    r = run(lambda obs: np.zeros((obs.shape[0], 3, 2)), sc, seed=0)
    err = metrics.sync_error(r)[:, 0]  # (K+1, m)
    q = r.q[:, 0]
    inf = lambda a: np.max(np.abs(a), axis=-1)  # noqa: E731
    before, after = r.t < 0.05 - 1e-12, r.t >= 0.05 - 1e-12
    np.testing.assert_allclose(err[before, 0], inf(q[before, 0] - q[before, 2]))  # paper graph: 1–3
    np.testing.assert_allclose(err[after, 0], inf(q[after, 0] - q[after, 1]))  # line graph: 1–2
    np.testing.assert_allclose(
        err[after, 1], np.maximum(inf(q[after, 1] - q[after, 0]), inf(q[after, 1] - q[after, 2]))
    )
    # V(t) uses H = L + B of the graph in force
    k, p = np.full(3, 2.0), np.full(3, 5.0)
    V = metrics.lyapunov(r, k, p)[:, 0]
    e = r.q[:, 0] - r.q0[:, None, :]
    for t_index in (0, len(r.t) - 1):
        g = sc.graph if r.t[t_index] < 0.05 else line
        H = g.h_matrix
        xi = H @ e[t_index]
        z = r.qd[t_index, 0] - (r.qd0[t_index] - k[:, None] * xi)
        M = sc.model.mass_matrix(r.q[t_index, 0], sc.plant_params)
        expected = 0.5 * np.sum(e[t_index] * xi) + np.sum(np.einsum("mi,mij,mj->m", z, M, z) / (2 * p))
        assert V[t_index] == pytest.approx(expected, rel=1e-12)
