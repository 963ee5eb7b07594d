"""The laws on directed graphs, end to end: backstepping synchronises on a directed ring
with one pinned follower, a directed tree and a random digraph on the `paper` (1 kHz,
Table 1 gains) and `rl` (100 Hz, gains="rl") presets; its Lyapunov certificate holds
there and fails, with the run, where the coupling gain is too large for a digraph; the
benchmark's predicted rate is the slow mode of the digraph."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from sync_env.agents import (
    BacksteppingController,
    ComputedTorqueController,
    PDController,
    PIDController,
)
from sync_env.agents.backstepping import inertia_range
from sync_env.agents.lyapunov import Certificate, certificate, lyapunov_rate, slow_mode_rate
from sync_env.baselines import metrics
from sync_env.baselines.benchmark.runner import graph_facts, predicted_rate
from sync_env.baselines.runner import run

import sync_env
from sync_env import graph

DIGRAPHS = {
    "directed ring": lambda: graph.directed_ring(5),  # follower 0 pinned
    "directed tree": lambda: graph.directed_tree(7),  # the root pinned
    "random digraph": lambda: graph.random_digraph(6, seed=0),
}
SPREAD = {"q": [0.0, 0.0], "q_spread": 0.35, "qd_spread": 0.0}  # ±20°: the paper's starts are for 3 arms


def _scenario(preset: str, g: graph.Graph, **fields):
    extra = {"initial": SPREAD} if preset == "paper" else {}  # rl draws its own starts
    return sync_env.make_scenario(preset, graph=g, **{"horizon": 10.0, **extra, **fields})


def _tracking(r) -> np.ndarray:
    return metrics.network(metrics.tracking_error(r))  # (samples, B), rad


@pytest.mark.slow  # 6 runs of 10 s, two envs each
@pytest.mark.parametrize("preset", ["paper", "rl"])
@pytest.mark.parametrize("name", list(DIGRAPHS))
def test_backstepping_synchronises_on_digraphs(preset: str, name: str) -> None:
    """Below 1e-3 rad from 5 s to 10 s for two random starts, with the presets' gains,
    and the Lyapunov certificate holds (with s = 0, the V the runner records)."""
    g = DIGRAPHS[name]()
    sc = _scenario(preset, g)
    law = BacksteppingController(sync_env.describe_agents(sc), gains=preset)
    heavy = [inertia_range(s)[1] for s in law.specs]
    assert certificate(g.h_matrix, law.k, law.p, law.k_z, heavy, s=0.0).holds
    r = run(law, sc, num_envs=2, seed=1)
    assert np.all(np.isnan(r.diverged_at))
    late = metrics.max_after(r.t, _tracking(r), 5.0)
    assert np.all(late < 1e-3), late
    if preset == "paper":  # the 1 kHz loop gets far below: the hold floor is ≈ 1e-6 rad
        assert np.all(late < 1e-5), late


def test_the_weighted_lyapunov_function_never_increases_on_a_directed_ring() -> None:
    """V_0 = ½ eᵀ(Q⊗I)e + Σ P_i z_iᵀM_iz_i/(2p_i) (sync_env.baselines.metrics.lyapunov on a
    digraph) decreases at every control step while it is above the sampling floor."""
    sc = _scenario("paper", graph.directed_ring(5), horizon=2.0)
    r = run(BacksteppingController(sync_env.describe_agents(sc)), sc, seed=0)
    V = r.signals["V"][:, 0]
    dV = np.diff(V)
    assert V[0] > 1.0
    assert np.all(dV[V[:-1] > 1e-9] < 0)
    assert np.all(dV <= 1e-12 * V[0])


@pytest.mark.slow  # two 4 s runs at 1 kHz
def test_too_large_a_coupling_gain_breaks_a_digraph_but_not_its_undirected_ring() -> None:
    """k = 10, p = 400, k_z = 5: on the undirected ring any positive gains converge; on the
    directed ring the certificate fails and so does the law (it diverges), as the modes of
    the linearised loop with complex eigenvalues of H predict."""
    gains = {"k": 10.0, "p": 400.0, "k_z": 5.0}
    results = {}
    for name, g in (("undirected", graph.ring(5)), ("directed", graph.directed_ring(5))):
        sc = _scenario("paper", g, horizon=4.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # divergence warnings of the run
            r = run(BacksteppingController(sync_env.describe_agents(sc), **gains), sc, seed=0)
        results[name] = (certificate(g.h_matrix, 10.0, 400.0, 5.0, 3.975), r)
    cert, r = results["undirected"]
    assert cert.holds and np.isnan(r.diverged_at[0])
    assert metrics.max_after(r.t, _tracking(r), 3.0)[0] < 0.05
    cert, r = results["directed"]
    assert not cert.holds and cert.margin < 0
    assert r.diverged_at[0] < 4.0


def test_the_certificate_on_an_undirected_graph_is_the_undirected_proof() -> None:
    """On a symmetric H, P = 1, Q = H and s = 0 give V of the undirected proof, whose S(0)
    is block diagonal (HKH, diag(k_z/p)): positive definite for any positive gains."""
    H = graph.paper_graph().h_matrix
    for k, p, k_z in ((50.0, 100.0, 25.0), (1.0, 1e4, 0.1), (200.0, 1e-3, 50.0)):
        c = certificate(H, k, p, k_z, 3.975, s=0.0)
        expected = min(np.linalg.eigvalsh(k * H @ H)[0], k_z / p)
        assert c.holds and c.margin == pytest.approx(expected, rel=1e-9)
    assert isinstance(certificate(H, 50.0, 100.0, 25.0, 3.975), Certificate)
    with pytest.raises(ValueError, match="p must be finite and > 0"):
        certificate(H, 1.0, 0.0, 1.0, 1.0)
    with pytest.raises(
        ValueError, match=r"k must be one number or one per follower \(3,\), got shape \(2,\)"
    ):
        certificate(H, [1.0, 2.0], 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="s must be a finite number >= 0"):
        certificate(H, 1.0, 1.0, 1.0, 1.0, s=-1.0)


def test_the_certificate_is_a_lyapunov_derivative() -> None:
    """V̇_s = −xᵀS(s)x: finite differences of V_s along the exact linear part of the
    closed loop (frozen M = μI, C = 0) match −xᵀSx (the Coriolis terms cancel by
    skew-symmetry in the real loop)."""
    g = graph.random_digraph(5, seed=3)
    H, m = g.h_matrix, 5
    k, p, k_z, mu, s = 7.0, 30.0, 4.0, 2.0, 0.3
    P = g.lyapunov_weights
    Q = g.lyapunov_matrix
    X = Q + s * np.diag(P / k)
    rng = np.random.default_rng(0)
    e, z = rng.normal(size=m), rng.normal(size=m)
    e_dot = z - k * H @ e
    z_dot = (-k_z * z - p * H @ e) / mu
    V_dot = e @ X @ e_dot + np.sum(P / p * mu * z * z_dot)
    # S(s) as certificate builds it, through its margin at two test vectors
    from sync_env.agents import lyapunov as ly

    c = ly.certificate(H, k, p, k_z, mu, s=s)
    PH = P[:, None] * H
    W = 0.5 * (PH - PH.T)
    QKH = Q @ (k * H)
    S = np.block(
        [
            [0.5 * (QKH + QKH.T) + s * Q, -0.5 * (W + s * np.diag(P / k))],
            [-0.5 * (W + s * np.diag(P / k)).T, np.diag(P * k_z / p)],
        ]
    )
    x = np.concatenate([e, z])
    assert V_dot == pytest.approx(-x @ S @ x, rel=1e-12)
    assert c.margin == pytest.approx(np.linalg.eigvalsh(S)[0], rel=1e-12)


def test_predicted_rates_on_a_digraph() -> None:
    """The slow mode is min Re λ(GH), G = k + p/k_z; the Lyapunov bound
    λmin(½(PH + HᵀP))·min G_i/P_i lies below it; both are capped by the z-loop."""
    g = graph.directed_ring(10)
    sc = _scenario("paper", g)
    law = BacksteppingController(sync_env.describe_agents(sc))
    G = 40.0 + 100.0 / 20.0
    slow = float(np.linalg.eigvals(G * g.h_matrix).real.min())
    assert slow_mode_rate(g.h_matrix, np.full(10, G)) == pytest.approx(slow, rel=1e-12)
    assert predicted_rate(law, sc) == pytest.approx(slow)  # 3.17 1/s, below the z-loop's 5.03
    bound = lyapunov_rate(g.h_matrix, np.full(10, G))
    assert bound == pytest.approx(np.linalg.eigvalsh(g.lyapunov_matrix)[0] * G)  # max P = 1
    assert 0 < bound < slow
    assert predicted_rate(law, sc, lyapunov=True) == pytest.approx(bound)
    assert graph_facts(sc)["lambda_min_H"] == pytest.approx(np.linalg.eigvals(g.h_matrix).real.min())
    ct = ComputedTorqueController(law.specs)
    assert predicted_rate(ct, sc) == pytest.approx(ct.convergence_rate(g.h_matrix))
    assert predicted_rate(ct, sc, lyapunov=True) is None


@pytest.mark.parametrize("mode", ["padded", "aggregated"])
def test_every_law_runs_on_a_digraph(mode: str) -> None:
    """PD, PID and computed torque run as they are on in-neighbours; each stays finite
    over half a second of the rl preset, and backstepping agrees between the two
    observation modes. (On the random digraph the rl computed-torque gains pass the
    sampled limit dt·K_d·(d_i + b_i) < 1 at follower 1, where d_1 + b_1 = 3.67, and warn.)"""
    g = graph.directed_ring(5)
    sc = sync_env.make_scenario("rl", graph=g, horizon=0.5, neighbour_obs=mode)
    specs = sync_env.describe_agents(sc)
    for law in (
        PDController(specs, preset="rl"),
        PIDController(specs, preset="rl"),
        ComputedTorqueController(specs, preset="rl"),
        BacksteppingController(specs, gains="rl"),
    ):
        r = run(law, sc, num_envs=2, seed=0)
        assert np.all(np.isnan(r.diverged_at)) and np.all(np.isfinite(r.tau))
    padded = run(BacksteppingController(specs, gains="rl"), sc.replace(neighbour_obs="padded"), seed=0)
    agg = run(BacksteppingController(specs, gains="rl"), sc.replace(neighbour_obs="aggregated"), seed=0)
    np.testing.assert_allclose(agg.q, padded.q, atol=1e-9)


@pytest.mark.slow  # compiles the switching-topology kernels: ≈ 50 s on a loaded machine
def test_the_weighted_lyapunov_function_follows_a_switching_digraph() -> None:
    """Under a schedule directed ring → directed tree, V at each sample uses the P, Q and
    H of the graph in force (the definition, evaluated by hand at one sample each side)."""
    from sync_env.topology import TopologySchedule

    ring, tree = graph.directed_ring(4), graph.directed_tree(4, branching=1)
    sc = sync_env.make_scenario("rl", graph=ring, topology=TopologySchedule(((0.5, tree),)), horizon=1.0)
    law = BacksteppingController(sync_env.describe_agents(sc), gains="rl")
    r = run(law, sc, seed=2)
    V = metrics.lyapunov(r, law.k, law.p)[:, 0]
    M = sc.model.mass_matrix(r.q[:, 0], sc.plant_params)
    for t, g in ((0.3, ring), (0.8, tree)):
        k = int(np.argmin(np.abs(r.t - t)))
        e = r.q[k, 0] - r.q0[k]  # (m, n)
        xi = g.h_matrix @ e
        z = r.qd[k, 0] - (r.qd0[k] - law.k[:, None] * xi)
        kinetic = np.einsum("mi,mij,mj->m", z, M[k], z) * g.lyapunov_weights / (2 * law.p)
        expected = 0.5 * np.einsum("in,ij,jn->", e, g.lyapunov_matrix, e) + kinetic.sum()
        assert V[k] == pytest.approx(expected, rel=1e-10)
