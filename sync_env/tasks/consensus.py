"""The built-in task: every follower tracks the leader and stays in step with its
neighbours; the reward is tracking + sync + effort (:mod:`sync_env.reward`).

Its three terms are registered by name (``tracking``, ``sync``, ``effort``), so other
tasks can name them; each reads the positions relative to the task's offsets
(:attr:`StepContext.q_rel`), so a formation reuses them unchanged. The consensus task
computes the three together, as one compiled loop over (env, follower) when numba is
on (the padded slots' kernel of :mod:`sync_env.kernels`, the arcs' of
:mod:`sync_env.neighbour_sums`, both handed over by the core it binds to) or as numpy
array operations, in the same bits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sync_env.arrays import FloatArray
from sync_env.arrays import plain as _plain
from sync_env.reward import effort_term, reward_terms, sync_term, tracking_term
from sync_env.robot import TwoLinkArm
from sync_env.tasks.base import (
    RewardStage,
    RewardTerm,
    StepContext,
    Task,
    make_context,
    register_term,
    resolve_term,
    resolve_terms,
)

SyncCore = Any  # sync_env.core.SyncCore: the tasks read the core it binds them to, never import it


def static_load(core: SyncCore, q_applied: FloatArray, applied: FloatArray, diverged: Any) -> FloatArray:
    """g_i(q_i) (B, m, n) N·m of the true plant at the state the torque was applied in:
    what the effort term does not charge (the applied torque itself for the quadratic
    shape, which charges all of it)."""
    sim = core.sim
    if core.scenario.reward.shape != "log":
        return applied
    load = core.model.gravity(q_applied, sim.plant_params)
    if np.count_nonzero(diverged):  # a poked, non-finite start state: charge the whole torque
        load = np.where(np.isfinite(load), load, 0.0)
    return load


def _sync_inputs(core: SyncCore, q: FloatArray) -> tuple[Any, Any, Any]:
    """(nbr_index, weight in force, sync sums or None) for the sync term of positions q."""
    if core.layout.aggregated:  # over the arcs (O(m + E), the slots' bits)
        return None, None, core.sync_sums(q)
    return core.nbr_index, core.graph_now()[0], None


def _tracking(ctx: StepContext) -> FloatArray:
    return tracking_term(ctx.core.scenario.reward, ctx.q_rel, ctx.q0)


def _sync(ctx: StepContext) -> FloatArray:
    return sync_term(ctx.core.scenario.reward, ctx.q_rel, *_sync_inputs(ctx.core, ctx.q_rel))


def _effort(ctx: StepContext) -> FloatArray:
    load = static_load(ctx.core, ctx.q_applied, ctx.torque, ctx.diverged)
    return effort_term(ctx.core.scenario.reward, ctx.torque, load, ctx.core.effort_normaliser)


# Their values already carry the Reward's weights (w / Σw for the log shape): scale 1.
TRACKING = register_term(
    RewardTerm("tracking", _tracking, bounds=(-1.0, 0.0), check=False,
               description="log cost of ‖q_i − δ_i − q0‖ (rad), weight w_t / Σw"),
)  # fmt: skip
SYNC = register_term(
    RewardTerm("sync", _sync, bounds=(-1.0, 0.0), check=False,
               description="log cost of the weighted RMS distance to the neighbours (rad), weight w_s / Σw"),
)  # fmt: skip
EFFORT = register_term(
    RewardTerm("effort", _effort, bounds=(-1.0, 0.0), check=False,
               description="Σ_k ((τ_ik − g_ik) / τ_s,k)² / n, at most 1, weight w_e / Σw"),
)  # fmt: skip
BUILT_IN_TERMS = (TRACKING, SYNC, EFFORT)


@dataclass(frozen=True)
class ConsensusTask(Task):
    """Track the leader and synchronise: q_i → q0 for every follower.

    Args:
        extra_terms: more reward terms, by registered name or as :class:`RewardTerm`,
            summed after tracking, sync and effort (and before divergence).
    """

    extra_terms: Sequence[str | RewardTerm] = ()
    name = "consensus"

    def __post_init__(self) -> None:
        terms = resolve_terms("ConsensusTask", self.extra_terms)  # unknown names: a clear error now
        names = [t.name for t in (*BUILT_IN_TERMS, *terms)]
        if len(set(names)) != len(names):
            raise ValueError(f"{type(self).__name__}: reward term names must be unique, got {names}")
        object.__setattr__(self, "extra_terms", tuple(self.extra_terms))

    def terms(self, core: SyncCore | None = None) -> tuple[RewardTerm, ...]:
        return (*BUILT_IN_TERMS, *(resolve_term(t) for t in self.extra_terms))

    def describe(self) -> dict[str, Any]:
        return {"task": self.name, "extra_terms": [resolve_term(t).name for t in self.extra_terms]}

    def bind(self, core: SyncCore) -> RewardStage:
        """The fused stage: the three built-in terms in one pass (compiled where it can be),
        then the extra terms on the step's context."""
        built_in = _fused_stage(core)
        extras = tuple(resolve_term(t) for t in self.extra_terms)
        if not extras:
            return built_in

        def stage(q_applied: FloatArray, leader: Any, applied: FloatArray, graph: Any, diverged: Any) -> Any:
            terms = built_in(q_applied, leader, applied, graph, diverged)
            ctx = make_context(core, None, q_applied, leader, applied, diverged)
            for term in extras:
                terms[term.name] = term.evaluate(ctx)
            return terms

        return stage


def _fused_stage(core: SyncCore) -> RewardStage:
    """tracking, sync and effort together for this core: under the log shape with numba
    on, the two-link arm's compiled kernel, or for any other model on neighbour slots
    the any-model kernel on its static load (:func:`_any_model_stage`); else numpy
    (the same bits given the same load)."""
    kernels = core.kernels
    spec = core.scenario.reward
    two_link = isinstance(core.model, TwoLinkArm)
    compiled = kernels is not None and spec.shape == "log" and (two_link or not core.layout.aggregated)
    if not compiled:

        def numpy_stage(
            q_applied: FloatArray, leader: Any, applied: FloatArray, graph: Any, diverged: Any
        ) -> Any:
            q = core.sim.q
            load = static_load(core, q_applied, applied, diverged)
            index, weight, sums = _sync_inputs(core, q)
            if sums is None:
                weight = graph[0]
            return reward_terms(
                spec, q, leader[0], applied, load, index, weight, core.effort_normaliser, sums
            )

        return numpy_stage
    constants = _log_constants(core)
    if not two_link:
        return _any_model_stage(core, constants)
    B, m = core.num_envs, core.m
    fixed_weight = core.fixed_graph[0]
    arcs = core.arcs
    if core.layout.aggregated:  # the sync term over the arcs
        kernel = core.neighbour_kernels.rewards

        def aggregated_stage(
            q_applied: FloatArray, leader: Any, applied: FloatArray, graph: Any, diverged: Any
        ) -> Any:
            out = np.empty((3, B, m))
            arc_weight, degree, _count = core.arcs_now()
            sim = core.sim
            params = sim.plant_params if sim.plant_params.ndim == 3 else sim.plant_params[None]
            kernel(
                sim.q, _plain(q_applied), leader[0], _plain(applied), _plain(params), arcs.indptr,
                arcs.indices, arc_weight, degree, *constants, out,
            )  # fmt: skip
            return _terms(out)

        aggregated_stage.kernel = kernel  # type: ignore[attr-defined]
        return aggregated_stage
    K = core.nbr_index.shape[1]
    kernel = kernels.rewards(K, core.threaded_agents)
    nbr_index = core.nbr_index

    fixed_params = _plain(core.sim.plant_params[None]) if core.sim.plant_params.ndim == 2 else None

    def arguments(
        q: FloatArray, q_applied: FloatArray, leader: Any, applied: FloatArray, graph: Any, out: FloatArray
    ) -> tuple[Any, ...]:
        """The kernel's arguments for the terms at state q into out (3, B, m)."""
        weight = graph[0]
        w = weight if weight.ndim == 3 else fixed_weight
        params = fixed_params if fixed_params is not None else _plain(core.sim.plant_params)
        return (q, q_applied, leader[0], applied, params, nbr_index, w, *constants, out)

    def padded_stage(
        q_applied: FloatArray, leader: Any, applied: FloatArray, graph: Any, diverged: Any
    ) -> Any:
        out = np.empty((3, B, m))
        kernel(*arguments(core.sim.q, q_applied, leader, applied, graph, out))
        return _terms(out)

    padded_stage.kernel = kernel  # type: ignore[attr-defined]  # which build it runs (tests read it)
    # for a core that runs the step's kernels in one call (SyncCore._bind_fused)
    padded_stage.arguments = arguments  # type: ignore[attr-defined]
    padded_stage.terms = _terms  # type: ignore[attr-defined]
    return padded_stage


def _terms(out: FloatArray) -> dict[str, FloatArray]:
    """The terms of a reward kernel's output (3, B, m), by name."""
    return {"tracking": out[0], "sync": out[1], "effort": out[2]}


def _log_constants(core: SyncCore) -> tuple[Any, ...]:
    """The log-shape reward kernels' constants: the weights over their sum, ε, the log
    norm, then the effort normaliser (n τ_ref², ratios (n,))."""
    spec = core.scenario.reward
    scale = 1.0 / (spec.tracking + spec.sync + spec.effort)
    return (
        spec.tracking * scale, spec.sync * scale, spec.effort * scale, spec.error_floor, spec.log_norm,
        *core.effort_normaliser,
    )  # fmt: skip


def _any_model_stage(core: SyncCore, constants: tuple[Any, ...]) -> RewardStage:
    """The compiled stage of a model without a two-link kernel, on neighbour slots: the
    static load g_i(q_applied) from the model's compiled gravity when it has one
    (``compiled_gravity()``: URDF robots, planar arms), else its numpy gravity, then
    :func:`sync_env.kernels.any_model_reward_loop`. The numpy stage's formulas in its
    order: the same bits given the same load (a compiled load differs from numpy's in
    the last bits at most)."""
    B, m, n = core.num_envs, core.m, core.n
    kernel = core.kernels.any_model_rewards(n, core.nbr_index.shape[1])
    hook = getattr(core.model, "compiled_gravity", None)
    gravity = hook() if hook is not None else None
    nbr_index, fixed_weight = core.nbr_index, core.fixed_graph[0]
    fixed_params = _plain(core.sim.plant_params[None]) if core.sim.plant_params.ndim == 2 else None

    def any_model_stage(
        q_applied: FloatArray, leader: Any, applied: FloatArray, graph: Any, diverged: Any
    ) -> Any:
        sim = core.sim
        if gravity is None:
            load = _plain(core.model.gravity(q_applied, sim.plant_params))
        else:
            load = np.empty((B, m, n))
            gravity(_plain(q_applied), fixed_params if fixed_params is not None else _plain(sim.plant_params),
                    load)  # fmt: skip
        weight = graph[0]
        out = np.empty((3, B, m))
        kernel(sim.q, leader[0], _plain(applied), load, nbr_index,
               weight if weight.ndim == 3 else fixed_weight, *constants, out)  # fmt: skip
        return _terms(out)

    any_model_stage.kernel = kernel  # type: ignore[attr-defined]  # which build it runs (tests read it)
    return any_model_stage
