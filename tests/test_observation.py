"""The observation layout (named slices) and locality: an agent's observation holds
its own state, its neighbours' and what the leader sends it, and nothing else."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from helpers import run_steps

import sync_env
import sync_env.observation
from sync_env import ObservationLayout, graph
from sync_env.observation import FEATURE_FIELDS, LEADER_MASK_FIELDS, log_norm, symlog, write_features

FIELDS = (
    "own_q",
    "own_qd",
    "leader_q",
    "leader_qd",
    "leader_qdd",
    "leader_mask",
    "leader_gain",
    "nbr_q",
    "nbr_qd",
    "nbr_weight",
    "nbr_mask",
)


# ----------------------------------------------------------------------------- layout


@pytest.mark.parametrize(("n", "K"), [(2, 1), (2, 2), (3, 4), (1, 7)])
def test_layout_slices_tile_the_vector(n: int, K: int) -> None:
    layout = ObservationLayout(n_dof=n, max_degree=K)
    assert layout.names == FIELDS
    assert layout.dim == 5 * n + 4 + K * (2 * n + 2)
    covered = np.zeros(layout.dim, int)
    stop = 0
    for name in layout.names:
        sl = layout.slice(name)
        assert sl.start == stop  # contiguous, in the documented order
        assert sl.stop - sl.start == int(np.prod(layout.shape(name)))
        covered[sl] += 1
        stop = sl.stop
    np.testing.assert_array_equal(covered, 1)  # no gap, no overlap
    assert layout.shape("nbr_q") == (K, n) and layout.shape("leader_mask") == (3,)


def test_layout_get_round_trips_named_fields(rng: np.random.Generator) -> None:
    layout = ObservationLayout(n_dof=2, max_degree=3)
    values = {name: rng.normal(size=(4, 5, *layout.shape(name))) for name in layout.names}
    obs = np.empty((4, 5, layout.dim))
    for name, value in values.items():
        obs[..., layout.slice(name)] = value.reshape(4, 5, -1)
    for name, value in values.items():
        got = layout.get(obs, name)
        assert got.shape == (4, 5, *layout.shape(name))
        np.testing.assert_array_equal(got, value)
    np.testing.assert_array_equal(layout.get(obs[1, 2], "nbr_qd"), values["nbr_qd"][1, 2])
    with pytest.raises(KeyError, match=r"no observation field 'nbr_tau'; fields are \['own_q'"):
        layout.get(obs, "nbr_tau")


def test_env_observation_fields_hold_the_state(make_env, actions_for, rng) -> None:
    env = make_env("rl", obs_dtype="float64")
    env.reset(seed=4)
    obs, *_ = run_steps(env, 5, lambda _: actions_for(env, rng, fraction=0.5))
    core, layout, g = env.core, env.layout, env.scenario.graph
    q0, qd0, qdd0 = core.leader()
    _, weight, mask = g.padded_neighbours
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent]
        np.testing.assert_array_equal(layout.get(o, "own_q"), core.q[0, i])
        np.testing.assert_array_equal(layout.get(o, "own_qd"), core.qd[0, i])
        pinned = g.pinning[i] > 0
        np.testing.assert_array_equal(layout.get(o, "leader_q"), q0[0] if pinned else 0.0)
        np.testing.assert_array_equal(layout.get(o, "leader_qd"), qd0[0])
        np.testing.assert_array_equal(layout.get(o, "leader_qdd"), qdd0[0])
        np.testing.assert_array_equal(layout.get(o, "leader_mask"), [float(pinned), 1.0, 1.0])
        np.testing.assert_array_equal(layout.get(o, "leader_gain"), [g.pinning[i]])
        nbrs = g.neighbours[i]
        for k in range(layout.max_degree):
            real = k < len(nbrs)
            assert layout.get(o, "nbr_mask")[k] == float(real) == mask[i, k]
            expected_q = core.q[0, nbrs[k]] if real else 0.0
            expected_qd = core.qd[0, nbrs[k]] if real else 0.0
            np.testing.assert_array_equal(layout.get(o, "nbr_q")[k], expected_q)
            np.testing.assert_array_equal(layout.get(o, "nbr_qd")[k], expected_qd)
            assert layout.get(o, "nbr_weight")[k] == (g.adjacency[i, nbrs[k]] if real else 0.0)
        np.testing.assert_array_equal(layout.get(o, "nbr_weight"), weight[i])


# ----------------------------------------------------------------------------- locality

GRAPHS = {
    "paper": graph.paper_graph(),  # 1–3, 2–3: followers 1 and 2 are not neighbours
    "line5": graph.line(5, pinned=[0, 4]),
    "star5": graph.star(5, pinned=[2]),
    "random8": graph.random_connected(8, seed=3, average_degree=2.5, pinned=[1]),
}


NEIGHBOUR_FEATURES = ("feat_xi", "feat_xi_log", "feat_xi_rate", "feat_xi_rate_log")


@pytest.mark.parametrize("name", sorted(GRAPHS))
def test_non_neighbour_perturbation_changes_nothing(make_env, rng, name: str) -> None:
    g = GRAPHS[name]
    m = g.num_followers
    env = make_env("rl", graph=g, obs_dtype="float64")
    env.reset(seed=1)
    core = env.core
    base = core.observe()[0].copy()  # (m, dim)
    saved_q, saved_qd = core.q.copy(), core.qd.copy()
    checked_non, checked_nbr = 0, 0
    for j in range(m):
        core.q[0, j] += rng.uniform(0.1, 0.5, 2)
        core.qd[0, j] -= rng.uniform(0.1, 0.5, 2)
        after = core.observe()[0]
        for i in range(m):
            if i == j:
                continue
            if j in g.neighbours[i]:
                assert not np.array_equal(after[i], base[i]), f"follower {i} does not see neighbour {j}"
                changed = np.flatnonzero(after[i] != base[i])
                k = g.neighbours[i].index(j)
                allowed = set()
                for field in ("nbr_q", "nbr_qd"):
                    sl = env.layout.slice(field)
                    allowed |= set(range(sl.start + 2 * k, sl.start + 2 * k + 2))
                for field in NEIGHBOUR_FEATURES:  # ξ_i and ξ̇_i sum over i's neighbours
                    sl = env.layout.slice(field)
                    allowed |= set(range(sl.start, sl.stop))
                assert set(changed) <= allowed  # only neighbour j's slot moved
                checked_nbr += 1
            else:
                np.testing.assert_array_equal(after[i], base[i], err_msg=f"follower {i} sees {j}")
                checked_non += 1
        core.q[:], core.qd[:] = saved_q, saved_qd
    assert checked_nbr > 0 and checked_non > 0


def test_non_neighbour_does_not_reach_an_agent_through_a_step(make_env, actions_for, rng) -> None:
    """The physics couples nobody: perturb follower 2 of the paper graph (not a
    neighbour of follower 1) and follower 1's next observation and reward are unchanged,
    bit for bit, while follower 3's (its neighbour) are not."""
    actions = actions_for(make_env("paper"), rng, fraction=0.002)
    results = []
    for perturb in (False, True):
        env = make_env("paper", obs_dtype="float64")
        env.reset(seed=0)
        if perturb:
            env.core.q[0, 1] += 0.3
            env.core.qd[0, 1] += 0.7
        results.append(env.step(actions))
    (obs_a, rew_a, *_), (obs_b, rew_b, *_) = results
    np.testing.assert_array_equal(obs_a["follower_1"], obs_b["follower_1"])
    assert rew_a["follower_1"] == rew_b["follower_1"]
    assert not np.array_equal(obs_a["follower_3"], obs_b["follower_3"])
    assert rew_a["follower_3"] != rew_b["follower_3"]


def test_unpinned_follower_gets_no_leader_position(make_env) -> None:
    env = make_env("paper", obs_dtype="float64")
    obs, _ = env.reset(seed=0)
    obs, *_ = run_steps(env, 700)  # t = 0.7 s, where q0(t) = sin t sin(2 cos t) is far from 0
    layout = env.layout
    q0 = env.core.leader()[0][0]
    assert np.abs(q0).min() > 0.5
    f3 = obs["follower_3"]  # b_3 = 0
    np.testing.assert_array_equal(layout.get(f3, "leader_q"), 0.0)
    assert layout.get(f3, "leader_mask")[0] == 0.0 and layout.get(f3, "leader_gain")[0] == 0.0
    for agent in ("follower_1", "follower_2"):
        np.testing.assert_array_equal(layout.get(obs[agent], "leader_q"), q0)
        assert layout.get(obs[agent], "leader_mask")[0] == 1.0


@pytest.mark.parametrize(
    ("broadcast", "expected"),
    [
        ({"position": "all"}, {"leader_q": [1, 1, 1], "leader_qd": [1, 1, 1], "leader_qdd": [1, 1, 1]}),
        ({"position": "none"}, {"leader_q": [0, 0, 0], "leader_qd": [1, 1, 1], "leader_qdd": [1, 1, 1]}),
        ({"velocity": False}, {"leader_q": [1, 1, 0], "leader_qd": [0, 0, 0], "leader_qdd": [1, 1, 1]}),
        ({"acceleration": False}, {"leader_q": [1, 1, 0], "leader_qd": [1, 1, 1], "leader_qdd": [0, 0, 0]}),
    ],
)
def test_broadcast_switches(make_env, broadcast: dict, expected: dict) -> None:
    env = make_env("paper", broadcast=broadcast, obs_dtype="float64")
    env.reset()
    obs, *_ = run_steps(env, 700)
    leader = dict(zip(LEADER_MASK_FIELDS, (x[0] for x in env.core.leader()), strict=True))
    for i, agent in enumerate(env.possible_agents):
        mask = env.layout.get(obs[agent], "leader_mask")
        for k, field in enumerate(LEADER_MASK_FIELDS):
            on = expected[field][i]
            assert mask[k] == on
            np.testing.assert_array_equal(env.layout.get(obs[agent], field), leader[field] if on else 0.0)
        spec = env.agent_specs[agent]
        assert spec.receives == {f for f in LEADER_MASK_FIELDS if expected[f][i]}


# ----------------------------------------------------------------------------- learning features


@pytest.mark.parametrize("name", sorted(GRAPHS))
def test_learning_features_are_the_consensus_errors_of_the_true_state(make_env, rng, name: str) -> None:
    """ξ_i = Σ_j a_ij (q_i − q_j) + b_i (q_i − q0) and its rate, e_i where q0 is received,
    against the graph's A and b and the true state (float64 observations)."""
    g = GRAPHS[name]
    env = make_env("rl", graph=g, obs_dtype="float64")
    assert env.layout.features
    env.reset(seed=2)
    obs, *_ = run_steps(env, 5, lambda _: {a: rng.uniform(-20, 20, 2) for a in env.agents})
    core = env.core
    q, qd = core.q[0], core.qd[0]
    q0, qd0, qdd0 = (x[0] for x in core.leader())
    A, b = g.adjacency, g.pinning
    layout = env.layout
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent]
        xi = sum(A[i, j] * (q[i] - q[j]) for j in range(g.num_followers)) + b[i] * (q[i] - q0)
        xi_rate = sum(A[i, j] * (qd[i] - qd[j]) for j in range(g.num_followers)) + b[i] * (qd[i] - qd0)
        np.testing.assert_allclose(layout.get(o, "feat_xi"), xi, atol=1e-12)
        np.testing.assert_allclose(layout.get(o, "feat_xi_rate") * 10.0, xi_rate, atol=1e-12)
        np.testing.assert_allclose(layout.get(o, "feat_e"), (q[i] - q0) if b[i] > 0 else 0.0, atol=1e-12)
        np.testing.assert_allclose(layout.get(o, "feat_sin_q"), np.sin(q[i]), atol=1e-15)
        np.testing.assert_allclose(layout.get(o, "feat_leader_qdd") * 10.0, qdd0, atol=1e-12)
        # symlog is odd, monotone and ±1 at its ceiling
        log = layout.get(o, "feat_xi_log")
        assert np.all(np.sign(log) == np.sign(xi)) and np.all(np.abs(log) <= 1.0 + 1e-12)


def test_learning_features_are_computed_from_the_agents_own_observation(make_env, rng) -> None:
    """Zero every feature entry and recompute them from the rest of the row: the same
    values, so no feature carries anything the agent does not observe."""
    env = make_env("rl", obs_dtype="float64", noise={"own_q": 1e-3, "nbr_q": 1e-3, "nbr_qd": 1e-2})
    env.reset(seed=0)
    obs, *_ = run_steps(env, 3, lambda _: {a: rng.uniform(-20, 20, 2) for a in env.agents})
    batch = np.stack([obs[a] for a in env.possible_agents])[None]
    stripped = batch.copy()
    for name in FEATURE_FIELDS:
        stripped[..., env.layout.slice(name)] = 0.0
    np.testing.assert_array_equal(write_features(env.layout, stripped), batch)


@pytest.mark.parametrize("value", [1e-4, 1e-3, 1e-2, 0.1])
def test_symlog_resolves_every_decade(value: float) -> None:
    """Each decade of error below the ceiling moves the feature by a visible step."""
    lo, hi = symlog(np.array([value, 10 * value]), 1e-4, log_norm((1e-4, np.pi)))
    assert 0 < lo < hi <= 1 and hi - lo > 0.009


# ----------------------------------------------------------------------------- documented tables
# The observation table is written once, in sync_env.observation's docstring; the
# ParallelEnv docstring repeats the base fields with their bounds, and the README only
# links to both. Each written table must match ObservationLayout: names, shapes, order.

README = Path(__file__).resolve().parents[1] / "README.md"
N, K_SLOTS = 3, 5  # distinct sizes, so a swapped (K, n) shows


def _shape(text: str) -> tuple[int, ...]:
    """A documented shape such as "(K, n)" or "(3,)" at n = N, K = K_SLOTS."""
    sizes = {"n": N, "K": K_SLOTS}
    parts = [p.strip() for p in text.strip().strip("()").split(",") if p.strip()]
    return tuple(sizes[p] if p in sizes else int(p) for p in parts)


def _rst_rows(doc: str) -> list[tuple[str, tuple[int, ...]]]:
    """(name, shape) of every row of the reST tables, in order; "a, b  (n,)" is two rows."""
    rows = []
    for line in doc.splitlines():
        match = re.match(r"^((?:[a-z_]+)(?:, [a-z_]+)*)\s{2,}(\([^)]*\))\s", line)
        if match and match.group(1) != "name":
            rows += [(name, _shape(match.group(2))) for name in match.group(1).split(", ")]
    return rows


def _markdown_rows(doc: str) -> list[tuple[str, tuple[int, ...]]]:
    """(name, shape) of every markdown table row whose first cell is a field name."""
    rows = []
    for line in doc.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.strip().startswith("|") and len(cells) >= 2 and re.fullmatch(r"\(.*\)", cells[1]):
            rows.append((cells[0], _shape(cells[1])))
    return rows


def _layout_rows(**flags: bool) -> list[tuple[str, tuple[int, ...]]]:
    layout = ObservationLayout(n_dof=N, max_degree=K_SLOTS, **flags)
    return [(name, layout.shape(name)) for name in layout.names]


def test_the_observation_module_table_is_the_layout() -> None:
    """Every field, stale flags and learning features included, in layout order; then
    the aggregated mode's own fields, in their order."""
    padded, aggregated = (sync_env.observation.__doc__ or "").split("\nAggregated mode (")
    assert _rst_rows(padded) == _layout_rows(stale_flags=True, features=True)
    shared = set(_layout_rows(stale_flags=True, features=True))
    own = [row for row in _layout_rows(stale_flags=True, features=True, aggregated=True) if row not in shared]
    assert _rst_rows(aggregated) == own


def test_the_parallel_env_docstring_table_is_the_base_layout() -> None:
    doc = sync_env.SyncParallelEnv.__doc__ or ""
    section = doc.split("## Observation space")[1].split("## Rewards")[0]
    assert _markdown_rows(section) == _layout_rows()
    # its size formula and its count of learning features
    assert "(5n + 4 + K(2n + 2),)" in section
    assert ObservationLayout(n_dof=N, max_degree=K_SLOTS).dim == 5 * N + 4 + K_SLOTS * (2 * N + 2)
    assert "eleven fixed-scale fields" in section and len(FEATURE_FIELDS) == 11
    assert "sync_env.observation" in section  # where the full table is


def test_the_parallel_env_docstring_mentions_every_optional_field_group() -> None:
    section = (sync_env.SyncParallelEnv.__doc__ or "").split("## Observation space")[1]
    assert "leader_stale" in section and "nbr_stale" in section


def test_the_readme_links_to_the_table_instead_of_copying_it() -> None:
    text = README.read_text(encoding="utf-8")
    assert _markdown_rows(text) == []  # no observation table of its own
    assert "sync_env/observation.py" in text and "sync_env/fronts/parallel_env.py" in text
