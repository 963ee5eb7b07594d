"""The RL benchmark's primary score and its evaluation protocol.

**Evaluation episodes.** Episode k of a task uses seed ``s = EVAL_SEED_BASE + k`` and is a
concrete Scenario plus a reset seed (:func:`evaluation_episodes`): the initial state
(and, on the network tasks, each link's delay and the noise) come from ``reset(seed=s)``;
on the mismatch task every follower's link masses are drawn from ``s``
(nominal × U(0.7, 1.3), as :class:`~sync_env.perturbations.ModelMismatch` draws them in
training); on the graph task the graph is :func:`sync_env.rl_tasks.graph_for` (s). The
seeds start at 10 000: training uses seeds from 0 and the reward tests 0–4.

**Metrics of one episode** (:func:`episode_metrics`): steady-state error = RMS of
q_i − q0 over 5–10 s, all followers and joints (rad); transient error = the same over
0–5 s; the env's return per follower; diverged or not.

**Primary score** (:func:`normalised_score`), per episode, on a log scale because the
errors span five decades::

    score = ln(e_zero / e) / ln(e_zero / e_ref)

with e the policy's steady-state error, e_zero the zero-torque policy's and e_ref that of
backstepping (``gains="rl"``) given the exact plant on a perfect network, both on the same
episode (same start, masses and graph; :func:`reference_scenario`). So 0 is zero torque and
1 is the model-based law under ideal conditions; > 1 beats it. A diverged episode, or
one worse than zero torque by more than the law beats it, scores :data:`SCORE_FLOOR`.
A policy **solves** a task when the IQM of its scores is ≥ :data:`SOLVED` (0.9: on the
nominal task, where ln(e_zero/e_ref) ≈ 11.5, about 3× backstepping's error).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sync_env.agents.residual import make_law
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

from sync_env import describe_agents
from sync_env.options import CommDelay, MeasurementNoise
from sync_env.perturbations import ModelMismatch
from sync_env.rl_tasks import MASS_RANGE, TASK_OVERRIDES, TASKS, graph_for
from sync_env.robot import TwoLinkParams
from sync_env.scenario import Scenario

EVAL_SEED_BASE = 10_000
EPISODES = 20
STEADY_WINDOW = (5.0, 10.0)  # s
TRANSIENT_WINDOW = (0.0, 5.0)  # s
SCORE_FLOOR = -1.0
SOLVED = 0.9

PolicyFactory = Callable[[Scenario], Any]
"""scenario -> a team policy obs (B, m, dim) -> torques (B, m, n) N·m, built for its agents."""


@dataclass(frozen=True, eq=False)
class EvalEpisode:
    """One evaluation episode: the scenario to run and its reset seed."""

    task: str
    index: int
    seed: int
    scenario: Scenario


def _plant(seed: int, m: int) -> tuple[TwoLinkParams, ...]:
    """m arms with each link mass × U(1 − MASS_RANGE, 1 + MASS_RANGE) drawn from ``seed``."""
    rng = np.random.default_rng([seed, 1])
    base = TwoLinkParams()
    f = rng.uniform(1 - MASS_RANGE, 1 + MASS_RANGE, (m, 2))
    return tuple(dataclasses.replace(base, m1=base.m1 * a, m2=base.m2 * b) for a, b in f)


def evaluation_episodes(task: str, n: int = EPISODES, base: int = EVAL_SEED_BASE) -> list[EvalEpisode]:
    """The task's first ``n`` evaluation episodes from seed ``base`` on (see the module docstring)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; tasks are {sorted(TASKS)}")
    if n < 1:
        raise ValueError(f"need at least one evaluation episode, got {n}")
    train = TASKS[task]()
    out = []
    for k in range(n):
        seed = base + k
        sc = train
        if task == "graph":
            sc = sc.replace(graph=graph_for(seed))
        if "mismatch" in TASK_OVERRIDES[task]:  # the draw made explicit: fixed masses, nominal model kept
            sc = sc.replace(
                mismatch=ModelMismatch(),
                robots=_plant(seed, sc.num_followers),
                nominal_robots=(TwoLinkParams(),),
            )
        out.append(EvalEpisode(task, k, seed, sc))
    return out


def reference_scenario(scenario: Scenario) -> Scenario:
    """The episode under ideal conditions: the controller told the exact plant, a perfect network."""
    return scenario.replace(nominal_robots=None, noise=MeasurementNoise(), delay=CommDelay())


def law(name: str) -> PolicyFactory:
    """A scripted law with the ``rl`` gains, built for each episode's agents."""
    return lambda sc: make_law(name, describe_agents(sc), scenario="rl")


def zero_torque(sc: Scenario) -> Callable[[np.ndarray], np.ndarray]:
    shape = (sc.num_followers, sc.n_dof)
    return lambda obs: np.zeros((obs.shape[0], *shape))


class RandomPolicy:
    """Uniform torques in the action box, every step, from its own seeded generator."""

    def __init__(self, scenario: Scenario, seed: int = 0) -> None:
        limits = scenario.torque_limits
        if limits is None:
            raise ValueError("the random policy needs a torque limit to draw from")
        self.limits, self.m, self.seed = limits, scenario.num_followers, seed
        self.rng = np.random.default_rng(seed)

    def reset(self, **kwargs: Any) -> None:
        self.rng = np.random.default_rng(self.seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-self.limits, self.limits, (obs.shape[0], self.m, len(self.limits)))


def episode_metrics(r: Any) -> dict[str, float]:
    """steady (rad), transient (rad), return per follower, diverged (0/1) of a 1-env rollout."""
    steady = float(metrics.summarize(r, window=STEADY_WINDOW)["rms_tracking"][0])
    transient = float(metrics.summarize(r, window=TRANSIENT_WINDOW)["rms_tracking"][0])
    return {
        "steady": steady,
        "transient": transient,
        "return": float(np.mean(r.returns[0])),
        "diverged": float(r.diverged[0]),
    }


def normalised_score(e: float, e_zero: float, e_ref: float, diverged: bool = False) -> float:
    """ln(e_zero / e) / ln(e_zero / e_ref), floored at SCORE_FLOOR (see the module docstring)."""
    if not (e_zero > e_ref > 0):
        raise ValueError(f"the references must satisfy e_zero > e_ref > 0 rad, got {e_zero}, {e_ref}")
    if diverged or not math.isfinite(e):
        return SCORE_FLOOR
    if e <= 0:
        raise ValueError(f"a steady-state error must be > 0 rad, got {e}")
    return max(SCORE_FLOOR, math.log(e_zero / e) / math.log(e_zero / e_ref))


def run_episodes(
    factory: PolicyFactory, episodes: Sequence[EvalEpisode], ideal: bool = False
) -> list[dict[str, float]]:
    """Each episode's metrics under the policy (``ideal``: on :func:`reference_scenario`)."""
    out = []
    for ep in episodes:
        sc = reference_scenario(ep.scenario) if ideal else ep.scenario
        policy = factory(sc)
        out.append({"seed": ep.seed, **episode_metrics(run(policy, sc, num_envs=1, seed=ep.seed))})
    return out


def references(episodes: Sequence[EvalEpisode]) -> list[dict[str, float]]:
    """Per episode: e_zero (zero torque on the episode) and e_ref (exact-model
    backstepping under ideal conditions), steady-state errors in rad."""
    zero = run_episodes(zero_torque, episodes)
    ref = run_episodes(law("backstepping"), episodes, ideal=True)
    return [
        {"seed": ep.seed, "e_zero": z["steady"], "e_ref": r["steady"]}
        for ep, z, r in zip(episodes, zero, ref, strict=True)
    ]


def scores(results: Sequence[dict[str, float]], refs: Sequence[dict[str, float]]) -> np.ndarray:
    """The normalised score of each episode's result against its references, (episodes,)."""
    out = []
    for res, ref in zip(results, refs, strict=True):
        if res["seed"] != ref["seed"]:
            raise ValueError(f"result of seed {res['seed']} paired with the reference of seed {ref['seed']}")
        out.append(normalised_score(res["steady"], ref["e_zero"], ref["e_ref"], bool(res["diverged"])))
    return np.array(out)
