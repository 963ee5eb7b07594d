"""The catalogue of scenario presets, and the gains each names for every law.

A preset is a function returning a :class:`~sync_env.scenario.Scenario`; each fills the
scenario's ``laws`` from :data:`LAWS`, the one table of which gain preset (or gains)
every scripted law uses on it, so ``make_controller(name, env.agent_specs)`` runs gains
that work there, and reproduce, the benchmark suites and the speed scripts read the
same table. :data:`UNSTABLE` says plainly where a law has no stable gains on a preset.

Presets register themselves in :data:`sync_env.scenario.PRESETS`, the table
:func:`~sync_env.scenario.make_scenario` reads; a user adds one with
:func:`register_preset`.

================  ===========================================================================
preset            what it is
================  ===========================================================================
paper             the paper's Section 4 case, exactly (dt = 1 ms, 20 s, Table 1 gains)
rl                the paper's network at 100 Hz with random starts and a 50 N·m limit
ur5               4 UR5s (URDF through Pinocchio, extra ``urdf``) on a pinned ring, 1 kHz
planar10          4 ten-link planar arms on a pinned ring, 1 kHz
================  ===========================================================================
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from sync_env import rl_tasks
from sync_env.graph import paper_graph
from sync_env.options import InitialState
from sync_env.reward import Reward
from sync_env.scenario import PRESETS, Scenario

# Law name -> the keyword options that pick its gains, per preset. Why each holds:
# - paper: the paper's Tables 1 and 2 (the laws' defaults); RBF keeps its working
#   network (its "paper" preset is the paper's switched-off network, a reproduction
#   case, not gains for this scenario).
# - rl: 100 Hz hold; Table 1 is past the sampled-data limit there (see
#   sync_env.agents.backstepping.GAIN_PRESETS["rl"]), so every law has an rl preset.
# - ur5, planar10: set by the sampled-data limit dt·(k_z/λmin(M) + k·d_i) < 1 with
#   λmin(M) = 0.0158 kg·m² (the UR5's last wrist) and 0.051 (the ten-link armature).
LAWS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {
        "backstepping": {"gains": "paper"},
        "backstepping-paper": {"gains": "paper"},
        "pd": {"preset": "paper"},
        "pid": {"preset": "paper"},
        "computed-torque": {"preset": "paper"},
    },
    "rl": {
        "backstepping": {"gains": "rl"},
        "backstepping-paper": {"gains": "rl"},
        "rbf": {"preset": "rl"},
        "pd": {"preset": "rl"},
        "pid": {"preset": "rl"},
        "computed-torque": {"preset": "rl"},
    },
    "ur5": {
        "backstepping": {"gains": "ur5"},
        "rbf": {"preset": "ur5"},  # filtered composite learning on the ur5 leader's network
        "backstepping-paper": {"gains": "ur5"},
        "pd": {"preset": "ur5"},
        "pid": {"preset": "ur5"},
        "computed-torque": {"preset": "ur5"},
    },
    "planar10": {
        "backstepping": {"gains": "planar10"},
        "backstepping-paper": {"gains": "planar10"},
        "pd": {"preset": "planar10"},
    },
}

UNSTABLE: dict[str, dict[str, str]] = {
    "planar10": {
        "rbf": "the RBF law needs a network placed on the leader's region: "
        "sync-env reproduce --scenario planar10 runs it",
        "pid": "no consensus PID gains synchronise the ten-link chain at 1 kHz",
        "computed-torque": "no gains were tuned for the ten-link chain",
    },
}
"""Preset -> law -> why the law has no stable default there (simulate prints it)."""


def paper() -> Scenario:
    """The paper's Section 4 case, exactly: 3 followers, A of eq. 43, b = (0.5, 0.4, 0),
    leader sin t·sin(2 cos t) on both joints, q(0) = (20, 20), (10, 10), (−10, −10) deg,
    q̇(0) = 0, dt = 1 ms, 20 s. The paper has no torque limit; the 5000 N·m here is
    never reached (the laws peak at ≈ 740 N·m at t = 0) and keeps the action space
    finite, as PettingZoo's checkers and bounded policies need."""
    return Scenario(
        name="paper",
        laws=LAWS["paper"],
        graph=paper_graph(),
        initial=InitialState(q=np.deg2rad([[20.0, 20.0], [10.0, 10.0], [-10.0, -10.0]])),
        dt=1e-3,
        substeps=1,
        horizon=20.0,
        torque_limit=5000.0,
    )


def rl() -> Scenario:
    """The paper's network and leader at an RL-friendly control rate, with random starts
    and a realistic torque limit. The reason for each number is beside it."""
    return Scenario(
        name="rl",
        laws=LAWS["rl"],
        graph=paper_graph(),  # same network as the paper, so results compare with it
        initial=InitialState(
            q=np.zeros(2),  # the leader starts at q0(0) = 0 rad
            q_spread=0.5,  # ±0.5 rad (±29°): as far off as the paper's starts, both signs
            qd_spread=0.5,  # ±0.5 rad/s: arms not at rest when the episode starts
        ),
        dt=0.01,  # 100 Hz: a common robot control / RL decision rate; 10x fewer decisions
        substeps=10,  # physics at 1 kHz, the paper's integration step
        horizon=10.0,  # 1000 decisions; covers 1.6 periods (2π s) of the leader
        torque_limit=50.0,  # ~2x the largest static gravity torque (23.9 N·m at joint 1)
        reward=Reward(),  # bounded log shape; effort beyond gravity, scaled by the 50 N·m limit
        speed_bound=50.0,  # 5x the fastest the laws drive the arms; beyond it is a runaway
        learning_features=True,  # ξ_i, ξ̇_i, e_i at fixed scales: what a network learns from
    )


UR5_POSE = (0.0, -1.2, 1.4, -1.8, -1.57, 0.0)
"""The ur5 preset's centre pose, rad: elbow up, wrist level, well inside the joint limits."""


def ur5() -> Scenario:
    """4 UR5s (example-robot-data's URDF through Pinocchio: the ``urdf`` extra) on a ring
    with followers 1 and 3 pinned, tracking a smooth joint-space leader that stays inside
    the URDF's joint limits (each joint swings ±0.4 rad around :data:`UR5_POSE` at
    0.1–0.2 Hz, at most 0.5 rad/s, far below the 3.15 rad/s velocity limits). The torque
    limits are the URDF's per-joint effort limits (150, 150, 150, 28, 28, 28 N·m) and the
    position limits its joint ranges (±2π rad: checked against the leader and the
    starts, and flagged per follower in ``info``; there are no joint stops). Followers
    start 0.05–0.1 rad off the leader, at rest: backstepping's start transient then stays
    within every joint's URDF effort limit (peaks measured at 19.3, 46.2, 22.0, 19.1,
    16.3, 16.1 N·m under ``gains="rl"``, no step clipped; starts twice as far off drive
    the wrists to 37 N·m). 1 kHz control, 10 s."""
    from sync_env.graph import ring
    from sync_env.leader import SinusoidLeader
    from sync_env.urdf_model import URDFModel, URDFParams, urdf_bounds

    model = URDFModel("ur5")
    bounds = urdf_bounds(model)
    amplitude = (0.4,) * 6
    low, high = bounds["position_limits"]
    pose = np.asarray(UR5_POSE)
    assert np.all(pose - amplitude > low) and np.all(pose + amplitude < high)  # inside the limits
    offsets = np.array([[0.05, -0.05, 0.05, -0.05, 0.05, -0.05], [-0.1, 0.05, -0.05, 0.1, -0.05, 0.05]])
    q0 = np.concatenate([offsets, -offsets]) + pose
    return Scenario(
        name="ur5",
        laws=LAWS["ur5"],
        graph=ring(4, pinned=[0, 2]),
        robots=(URDFParams(),),
        model=model,
        leader=SinusoidLeader(
            amplitude=amplitude,
            frequency=(0.1, 0.15, 0.2, 0.1, 0.15, 0.2),
            phase=(0.0,) * 6,
            offset=UR5_POSE,
        ),
        initial=InitialState(q=q0, qd=np.zeros(6)),
        dt=1e-3,
        horizon=10.0,
        torque_limit=bounds["torque_limit"],
        position_limits=bounds["position_limits"],
        speed_bound=50.0,
    )


def planar10() -> Scenario:
    """4 ten-link planar arms (uniform rods, 1 kg and 0.25 m each, 0.05 kg·m² of
    armature per joint: without it λmin(M) is 1.4e-3 kg·m² against λmax ≈ 6, too stiff
    for a 1 kHz velocity loop) on a ring with
    followers 1 and 3 pinned; the leader swings every joint ±0.3 rad at 0.2 Hz around
    a shallow curl (0.1 rad per joint), with phases spread over the chain. Followers start
    within ±0.1 rad of it (seeded), at rest. 1 kHz control, 10 s."""
    from sync_env.graph import ring
    from sync_env.leader import SinusoidLeader
    from sync_env.planar_arm import PlanarArm, PlanarArmParams

    n = 10
    return Scenario(
        name="planar10",
        laws=LAWS["planar10"],
        graph=ring(4, pinned=[0, 2]),
        robots=(PlanarArmParams.uniform(n, mass=1.0, length=0.25, armature=0.05),),
        model=PlanarArm(n),
        leader=SinusoidLeader(
            amplitude=(0.3,) * n,
            frequency=(0.2,) * n,
            phase=tuple(0.3 * k for k in range(n)),
            offset=(0.1,) * n,
        ),
        initial=InitialState(q=np.full(n, 0.1), qd=np.zeros(n), q_spread=0.1),
        dt=1e-3,
        horizon=10.0,
        torque_limit=500.0,
        speed_bound=50.0,
    )


def register_preset(
    name: str, build: Callable[[], Scenario], laws: Mapping[str, Mapping[str, Any]] | None = None
) -> None:
    """Add a preset: ``make_scenario(name)`` then calls ``build()``; ``laws`` (law name ->
    gain options) is recorded in :data:`LAWS` for the registry's builders."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a preset name must be a non-empty string, got {name!r}")
    if not callable(build):
        raise TypeError(f"preset {name!r}: build must be a function returning a Scenario")
    PRESETS[name] = build
    LAWS[name] = {k: dict(v) for k, v in (laws or {}).items()}


for _name, _build in {"paper": paper, "rl": rl, "ur5": ur5, "planar10": planar10}.items():
    PRESETS[_name] = _build

# The RL benchmark's tasks (sync_env.rl_tasks): the rl preset under model mismatch, an
# imperfect network (one where backstepping still synchronises, one where it does not)
# and a 10-follower random graph, and the rl preset with aggregated neighbours (for training
# the generalisation rows); the rl preset's gains on each.
for _name, _build in {
    "rl-mismatch": rl_tasks.rl_mismatch,
    "rl-network": rl_tasks.rl_network,
    "rl-network-severe": rl_tasks.rl_network_severe,
    "rl-graph": rl_tasks.rl_graph,
    "rl-aggregated": rl_tasks.rl_aggregated,
}.items():
    register_preset(_name, _build, laws=LAWS["rl"])
