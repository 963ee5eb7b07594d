"""Every option object and every env built from them survives pickle, deepcopy and
cloudpickle, and the copy continues bit for bit like the original."""

from __future__ import annotations

import copy
import pickle
from collections.abc import Callable
from typing import Any

import cloudpickle
import numpy as np
import pytest
from helpers import run_steps

import sync_env
from sync_env import (
    Broadcast,
    CommDelay,
    ImpulseDisturbance,
    InitialState,
    MeasurementNoise,
    ModelMismatch,
    NoiseDisturbance,
    PacketLoss,
    Reward,
    SinusoidDisturbance,
    StepDisturbance,
    TopologySchedule,
    TwoLinkParams,
    ViscousFriction,
    graph,
    make_scenario,
)
from sync_env.leader import PaperLeader, PointToPointLeader, SinusoidLeader
from sync_env.reward import REWARD_INFO_KEYS

COPIERS: dict[str, Callable[[Any], Any]] = {
    "pickle": lambda x: pickle.loads(pickle.dumps(x)),
    "deepcopy": copy.deepcopy,
    "cloudpickle": lambda x: cloudpickle.loads(cloudpickle.dumps(x)),
}

OPTIONS = [
    Reward(),
    Reward(shape="quadratic", effort=1e-4),
    Broadcast(position="all"),
    InitialState(q=np.zeros((3, 2)), q_spread=0.2, qd_spread=0.1),
    MeasurementNoise(own_q=1e-3, nbr_qd=1e-2),
    MeasurementNoise.preset("encoder"),
    CommDelay(steps=2),
    PacketLoss(probability=0.2),
    StepDisturbance(magnitude=(1.0, -1.0), start=0.05),
    ImpulseDisturbance(impulse=(0.5, 0.5), time=0.02),
    SinusoidDisturbance(amplitude=(1.0, 0.5), frequency=(2.0, 1.0)),
    NoiseDisturbance(std=(0.3, 0.3)),
    ViscousFriction(coefficient=(0.3, 0.2)),
    ModelMismatch(mass=0.2, random=True),
    TwoLinkParams(m1=1.2),
    PaperLeader(),
    SinusoidLeader(),
    PointToPointLeader(),
    TopologySchedule(((0.05, graph.line(3, pinned=[0])),)),
    graph.ring(5, pinned=[0, 2]),
]


@pytest.mark.parametrize("how", sorted(COPIERS))
@pytest.mark.parametrize("option", OPTIONS, ids=lambda o: type(o).__name__)
def test_every_option_object_copies_to_an_equal_one(option: Any, how: str) -> None:
    twin = COPIERS[how](option)
    assert type(twin) is type(option)
    assert repr(twin) == repr(option)


def _everything_on() -> sync_env.Scenario:
    return make_scenario(
        "rl",
        noise={"own_q": 1e-3, "nbr_q": 1e-3, "nbr_qd": 1e-2},
        delay={"steps": 2},
        loss={"probability": 0.2},
        disturbances=(StepDisturbance(magnitude=(1.0, -1.0), start=0.05), NoiseDisturbance(std=(0.3, 0.3))),
        friction={"coefficient": (0.3, 0.2)},
        mismatch={"mass": 0.2, "random": True},
        topology=TopologySchedule(((0.05, graph.line(3, pinned=[0])),)),
    )


@pytest.mark.parametrize("how", sorted(COPIERS))
@pytest.mark.parametrize("scenario", ["paper", "rl", "everything_on", "encoder"])
def test_a_copied_env_continues_bit_for_bit(scenario: str, how: str) -> None:
    if scenario == "encoder":  # the encoders' state (last counts, velocity estimates) travels too
        sc = make_scenario("rl", noise=MeasurementNoise.preset("encoder"), delay={"steps": 2})
    else:
        sc = _everything_on() if scenario == "everything_on" else make_scenario(scenario)
    env = sync_env.parallel_env(sc)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    run_steps(env, 7, lambda _: {a: rng.uniform(-20, 20, 2).astype(np.float32) for a in env.agents})
    twin = COPIERS[how](env)
    for _ in range(12):
        actions = {a: rng.uniform(-20, 20, 2).astype(np.float32) for a in env.agents}
        a, b = env.step(actions), twin.step(actions)
        for agent in env.possible_agents:
            np.testing.assert_array_equal(a[0][agent], b[0][agent])
            assert a[1][agent] == b[1][agent]
            for key in REWARD_INFO_KEYS:
                assert a[4][agent][key] == b[4][agent][key]
    env.reset()
    twin.reset()  # the generator travelled with the copy: the same next random start
    np.testing.assert_array_equal(env.core.q, twin.core.q)
    np.testing.assert_array_equal(env.core.plant_params, twin.core.plant_params)


@pytest.mark.parametrize("how", sorted(COPIERS))
def test_a_copied_vector_env_continues_bit_for_bit(how: str) -> None:
    from sync_env.fronts.vector_env import SyncVectorEnv

    vec = SyncVectorEnv(_everything_on(), num_envs=3)
    vec.reset(seed=1)
    rng = np.random.default_rng(1)
    run_steps(vec, 5, lambda _: rng.uniform(-20, 20, (3, 3, 2)))
    twin = COPIERS[how](vec)
    for _ in range(40):  # past the 0.05 s switch and through autoresets
        tau = rng.uniform(-20, 20, (3, 3, 2))
        a, b = vec.step(tau), twin.step(tau)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
