"""The registered env ids: one table, registered with PettingZoo and Gymnasium on ``import sync_env``.

Ids follow Gymnasium's convention: a change that can change results bumps the version,
and an old version either still makes the old env or fails with an error naming its
successor. To add a task, add a row to :data:`ENV_IDS` (and, when a row's behaviour
changes, bump its version and move the old id to :data:`RETIRED_IDS`).

>>> import pettingzoo, sync_env
>>> env = pettingzoo.make("parallel", sync_env.RL_ID, max_cycles=100)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import pettingzoo

Registry = Literal["pettingzoo", "gymnasium"]

# entry points by registry and PettingZoo view; strings, so registering imports nothing
_PARALLEL = "sync_env:parallel_env"
_AEC = "sync_env:env"
_SINGLE_AGENT = "sync_env.agents.single_agent_env:single_agent_env"
_RETIRED = "sync_env.registration:retired_env"

PAPER_ID = "sync-env/Paper-v1"
"""PettingZoo (parallel and AEC): the ``paper`` preset."""
RL_ID = "sync-env/RL-v1"
"""PettingZoo (parallel and AEC): the ``rl`` preset, the RL task."""
GYMNASIUM_ID = "sync-env/SingleAgent-v1"
"""Gymnasium: one learned follower of the ``rl`` preset, ``gym.make(GYMNASIUM_ID, law="backstepping")``."""


@dataclass(frozen=True)
class EnvId:
    """One registered id.

    Attributes:
        id: ``namespace/Name-vN``.
        registry: "pettingzoo" (registered in the parallel and the AEC registry) or
            "gymnasium" (the single-agent view).
        preset: the scenario preset the id builds (any Scenario field can still be
            overridden through ``make``'s keyword arguments).
        description: one line, for the env pages.
        history: what each version changed, newest last.
        kwargs: further default keyword arguments of the entry point.
    """

    id: str
    registry: Registry
    preset: str
    description: str
    history: tuple[str, ...]
    kwargs: dict[str, Any] = field(default_factory=dict)

    def entry_kwargs(self) -> dict[str, Any]:
        return {"scenario": self.preset, **self.kwargs}


# what round two changed under sync-env/Sync-v0 without a new version
_ROUND_TWO = (
    "round two's bounded log reward (with the divergence charge: sync_env.reward) replaced "
    "round one's quadratic one and the rl preset's observation grew from 26 to 48 entries, "
    "under the same id"
)
_SYNC_V0 = "v0 (sync-env/Sync-v0, retired): round one's quadratic reward, then round two's under the same id"

ENV_IDS: tuple[EnvId, ...] = (
    EnvId(
        PAPER_ID,
        "pettingzoo",
        "paper",
        "the paper's Section 4 case: 3 followers, dt = 1 ms, 20 s, |τ| ≤ 5000 N·m",
        (_SYNC_V0, "v1: the paper preset under its own id, with round two's bounded log reward"),
    ),
    EnvId(
        RL_ID,
        "pettingzoo",
        "rl",
        "the RL task: the paper's network at 100 Hz, random starts, 10 s episodes, |τ| ≤ 50 N·m",
        (
            "v0 (sync-env/Sync-v0 with scenario='rl', retired): round one's quadratic reward and "
            "26-entry observation, then round two's log reward and 48 entries under the same id",
            "v1: the rl preset under its own id, with round two's reward and 48-entry observation",
        ),
    ),
    EnvId(
        GYMNASIUM_ID,
        "gymnasium",
        "rl",
        "one learned follower of the RL task, the others driven by a scripted law (law=...)",
        (
            "v0 (sync-env/SingleAgent-v0, retired): registered in round two, with the log reward "
            "and the 48-entry observation",
            "v1: the version of the multi-agent ids; the env is v0's",
        ),
    ),
    *(
        EnvId(
            f"sync-env/{title}-v1",
            "pettingzoo",
            preset,
            description,
            ("v1: added with the RL benchmark's task suite (docs/RL-benchmark.md)",),
        )
        for title, preset, description in (
            (
                "RL-Mismatch",
                "rl-mismatch",
                "the RL task with every link mass drawn per episode from ×U(0.7, 1.3)",
            ),
            (
                "RL-Network",
                "rl-network",
                "the RL task under 1e-3 rad noise and 0–1 step delays (backstepping holds)",
            ),
            ("RL-NetworkSevere", "rl-network-severe", "the RL task under 3e-3 rad noise and 2–5 step delays"),
            ("RL-Graph", "rl-graph", "10 followers on a random graph, aggregated neighbours"),
        )
    ),
)
"""Every id sync-env registers, one row each."""


@dataclass(frozen=True)
class RetiredId:
    """An id no longer registered as an env: making it raises :class:`RetiredEnvError`."""

    id: str
    registry: Registry
    successors: tuple[str, ...]
    reason: str


RETIRED_IDS: tuple[RetiredId, ...] = (
    RetiredId("sync-env/Sync-v0", "pettingzoo", (PAPER_ID, RL_ID), _ROUND_TWO),
    RetiredId(
        "sync-env/SingleAgent-v0",
        "gymnasium",
        (GYMNASIUM_ID,),
        "renamed with the multi-agent ids, so that all three share version 1; it already had "
        "round two's reward, so its results compare with v1's",
    ),
)


class RetiredEnvError(gym.error.DeprecatedEnv):
    """A retired id was made; the message says why it was retired and names the successor."""


def retired_env(retired_id: str, **_: Any) -> Any:
    """The entry point of every retired id: raises, naming the id to use and why."""
    row = next(r for r in RETIRED_IDS if r.id == retired_id)
    raise RetiredEnvError(f"{row.id} is retired ({row.reason}); use {' or '.join(row.successors)}")


def _register(registry: Registry, name: str, kwargs: dict[str, Any], retired: bool = False) -> None:
    """Register ``name`` with Gymnasium, or in PettingZoo's parallel and AEC registries,
    unless it already is (``import sync_env`` may run this again after a reload)."""
    if registry == "gymnasium":
        if name not in gym.registry:
            gym.register(name, entry_point=_RETIRED if retired else _SINGLE_AGENT, kwargs=kwargs)
        return
    for view, entry_point, table in (
        ("parallel", _PARALLEL, pettingzoo.parallel_registry),
        ("aec", _AEC, pettingzoo.aec_registry),
    ):
        if name not in table:
            pettingzoo.register(view, name, entry_point=_RETIRED if retired else entry_point, kwargs=kwargs)


def register_all() -> None:
    """Register every row of :data:`ENV_IDS` and :data:`RETIRED_IDS`."""
    for row in ENV_IDS:
        _register(row.registry, row.id, row.entry_kwargs())
    for old in RETIRED_IDS:
        _register(old.registry, old.id, {"retired_id": old.id}, retired=True)
