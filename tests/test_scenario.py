"""Scenario and graph validation (each bad setting says what to fix), the graph
generators, and the presets' values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import sync_env
from sync_env import InitialState, Reward, Scenario, TwoLinkParams, graph, make_scenario
from sync_env.graph import Graph
from sync_env.leader import PointToPointLeader, SinusoidLeader

PAPER_A = np.array([[0.0, 0.0, 0.8], [0.0, 0.0, 0.7], [0.8, 0.7, 0.0]])
PAPER_B = np.array([0.5, 0.4, 0.0])


# ----------------------------------------------------------------------------- graph errors


@pytest.mark.parametrize(
    ("A", "b", "match"),
    [
        (
            np.array([[0.0, 1.0], [0.5, 0.0]]),
            [1.0, 0.0],
            r"must be symmetric.*a\[0,1\] = 1.0 but a\[1,0\] = 0.5",
        ),
        (np.array([[0.0, -1.0], [-1.0, 0.0]]), [1.0, 0.0], r"must be non-negative; a\[0,1\] = -1.0"),
        (np.array([[1.0, 1.0], [1.0, 0.0]]), [1.0, 0.0], r"zero diagonal \(no self-loops\)"),
        (np.zeros((2, 3)), [1.0, 0.0], r"must be square, got shape \(2, 3\)"),
        (np.zeros(3), [1.0, 0.0, 0.0], r"adjacency A must be 2-D"),
        (PAPER_A, [0.5, 0.4], r"b have shape \(2,\) but A is 3x3: give one gain per follower"),
        (PAPER_A, [0.5, -0.4, 0.0], r"pinning gains b must be >= 0"),
        (PAPER_A, [0.5, np.nan, 0.0], r"must be finite"),
        (np.array([[0.0, np.inf], [np.inf, 0.0]]), [1.0, 0.0], r"must be finite"),
        (
            PAPER_A,
            [0.0, 0.0, 0.0],
            r"followers \{follower_1, follower_2, follower_3\} form a group with no pinned",
        ),
        # two components: {1, 2} is pinned, {3, 4} is not
        (
            np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], float),
            [1.0, 0.0, 0.0, 0.0],
            r"\{follower_3, follower_4\} form a group with no pinned member, so H = L \+ B is singular",
        ),
        # an isolated unpinned follower
        (np.zeros((2, 2)), [1.0, 0.0], r"\{follower_2\} form a group with no pinned member"),
        ("abc", [1.0], r"adjacency A must be a numeric array"),
    ],
)
def test_graph_rejects_bad_settings(A, b, match: str) -> None:
    with pytest.raises((ValueError, TypeError), match=match):
        Graph(A, b)


def test_graph_is_read_only() -> None:
    g = graph.paper_graph()
    with pytest.raises(ValueError, match="read-only"):
        g.adjacency[0, 2] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.pinning = np.ones(3)  # type: ignore[misc]


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: graph.line(3, pinned=[3]), r"pinned follower index 3 is out of range 0..2"),
        (lambda: graph.ring(4, gain=0.0), r"pinning gain must be > 0"),
        (lambda: graph.star(4, weight=-1.0), r"edge weight must be > 0"),
        (lambda: graph.complete(0), r"need at least one follower"),
        (lambda: graph.random_connected(5, seed=0, weight_range=(1.0, 0.5)), r"0 < low <= high"),
    ],
)
def test_generators_reject_bad_arguments(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()


# ----------------------------------------------------------------------------- generators


def _check_valid(g: Graph, m: int, pinned: tuple[int, ...]) -> None:
    A = g.adjacency
    assert A.shape == (m, m)
    np.testing.assert_array_equal(A, A.T)
    assert np.all(np.diag(A) == 0) and np.all(A >= 0)
    assert g.pinned == pinned
    np.testing.assert_array_equal(g.laplacian, np.diag(A.sum(1)) - A)
    np.testing.assert_array_equal(g.h_matrix, g.laplacian + np.diag(g.pinning))
    assert np.linalg.eigvalsh(g.h_matrix).min() > 0  # H = L + B positive definite
    # connected: the (m−1)-th power of (I + A) has no zero entry
    reach = np.linalg.matrix_power(np.eye(m) + (A > 0), max(m - 1, 1))
    assert np.all(reach > 0)


@pytest.mark.parametrize("m", [1, 2, 3, 5, 8])
@pytest.mark.parametrize("name", ["line", "ring", "star", "complete"])
def test_regular_generators(name: str, m: int) -> None:
    make = getattr(graph, name)
    for pinned in [None, [m - 1], sorted({0, m // 2, m - 1})]:
        g = make(m, pinned=pinned, weight=0.7, gain=0.3)
        expected_pinned = (0,) if pinned is None else tuple(pinned)
        _check_valid(g, m, expected_pinned)
        assert set(np.unique(g.adjacency)) <= {0.0, 0.7}
        assert np.all(g.pinning[list(expected_pinned)] == 0.3)
        edges = int(np.count_nonzero(g.adjacency)) // 2
        degrees = [len(nb) for nb in g.neighbours]
        if name == "line":
            assert edges == m - 1 and max(degrees) == min(2, m - 1)
        elif name == "ring":
            assert edges == (m if m > 2 else m - 1)
            assert m <= 2 or degrees == [2] * m
        elif name == "star":
            assert edges == m - 1 and degrees[0] == m - 1
            assert all(d == 1 for d in degrees[1:])
        else:
            assert edges == m * (m - 1) // 2 and degrees == [m - 1] * m


@pytest.mark.parametrize("m", [1, 2, 6, 30])
def test_random_connected_is_seeded_and_connected(m: int) -> None:
    g1 = graph.random_connected(m, seed=7, pinned=[0, m - 1])
    g2 = graph.random_connected(m, seed=7, pinned=[0, m - 1])
    _check_valid(g1, m, tuple(sorted({0, m - 1})))
    assert g1 == g2 and hash(g1) == hash(g2)
    np.testing.assert_array_equal(g1.adjacency, g2.adjacency)
    weights = g1.adjacency[g1.adjacency > 0]
    assert np.all((weights >= 0.5) & (weights <= 1.5))
    if m >= 6:
        assert graph.random_connected(m, seed=8) != graph.random_connected(m, seed=7)
        mean_degree = np.count_nonzero(g1.adjacency) / m
        assert 3.0 <= mean_degree <= 4.0 + 1e-9  # the requested average degree 4 (fewer if capped)


def test_random_connected_seeds_are_all_connected() -> None:
    for seed in range(40):
        _check_valid(graph.random_connected(12, seed=seed, average_degree=2.0), 12, (0,))


def test_padded_neighbours_point_at_real_neighbours() -> None:
    g = graph.star(4)  # hub 0 has 3 neighbours, the others 1: K = 3
    index, weight, mask = g.padded_neighbours
    assert index.shape == weight.shape == mask.shape == (4, 3)
    np.testing.assert_array_equal(index[0], [1, 2, 3])
    for i in (1, 2, 3):
        np.testing.assert_array_equal(index[i], [0, i, i])  # padding points at itself
        np.testing.assert_array_equal(mask[i], [1, 0, 0])
        np.testing.assert_array_equal(weight[i], [1, 0, 0])


def test_paper_graph_matches_design() -> None:
    g = graph.paper_graph()
    np.testing.assert_array_equal(g.adjacency, PAPER_A)
    np.testing.assert_array_equal(g.pinning, PAPER_B)
    # L = D − A, not the paper's printed L (docs/theory/index.md §The graph)
    np.testing.assert_allclose(g.laplacian, [[0.8, 0, -0.8], [0, 0.7, -0.7], [-0.8, -0.7, 1.5]])
    np.testing.assert_allclose(np.linalg.eigvalsh(g.h_matrix), [0.278, 1.189, 2.433], atol=5e-4)
    assert g.neighbours == ((2,), (2,), (0, 1))


# ----------------------------------------------------------------------------- scenario errors


@pytest.mark.parametrize(
    ("overrides", "error", "match"),
    [
        ({"dt": 0.0}, ValueError, r"Scenario.dt must be a positive number of seconds, got 0.0"),
        ({"dt": -1e-3}, ValueError, r"Scenario.dt must be a positive number"),
        ({"dt": float("nan")}, ValueError, r"Scenario.dt must be a positive number"),
        ({"substeps": 0}, ValueError, r"Scenario.substeps must be an integer in \[1, 1e6\], got 0"),
        ({"substeps": 10**7}, ValueError, r"Scenario.substeps must be an integer in \[1, 1e6\]"),
        ({"horizon": 1e300}, ValueError, r"control steps per episode; at most 10,000,000"),
        (
            {"speed_bound": 0.1, "initial": {"qd_spread": 0.5}},
            ValueError,
            r"speed_bound \(0.1 rad/s\) is below the initial joint speeds",
        ),
        ({"leader": None}, TypeError, r"Scenario.leader must be a leader trajectory"),
        ({"initial": None}, TypeError, r"Scenario.initial must be a InitialState"),
        ({"torque_limit": 1e300}, ValueError, r"torque_limit must be in \[1e-9, 1e30\]"),
        ({"substeps": 2.5}, ValueError, r"Scenario.substeps must be an integer in \[1, 1e6\]"),
        ({"horizon": 1e-4}, ValueError, r"horizon must be .* at least one control period dt = 0.001 s"),
        ({"horizon": float("inf")}, ValueError, r"Scenario.horizon must be a finite number of seconds"),
        ({"torque_limit": 0.0}, ValueError, r"torque_limit must be a finite number > 0 N·m or None"),
        ({"torque_limit": float("inf")}, ValueError, r"torque_limit must be a finite number"),
        ({"speed_bound": float("inf")}, ValueError, r"speed_bound must be a finite number"),
        ({"dt": True}, ValueError, r"dt must be a positive number"),
        ({"speed_bound": -1.0}, ValueError, r"speed_bound must be a finite number > 0 rad/s"),
        ({"bogus": 1}, TypeError, r"unknown Scenario option\(s\) \['bogus'\]; valid options are"),
        ({"reward": {"bogus": 1}}, TypeError, r"unknown Reward option\(s\) \['bogus'\]"),
        ({"reward": {"shape": "cubic"}}, ValueError, r"Reward.shape must be 'log' or 'quadratic'"),
        ({"reward": {"discount": 1.0}}, ValueError, r"Reward.discount must be in \(0, 1\)"),
        ({"reward": {"error_floor": 0.0}}, ValueError, r"Reward.error_floor must be > 0"),
        (
            {"reward": {"error_ceiling": 1e-6}},
            ValueError,
            r"Reward.error_ceiling \(1e-06 rad\) must be > error_floor \(1e-05 rad\)",
        ),
        ({"reward": {"effort_scale": -1.0}}, ValueError, r"Reward.effort_scale must be > 0"),
        ({"reward": {"tracking": 0.0, "sync": 0.0, "effort": 0.0}}, ValueError, r"at least one of"),
        ({"torque_limit": None}, ValueError, r"reward.effort_scale must be given \(N·m\) when torque_limit"),
        ({"learning_features": 1}, TypeError, r"learning_features must be True or False"),
        ({"initial": {"spread": 1.0}}, TypeError, r"unknown InitialState option\(s\) \['spread'\]"),
        ({"broadcast": {"velocity": 1}}, TypeError, r"Broadcast.velocity must be True or False"),
        ({"broadcast": {"position": "some"}}, ValueError, r"'pinned', 'all' or 'none'"),
        ({"reward": {"sync": -1.0}}, ValueError, r"Reward.sync must be >= 0"),
        ({"initial": {"q_spread": -0.1}}, ValueError, r"InitialState.q_spread must be >= 0"),
        (
            {"initial": InitialState(q=np.zeros((4, 2)))},
            ValueError,
            r"InitialState.q has shape \(4, 2\) but the scenario has m = 3 followers with n = 2 joints",
        ),
        ({"initial": {"qd": np.zeros(3)}}, ValueError, r"InitialState.qd has shape \(3,\)"),
        ({"initial": {"q": [np.nan, 0.0]}}, ValueError, r"InitialState.q must be finite"),
        (
            {"robots": (TwoLinkParams(), TwoLinkParams())},
            ValueError,
            r"robots has 2 entries but the graph has 3 followers",
        ),
        ({"robots": ("arm",)}, TypeError, r"robot 0 is str; TwoLinkArm needs TwoLinkParams"),
        ({"graph": PAPER_A}, TypeError, r"Scenario.graph must be a sync_env.graph.Graph"),
        (
            {"graph": graph.line(4)},
            ValueError,
            r"InitialState.q has shape \(3, 2\) but the scenario has m = 4",
        ),
    ],
)
def test_scenario_rejects_bad_settings(overrides: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make_scenario("paper", **overrides)


def test_unknown_preset_and_bad_types() -> None:
    with pytest.raises(
        ValueError,
        match=r"unknown scenario 'papr'; presets are "
        r"\['paper', 'planar10', 'rl', 'rl-aggregated', 'rl-graph', ",
    ):
        make_scenario("papr")
    with pytest.raises(TypeError, match="scenario must be a preset name or a Scenario"):
        make_scenario(3)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"unknown Scenario option\(s\) \['bogus'\]"):
        sync_env.parallel_env("paper", bogus=1)
    with pytest.raises(ValueError, match=r"TwoLinkParams.m1 must be > 0"):
        TwoLinkParams(m1=0.0)


def test_overrides_replace_only_what_they_name() -> None:
    base = make_scenario("rl")
    sc = make_scenario("rl", reward={"effort": 0.0}, graph=graph.ring(3), initial={"q_spread": 0.1})
    assert sc.reward == Reward(tracking=base.reward.tracking, sync=base.reward.sync, effort=0.0)
    assert sc.initial.q_spread == 0.1 and sc.initial.qd_spread == base.initial.qd_spread
    assert sc.graph == graph.ring(3) and sc.dt == base.dt
    assert make_scenario(sc) is sc
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.dt = 0.5  # type: ignore[misc]


def test_heterogeneous_robots_and_nominal_model() -> None:
    robots = (TwoLinkParams(), TwoLinkParams(m1=2.0), TwoLinkParams(l2=0.5))
    sc = make_scenario("paper", robots=robots, nominal_robots=TwoLinkParams())
    assert sc.plant_params.shape == (3, 5)
    np.testing.assert_array_equal(sc.plant_params[1], [2.0, 0.8, 1.0, 0.8, 9.81])
    np.testing.assert_array_equal(sc.plant_params[2], [1.0, 0.8, 1.0, 0.5, 9.81])
    np.testing.assert_array_equal(sc.nominal_params, np.tile([1.0, 0.8, 1.0, 0.8, 9.81], (3, 1)))


# ----------------------------------------------------------------------------- presets


def test_paper_preset_is_the_papers_section_4() -> None:
    sc = make_scenario("paper")
    assert isinstance(sc, Scenario) and sc.num_followers == 3 and sc.n_dof == 2
    assert sc.graph == graph.paper_graph()
    assert sc.dt == 1e-3 and sc.substeps == 1 and sc.horizon == 20.0 and sc.max_steps == 20_000
    q, qd = sc.initial.centres(3, 2)
    np.testing.assert_allclose(np.rad2deg(q), [[20, 20], [10, 10], [-10, -10]])
    np.testing.assert_array_equal(qd, 0.0)
    assert not sc.initial.is_random
    np.testing.assert_array_equal(sc.plant_params, np.tile([1.0, 0.8, 1.0, 0.8, 9.81], (3, 1)))
    t = np.array([0.0, 0.7, 2.0])
    q0, qd0, qdd0 = sc.leader.evaluate(t)
    f = np.sin(t) * np.sin(2 * np.cos(t))
    np.testing.assert_allclose(q0, np.stack([f, f], -1))
    # the leader's derivatives against central differences of its position
    h = 1e-5
    fd = (sc.leader.evaluate(t + h)[0] - sc.leader.evaluate(t - h)[0]) / (2 * h)
    fdd = (sc.leader.evaluate(t + h)[1] - sc.leader.evaluate(t - h)[1]) / (2 * h)
    np.testing.assert_allclose(qd0, fd, atol=1e-8)
    np.testing.assert_allclose(qdd0, fdd, atol=1e-8)
    assert sc.broadcast.position == "pinned" and sc.broadcast.velocity and sc.broadcast.acceleration


def test_rl_preset_is_coarse_random_and_torque_limited() -> None:
    sc = make_scenario("rl")
    assert sc.graph == graph.paper_graph()
    assert sc.dt == 0.01 and sc.substeps == 10 and sc.max_steps == 1000
    assert sc.initial.is_random
    assert sc.torque_limit == 50.0
    # the limit must exceed the largest static gravity torque, or the arm cannot hold itself up
    g_max = (1.0 + 0.8) * 9.81 * 1.0 + 0.8 * 9.81 * 0.8
    assert g_max == pytest.approx(23.9, abs=0.05) and sc.torque_limit > g_max


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: SinusoidLeader(amplitude=(1.0, 1.0), frequency=(0.2,)), r"frequency has 1 entries"),
        (lambda: SinusoidLeader(frequency=(-0.1, 0.2)), r"frequency must be >= 0 Hz"),
        (lambda: SinusoidLeader(phase=(float("nan"), 0.0)), r"phase must be finite"),
        (lambda: PointToPointLeader(start=(0.0,), goal=(1.0, 2.0)), r"start has 1 joints but goal has 2"),
        (lambda: PointToPointLeader(duration=0.0), r"duration must be a finite number > 0 s"),
        (lambda: PointToPointLeader(duration=float("inf")), r"duration must be a finite number > 0 s"),
    ],
)
def test_leader_trajectories_reject_bad_settings(make, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        make()


def test_point_to_point_leader_is_smooth_and_reaches_the_goal() -> None:
    leader = PointToPointLeader(start=(0.0, 0.5), goal=(1.0, -0.5), duration=2.0, t_start=0.5)
    q0, qd0, qdd0 = leader.evaluate(np.array([0.0, 0.5, 1.5, 2.5, 3.0]))
    np.testing.assert_allclose(q0[0], [0.0, 0.5])
    np.testing.assert_allclose(q0[2], [0.5, 0.0])  # halfway in time is halfway in space
    np.testing.assert_allclose(q0[-1], [1.0, -0.5])
    np.testing.assert_allclose(qd0[[0, 1, 3, 4]], 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd0[[0, 1, 3, 4]], 0.0, atol=1e-12)
