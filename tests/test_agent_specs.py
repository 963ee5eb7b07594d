"""describe_agents' lazy AgentSpecs: every field as the scenario defines it, built on access."""

from __future__ import annotations

import copy
import gc
import pickle

import numpy as np
import pytest

import sync_env
from sync_env import FormationTask, describe_agents, graph, make_scenario
from sync_env.observation import LEADER_MASK_FIELDS
from sync_env.tables import NetworkTables

OFFSETS = np.array([[0.1, -0.2], [0.0, 0.3], [-0.15, 0.05]])


def _expected_fields(sc: sync_env.Scenario, i: int) -> dict:
    """Spec i's fields computed directly from the scenario and its tables."""
    tables = NetworkTables.build(sc)
    if tables.nbr_weight is not None:
        weights = tables.nbr_weight[i]
    else:
        arcs = tables.arcs
        weights = arcs.weights[0, arcs.indptr[i] : arcs.indptr[i + 1]]
    offsets = sc.task.offsets(sc.num_followers, sc.n_dof)
    fields = {
        "name": f"follower_{i + 1}",
        "index": i,
        "nominal_params": sc.nominal_params[i],
        "neighbour_weights": weights,
        "pinning_gain": float(sc.graph.pinning[i]),
        "receives": frozenset(
            f for f, on in zip(LEADER_MASK_FIELDS, tables.leader_mask[i], strict=True) if on
        ),
        "layout": tables.layout,
        "dt": sc.dt,
        "torque_limit": None if sc.torque_limits is None else tuple(float(x) for x in sc.torque_limits),
        "formation_offset": None if offsets is None else offsets[i],
        "neighbour_offsets": None,
        "formation_bias": None,
    }
    if offsets is not None:
        fields["formation_bias"] = sync_env.tasks.formation_bias(offsets, sc.graph.h_matrix)[i]
        if tables.nbr_index is not None:
            fields["neighbour_offsets"] = offsets[tables.nbr_index[i]] * tables.nbr_mask[i][:, None]
    return fields


SCENARIOS = {
    "paper": lambda: make_scenario("paper"),
    "rl": lambda: make_scenario("rl"),
    "aggregated": lambda: make_scenario("paper", neighbour_obs="aggregated"),
    "formation": lambda: make_scenario("paper", task=FormationTask(offsets_rad=OFFSETS)),
    "formation aggregated": lambda: make_scenario(
        "paper", task=FormationTask(offsets_rad=OFFSETS), neighbour_obs="aggregated"
    ),
    "no leader velocity": lambda: make_scenario("paper", broadcast={"velocity": False}),
}


@pytest.mark.parametrize("case", list(SCENARIOS))
def test_every_spec_field_is_the_scenarios(case: str) -> None:
    sc = SCENARIOS[case]()
    specs = describe_agents(sc)
    assert len(specs) == sc.num_followers
    for i, spec in enumerate(specs):
        for name, want in _expected_fields(sc, i).items():
            got = getattr(spec, name)
            if isinstance(want, np.ndarray):
                assert got.dtype == np.float64 and not got.flags.writeable, name
                np.testing.assert_array_equal(got, want, err_msg=name)
            else:
                assert got == want, name
        assert spec.model is sc.model and spec.laws == sc.laws


def test_specs_index_slice_and_iterate_as_a_tuple() -> None:
    sc = make_scenario("paper", graph=graph.ring(7, pinned=[0, 3]), initial={"q": np.zeros(2)})
    specs = describe_agents(sc)
    names = [s.name for s in specs]
    assert names == sync_env.spec.agent_names(7)
    assert [s.index for s in specs[2:6:2]] == [2, 4] and isinstance(specs[1:3], tuple)
    assert specs[-1].index == 6 and specs[np.int64(3)].index == 3
    with pytest.raises(IndexError, match="out of range for 7 followers"):
        specs[7]
    held = specs[5]
    assert specs[5] is held  # the same object while it is held
    assert specs[0].receives is specs[3].receives  # pinned followers share one set
    assert specs[1].receives is specs[2].receives and "leader_q" not in specs[1].receives


def test_specs_are_not_kept_once_released() -> None:
    specs = describe_agents(make_scenario("paper", graph=graph.ring(1000), initial={"q": np.zeros(2)}))
    sum(s.pinning_gain for s in specs)
    gc.collect()
    assert len(specs._built) == 0  # nothing per follower stays behind


def test_specs_pickle_and_copy() -> None:
    sc = make_scenario("paper", task=FormationTask(offsets_rad=OFFSETS))
    specs = describe_agents(sc)
    specs[0]
    for other in (pickle.loads(pickle.dumps(specs)), copy.deepcopy(specs)):
        assert len(other) == 3
        for a, b in zip(specs, other, strict=True):
            np.testing.assert_array_equal(a.formation_bias, b.formation_bias)
            assert a.name == b.name and a.receives == b.receives


def test_the_parallel_env_keys_its_specs_by_name() -> None:
    env = sync_env.parallel_env("paper")
    specs = env.agent_specs
    assert list(specs) == env.possible_agents and len(specs) == 3
    assert specs["follower_2"].index == 1 and [s.index for s in specs.values()] == [0, 1, 2]
    assert "follower_3" in specs and "follower_4" not in specs and "follower_01" not in specs
    with pytest.raises(KeyError):
        specs["follower_0"]
    vector = sync_env.SyncVectorEnv("paper")
    assert [s.name for s in vector.agent_specs] == env.possible_agents
