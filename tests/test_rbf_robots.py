"""The RBF law on the robot scenarios: per-joint grid ranges, the leader-region network
(sync_env.agents.rbf_network.leader_network) and the ur5 row of ``sync-env reproduce``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sync_env.agents.rbf_network import grid_network, leader_network, working_network


def test_scalar_ranges_build_the_same_network_as_before() -> None:
    # one (low, high) per joint that repeats the scalar gives the identical features
    n = 3
    scalar = working_network(n)
    per_joint = grid_network(
        ("q", "qd", "alpha", "alpha_dot"),
        n,
        {
            "q": ([-1.0] * n, [1.0] * n, 5),
            "qd": (np.full(n, -2.5), np.full(n, 2.5), 3),
            "alpha": (-2.5, 2.5, 1),
            "alpha_dot": (-20.0, 20.0, 5),
        },
        structure="joint+additive",
    )
    assert per_joint.signature() == scalar.signature()


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 7),
    centre=st.floats(-3.0, 3.0),
    half=st.floats(0.01, 1.0),
    qd=st.floats(0.0, 3.0),
    qdd=st.floats(0.0, 10.0),
)
def test_leader_network_covers_the_leader_range(
    n: int, centre: float, half: float, qd: float, qdd: float
) -> None:
    lo = centre - half + 0.1 * np.arange(n)
    hi = lo + 2 * half
    net = leader_network(lo, hi, qd, qdd)
    assert net.num_features == 89 * n
    joint = net.blocks[0]  # joint 0's grid over (q, q̇, α, α̇)
    assert joint.axes[0][0] == pytest.approx(lo[0] - 0.2) and joint.axes[0][-1] == pytest.approx(hi[0] + 0.2)
    # every joint's q axis spans its own range, and the leader's corners are well inside
    for c in range(n):
        assert net.blocks[c].axes[0][0] < lo[c] and net.blocks[c].axes[0][-1] > hi[c]
    x = np.concatenate([hi, np.full(n, qd), np.full(n, qd), np.full(n, qdd)])
    assert np.sum(net.features(x) ** 2) > 0.1 * n


@pytest.mark.parametrize(
    "bad",
    [
        dict(q_low=[0.0, 1.0], q_high=[1.0]),
        dict(q_low=[1.0], q_high=[0.0]),
        dict(q_low=[np.nan], q_high=[0.0]),
        dict(q_low=[0.0], q_high=[1.0], q_margin=0.0),
    ],
)
def test_leader_network_rejects_bad_ranges(bad: dict) -> None:
    kwargs = {"qd_max": 1.0, "qdd_max": 1.0, **bad}
    with pytest.raises(ValueError, match="q_"):
        leader_network(**kwargs)


def test_grid_network_rejects_a_range_of_the_wrong_length() -> None:
    with pytest.raises(ValueError, match="one per joint"):
        grid_network(("q",), 3, {"q": ([0.0, 0.0], [1.0, 1.0], 3)})


@pytest.mark.slow  # ~5 s idle, 10 s on the shared machine (build + 2000 steps)
def test_rbf_on_ur5_does_not_diverge_and_tracks() -> None:
    pytest.importorskip("pinocchio")
    from sync_env.baselines import metrics
    from sync_env.baselines.reproduce import UR5_RBF, leader_rbf
    from sync_env.baselines.runner import run
    from sync_env.baselines.scenarios import build_scenario

    from sync_env.spec import describe_agents

    sc = build_scenario("ur5", {})
    controller = leader_rbf("ur5", **UR5_RBF)(describe_agents(sc))
    r = run(controller, sc, horizon=2.0, progress=None)
    err = metrics.tracking_error(r)
    assert np.all(np.isfinite(err))
    # measured: 0.0126 rad at 2 s (the working network's Γ = 5000 row: 1.1 rad, then NaN)
    s = metrics.summarize(r, times=(2.0,), window=(1.0, 2.0), tol=1e-3)
    assert float(np.asarray(s["tracking_at_2s"])[0]) < 0.05


def test_gamma_joint_scales_each_joints_weight_step() -> None:
    from sync_env.agents import RBFAdaptiveController

    import sync_env
    from sync_env.core import SyncCore

    sc = sync_env.make_scenario("paper")
    specs = sync_env.describe_agents(sc)
    core = SyncCore(sc, num_envs=1, obs_dtype=np.float64)
    obs = core.reset(seed=0)
    steps = {}
    for scale in (None, (3.0, 0.5)):
        law = RBFAdaptiveController(specs, gamma=100.0, sigma=0.0, gamma_joint=scale, anti_windup=False)
        law.reset(num_envs=1)
        law(obs)  # one weight step from Ŵ = 0: −dt·Γ·gamma_joint[c]·φ z_c
        steps[scale] = law.weights.copy()
    base, scaled = steps[None], steps[(3.0, 0.5)]
    assert np.abs(base).max() > 0
    np.testing.assert_allclose(scaled[..., 0], 3.0 * base[..., 0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(scaled[..., 1], 0.5 * base[..., 1], rtol=1e-12, atol=0)
    for bad in ((1.0,), (1.0, 0.0), (1.0, np.inf)):
        with pytest.raises(ValueError, match="gamma_joint"):
            RBFAdaptiveController(specs, gamma_joint=bad)
