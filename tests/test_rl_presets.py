"""The scripted laws' "rl" gain presets: chosen by the scenario name, and converging
under the rl scenario's 100 Hz hold and 50 N·m limit where the paper-case gains do not."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import run_episode
from sync_env.agents import make_controller
from sync_env.agents.residual import make_law

import sync_env

# law -> (bound on every follower's RMS tracking error over 5–10 s, rad; the paper-case
# preset it must beat by 25%). Seeds 11 (3 starts) give at most 6.4e-5, 0.038, 0.47 rad.
# Measured on 5 random starts (seeds 0–4): backstepping 5.6e-5, rbf 0.034, pd 0.42 rad;
# the paper-case presets there: rbf ("working") 0.375, pd 0.69 rad.
RL_BOUNDS = {"backstepping": (1e-3, "paper"), "rbf": (0.06, "working"), "pd": (0.55, "paper")}


@pytest.fixture(scope="module")
def rl_specs() -> tuple[sync_env.Scenario, list[sync_env.AgentSpec]]:
    sc = sync_env.make_scenario("rl")
    return sc, sync_env.describe_agents(sc)


def test_the_scenario_name_selects_each_laws_gain_preset(rl_specs):
    _, specs = rl_specs
    assert make_law("backstepping", specs, "rl").k.tolist() == [10.0] * 3
    assert make_law("rbf", specs, "rl").config()["preset"] == "rl"
    pd = make_law("pd", specs, "rl")
    assert (pd.preset, pd.kp.tolist(), pd.kd.tolist()) == ("rl", [120.0] * 3, [6.0] * 3)
    # the paper case keeps its gains; an unknown scenario name falls back to the defaults
    paper_specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    pd_paper = make_law("pd", paper_specs, "paper")
    assert (pd_paper.kp.tolist(), pd_paper.kd.tolist()) == ([400.0] * 3, [40.0] * 3)
    assert make_law("rbf", paper_specs, None).config()["preset"] == "working"
    # RBF's "paper" preset is the switched-off reproduction case (it needs q0 at every
    # follower), so the paper scenario gets the working network, and it builds
    assert make_law("rbf", paper_specs, "paper").config()["preset"] == "working"
    assert make_law("pd", paper_specs, "nonesuch").preset == "paper"


@pytest.mark.parametrize("name", sorted(RL_BOUNDS))
def test_rl_preset_converges_on_the_rl_scenario(name, rl_specs):
    sc, specs = rl_specs
    bound, paper_preset = RL_BOUNDS[name]
    r = run_episode(make_law(name, specs, "rl"), sc, num_envs=3, seed=11)
    assert not r.diverged.any()
    rms = r.rms_tracking(5.0, 10.0)
    assert np.all(rms < bound), rms
    if name == "backstepping":
        return  # its paper gains are tested to chatter in test_controllers
    paper_case = make_controller(name, specs, preset=paper_preset)
    before = run_episode(paper_case, sc, num_envs=3, seed=11).rms_tracking(5.0, 10.0)
    assert np.all(rms < 0.75 * before), (rms, before)
