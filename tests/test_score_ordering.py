"""The benchmark's normalised score orders the scripted and degraded laws as their errors do.

On evaluation episodes no tuning saw (seeds from 30 000; the gains were tuned and the
reward checked on seeds 0–4, the benchmark evaluates from 10 000): exact backstepping >
the law with its torque scaled by 0.99 > by 0.95 > PD > zero torque, on every episode
and in the IQM, and the IQMs order as the median steady-state errors do. Zero torque
scores 0 and exact backstepping 1 by construction; the test checks the construction too.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from sync_env.agents.scaled import ScaledPolicy
from sync_env.baselines import score as scoring

HELD_OUT = 30_000
EPISODES = 5

POLICIES = {
    "backstepping": scoring.law("backstepping"),
    "backstepping x 0.99": lambda sc: ScaledPolicy(scoring.law("backstepping")(sc), 0.99),
    "backstepping x 0.95": lambda sc: ScaledPolicy(scoring.law("backstepping")(sc), 0.95),
    "pd": scoring.law("pd"),
    "zero torque": scoring.zero_torque,
}


def _iqm(x: np.ndarray) -> float:
    """Interquartile mean (rliable's aggregate_iqm is scipy's 25% trimmed mean)."""
    from scipy.stats import trim_mean

    return float(trim_mean(x, 0.25))


@pytest.mark.parametrize("task", ["nominal", "graph"])
def test_score_orders_the_degraded_laws_as_their_errors(task: str) -> None:
    episodes = scoring.evaluation_episodes(task, EPISODES, base=HELD_OUT)
    refs = scoring.references(episodes)
    results = {name: scoring.run_episodes(f, episodes) for name, f in POLICIES.items()}
    scores = {name: scoring.scores(res, refs) for name, res in results.items()}
    errors = {name: np.array([r["steady"] for r in res]) for name, res in results.items()}
    order = list(POLICIES)
    for k in range(EPISODES):  # every episode, strictly
        per_episode = [scores[name][k] for name in order]
        assert all(a > b for a, b in itertools.pairwise(per_episode)), (episodes[k].seed, per_episode)
    iqms = [_iqm(scores[name]) for name in order]
    assert all(a > b for a, b in itertools.pairwise(iqms)), iqms
    medians = [float(np.median(errors[name])) for name in order]
    assert all(a < b for a, b in itertools.pairwise(medians)), medians  # errors rise as the score falls
    if task == "nominal":  # exact law on the exact plant, perfect network: the reference itself
        np.testing.assert_allclose(scores["backstepping"], 1.0, rtol=1e-9)
    np.testing.assert_array_equal(scores["zero torque"], 0.0)


def test_normalised_score_construction() -> None:
    assert scoring.normalised_score(1e-4, 2.0, 1e-4) == pytest.approx(1.0)
    assert scoring.normalised_score(2.0, 2.0, 1e-4) == pytest.approx(0.0)
    assert scoring.normalised_score(1e-5, 2.0, 1e-4) > 1.0  # better than the reference
    halfway = math.sqrt(2.0 * 1e-4)  # the geometric mean of the references
    assert scoring.normalised_score(halfway, 2.0, 1e-4) == pytest.approx(0.5)
    assert scoring.normalised_score(1e6, 2.0, 1e-4) == scoring.SCORE_FLOOR  # far worse than zero torque
    assert scoring.normalised_score(1e-4, 2.0, 1e-4, diverged=True) == scoring.SCORE_FLOOR
    assert scoring.normalised_score(float("nan"), 2.0, 1e-4) == scoring.SCORE_FLOOR
    with pytest.raises(ValueError, match="e_zero > e_ref"):
        scoring.normalised_score(1e-3, 1e-4, 2.0)


def test_evaluation_episodes_vary_what_the_task_draws() -> None:
    """Masses on the mismatch task and the graph on the graph task differ per episode,
    come from the seed alone, and keep the controllers' nominal model."""
    a, b = scoring.evaluation_episodes("mismatch", 2)
    again = scoring.evaluation_episodes("mismatch", 2)[0]
    np.testing.assert_array_equal(a.scenario.plant_params, again.scenario.plant_params)
    assert not np.array_equal(a.scenario.plant_params, b.scenario.plant_params)
    assert not np.array_equal(a.scenario.plant_params, a.scenario.nominal_params)
    ratio = a.scenario.plant_params / a.scenario.nominal_params
    assert np.all((ratio > 0.7 - 1e-12) & (ratio < 1.3 + 1e-12))
    g1, g2 = (ep.scenario.graph for ep in scoring.evaluation_episodes("graph", 2))
    assert g1.num_followers == g2.num_followers == 10 and g1 != g2
    assert scoring.reference_scenario(a.scenario).nominal_robots is None
