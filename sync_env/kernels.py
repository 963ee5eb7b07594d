"""Optional numba kernels: the core's per-step work as one compiled loop per stage.

At the batch sizes of a PettingZoo env (3 arms) numpy spends its time in per-call
overhead, about a microsecond for each of the ~150 small array operations of a step;
at 4096 envs it spends it in memory traffic, one temporary array per operation.
Each kernel below is a loop that does a stage's arithmetic in registers and writes its
result once: the advance kernel over all B·m arms as a structure of arrays (blocks of
ARM_BLOCK arms, substeps outside, arms inside, which LLVM vectorises), the
observation, feature and reward kernels over (env, follower). Large batches can run
on several threads: slices of the batch through the same compiled kernel, chosen per
call by :class:`ThreadChoice` (see PARALLEL_MIN_ARM_STEPS for when the core offers it).

One implementation of the physics: the integration kernel calls
:func:`sync_env.integrator.rk4_two_link_step`, which calls
:func:`sync_env.robot.two_link_accel`; numba compiles those same Python functions
(``register_jitable``), and the numpy path of the core runs them un-compiled on whole
arrays. The observation, feature and reward kernels are loops over the same formulas as
the numpy functions :func:`sync_env.observation.build_observations`,
:func:`~sync_env.observation.write_features` and :func:`sync_env.reward.reward_terms`
(sharing their elementwise helpers), in the same order of operations;
tests/test_vector_env.py checks that both paths agree bit for bit.

Why numba and not numpy with preallocated buffers: ``sync-env bench`` times both
backends in one run. On this project's 2-core reference machine the kernels step the
paper network 5-10x faster than numpy at 1 to 64 envs (where numpy's per-call
overhead dominates) and about 3x faster at 4096 envs (where numpy's temporaries
dominate); the numpy path remains the fallback.

numba is a dependency; where it cannot be imported, or ``SYNC_ENV_DISABLE_JIT=1`` or
``NUMBA_DISABLE_JIT=1`` is set, :func:`load` returns ``None`` and the core uses numpy
(the first time for a missing numba, it logs that this is the slow fallback).
Compiled code is cached on disk (numba's ``cache=True``); the cache is keyed on the
contents of every source file the kernels compile in (this file, integrator.py,
robot.py, ...), so editing the dynamics can never leave a stale compiled copy in use.
Each kernel is compiled on its first call, for the argument types of that call only.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import logging
import os
import time
from collections.abc import Callable, Sequence
from types import CellType, FunctionType, ModuleType
from typing import Any

import numpy as np

from sync_env import fastmath, integrator, jit_cache, observation, reward, robot, thread_pool
from sync_env.observation import ObservationLayout

# a bad NUMBA_* variable is named in one line and leaves numba unused (jit_cache); the
# kernels use no prange (threads run slices of a batch: see ThreadChoice)
jit_cache.import_prange()

DISABLE_ENV = "SYNC_ENV_DISABLE_JIT"

# Modules whose functions are compiled into the kernels: their sources key the cache.
_INLINED_MODULES: tuple[ModuleType, ...] = (integrator, robot, reward, observation, fastmath)
# Inlined by numba before LLVM sees them (``inline="always"``): LLVM's own inliner
# leaves the dynamics as calls (too large), and a call in the loop over arms stops it
# vectorising. sincos is small enough for LLVM to inline.
_INLINED_FUNCTIONS = (
    robot.two_link_gravity,
    robot.two_link_gravity_trig,
    robot.two_link_terms,
    robot.two_link_accel,
    integrator.rk4_two_link_step,
)  # and this module's arm_reward_terms (see load)
# Called, not inlined: called many times per kernel (LLVM inlines them in the machine
# code) or a loop of their own
_CALLED_FUNCTIONS = (robot.sincos, observation.symlog)


def _flag(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() not in ("", "0", "false", "no")


def jit_unavailable_reason() -> str | None:
    """Why the kernels cannot be used here, or None when they can. When the cause is
    that numba cannot be imported, the first call also logs :data:`SLOW_FALLBACK`."""
    if _flag(DISABLE_ENV):
        return f"{DISABLE_ENV} is set"
    if _flag("NUMBA_DISABLE_JIT"):
        return "NUMBA_DISABLE_JIT is set"
    if jit_cache.problem() is not None:
        return jit_cache.problem()
    try:
        import numba
    except ImportError as exc:
        _notice("fallback", SLOW_FALLBACK.format(cause=exc))
        return f"numba cannot be imported ({exc}): pip install numba"
    if numba.config.DISABLE_JIT:
        return "numba's JIT is disabled (numba.config.DISABLE_JIT)"
    return None


# ----------------------------------------------------------------------------- notices
# Two one-line notices, each at most once per process, through the ``sync_env`` logger
# at WARNING: with logging unconfigured, Python's last-resort handler prints the bare
# line on stderr; ``logging.getLogger("sync_env").setLevel(logging.ERROR)`` silences
# them. Not ``warnings.warn``: under ``-W error`` (pytest's filterwarnings = error, a
# common CI setting) a warning is an exception, and neither notice reports an error:
# the numpy backend gives the same numbers, only slower, and compiling is expected.

LOGGER = logging.getLogger("sync_env")

SLOW_FALLBACK = (
    "sync-env: running on the numpy backend, the slow fallback (about 100x fewer steps/s "
    "than the compiled kernels) because numba cannot be imported ({cause}); "
    "`pip install numba` gives the fast backend"
)
"""Logged the first time the compiled kernels are found missing."""

COMPILING = (
    "sync-env: compiling the numba kernels this configuration uses (first use: a few seconds; {cache})"
)
"""Logged when the first kernel of the process starts compiling (not when it loads from
the disk cache)."""

_noticed: set[str] = set()
_cache_status: dict[str, str] = {}  # the last compiler's status["cache"]


def _notice(key: str, message: str) -> None:
    if key not in _noticed:
        _noticed.add(key)
        LOGGER.warning(message)


@functools.cache
def _listen_for_compiles() -> None:
    """Log :data:`COMPILING` when numba starts compiling a function of this package
    (numba's event API: "numba:compile" fires on a compile, not on a disk-cache load).
    Registered once, by the first :func:`compiler`."""
    from numba.core import event

    class CompileNotice(event.Listener):  # type: ignore[misc]
        def on_start(self, ev: Any) -> None:
            if "compiling" in _noticed:
                return
            module = getattr(getattr(ev.data.get("dispatcher"), "py_func", None), "__module__", "") or ""
            if module.split(".")[0] == __name__.split(".")[0]:
                cache = _cache_status.get("cache", "disk")
                where = "cached on disk for later runs" if cache == "disk" else f"not cached: {cache}"
                _notice("compiling", COMPILING.format(cache=where))

        def on_end(self, ev: Any) -> None:
            pass

    event.register("numba:compile", CompileNotice())


# ----------------------------------------------------------------------------- kernels
# Plain Python loops; ``load`` compiles them. Shapes: B envs, m followers, n joints,
# K neighbour slots. Arrays whose leading axis has length 1 are shared by every env.


def clip_value(x, limit):  # type: ignore[no-untyped-def]
    """x clipped to [−limit, limit] (np.clip's value for finite x; a conditional, not
    min/max, which numba compiles as generic functions of their own)."""
    return -limit if x < -limit else (limit if x > limit else x)


def within(x, bound):  # type: ignore[no-untyped-def]
    """|x| ≤ bound; False for NaN, so a NaN state counts as diverged."""
    return abs(x) <= bound


# a few operations each, called at a few sites: copied in (a function compiled on its
# own costs 30-60 ms of compile time). Not clip_value: numba's inliner mis-scopes the
# branches of a function it copies twice into one caller (NumbaIRAssumptionWarning)
_INLINED_SMALL = (within, reward.log_cost)


ARM_BLOCK = 256
"""Arms per block of the advance kernel: a block's state, torques and parameters
(11 float64 per arm, 22 KB) stay in the L1 cache over all substeps."""

ARM_VECTOR = 8
"""Arms per vector of the advance kernel's inner loop (8 float64 in 512 bits): blocks
of a multiple of it leave no scalar remainder."""

PARALLEL_MIN_ARM_STEPS = 8192
"""Arm-substeps per control step (B·m·substeps) from which the core offers the advance
kernel threads (``Kernels.advance_two_link_threaded``, a :class:`ThreadChoice`); below
it a call is too short for a second thread to pay for its hand-off. Whether a call
then runs on one thread or on numba's thread count is decided per call by
measurement, so a busy machine never makes the threaded step slower than the serial
one by more than :data:`EXPLORE_COST`. Results are bit-identical either way."""

PARALLEL_MIN_AGENTS = 8192
"""Agents per step (B·m) from which the core offers the observation, feature and
reward kernels threads (the same :class:`ThreadChoice`)."""


def advance_two_link(  # type: ignore[no-untyped-def]
    q, qd, tau, external, limit, params, h, substeps, speed_bound, position_bound, q_out, qd_out, applied,
    clipped, out, friction=None,
):  # fmt: skip
    """One control period of every two-link arm: clip τ (B, m, 2) to ±limit, per joint
    (2,) N·m (``applied``, ``clipped`` (B, m)), add the ``external`` torques (B, m, 2) or None
    (compiled out), integrate ``substeps`` RK4 steps of h s with params (1 or B, m, 5)
    and viscous ``friction`` (2,) N·m·s/rad or None into q_out, q̇_out, and flag in out
    (B,) every env with some |q| > position_bound, |q̇| > speed_bound or a non-finite
    value. Every array C-contiguous.

    Structure of arrays: the B·m arms, taken flat, in blocks of about ARM_BLOCK (with
    shared parameters, a multiple of m and of ARM_VECTOR where that fits); each block is copied into an
    (11, block) scratch (q1, q2, q̇1, q̇2, τ1, τ2, m1, m2, l1, l2, g0), stepped with the
    substeps outside and the arms inside (the innermost loop, which LLVM vectorises,
    512 bits wide where the CPU has AVX-512: no branch, no libm call, no division check
    with ``error_model="numpy"``), and copied back. Parameters shared by the envs are
    copied into the scratch once per call (every block starts at follower 0). Every
    arm's arithmetic is the same wherever its block starts, so a batch stepped in
    slices (on several threads) gives the same bits as stepped whole.
    """
    B, m = q.shape[0], q.shape[1]
    N = B * m
    shared = params.shape[0] == 1
    viscous = friction is not None
    c1 = 0.0
    c2 = 0.0
    if friction is not None:
        c1 = friction[0]
        c2 = friction[1]
    # flat views: arm f = b·m + i (plain loops over f vectorise; (b, i) counters do not)
    qf, qdf, tauf = q.reshape(N, 2), qd.reshape(N, 2), tau.reshape(N, 2)
    q_of, qd_of, appf, clf = (
        q_out.reshape(N, 2),
        qd_out.reshape(N, 2),
        applied.reshape(N, 2),
        clipped.reshape(N),
    )
    pf = params.reshape(params.shape[0] * m, 5)
    if external is not None:  # compiled out with None
        ef = external.reshape(N, 2)
    # with shared parameters, blocks of whole followers (the same parameter rows in each)
    # and of whole vectors (no scalar remainder): a multiple of lcm(m, ARM_VECTOR) arms
    g = 1
    while g < ARM_VECTOR and m % (2 * g) == 0:
        g *= 2
    unit = m * (ARM_VECTOR // g)
    whole = shared and unit <= ARM_BLOCK
    block = (ARM_BLOCK // unit) * unit if whole else ARM_BLOCK
    x = np.empty((11, block))
    if whole:
        for k in range(block):
            i = k % m
            for c in range(5):
                x[6 + c, k] = pf[i, c]
    lim1 = limit[0]
    lim2 = limit[1]
    for lo in range(0, N, block):
        size = block if N - lo > block else N - lo  # not min(): a function of its own
        for k in range(size):  # gather the block's arms into the scratch's columns
            f = lo + k
            r1 = tauf[f, 0]
            r2 = tauf[f, 1]
            t1 = clip_value(r1, lim1)
            t2 = clip_value(r2, lim2)
            appf[f, 0] = t1
            appf[f, 1] = t2
            clf[f] = t1 != r1 or t2 != r2
            if external is not None:  # external torques add to the clipped actuator torque
                t1 = t1 + ef[f, 0]
                t2 = t2 + ef[f, 1]
            x[0, k] = qf[f, 0]
            x[1, k] = qf[f, 1]
            x[2, k] = qdf[f, 0]
            x[3, k] = qdf[f, 1]
            x[4, k] = t1
            x[5, k] = t2
        if not whole:
            for k in range(size):
                f = lo + k
                row = f % m if shared else f
                for c in range(5):
                    x[6 + c, k] = pf[row, c]
        for _ in range(substeps):
            for k in range(size):  # the vectorised loop
                q1, q2, qd1, qd2 = integrator.rk4_two_link_step(
                    x[0, k], x[1, k], x[2, k], x[3, k], x[4, k], x[5, k],
                    c1, c2, viscous, x[6, k], x[7, k], x[8, k], x[9, k], x[10, k], h,
                )  # fmt: skip
                x[0, k] = q1
                x[1, k] = q2
                x[2, k] = qd1
                x[3, k] = qd2
        for k in range(size):  # scatter back
            f = lo + k
            q_of[f, 0] = x[0, k]
            q_of[f, 1] = x[1, k]
            qd_of[f, 0] = x[2, k]
            qd_of[f, 1] = x[3, k]
    # the check on its own (fused into the scatter it measured no faster and took 0.5 s
    # longer to compile)
    for b in range(B):
        bad = False
        for i in range(m):
            ok = within(q_out[b, i, 0], position_bound) and within(q_out[b, i, 1], position_bound)
            ok = ok and within(qd_out[b, i, 0], speed_bound) and within(qd_out[b, i, 1], speed_bound)
            bad = bad or not ok
        out[b] = bad


def finite_within(x, bound):  # type: ignore[no-untyped-def]
    """np.clip(np.nan_to_num(x, nan=0.0), -bound, bound) of one value: NaN to 0, ±inf to
    ±the largest float, then clipped."""
    x = 0.0 if x != x else x
    x = 1.7976931348623157e308 if x == np.inf else (-1.7976931348623157e308 if x == -np.inf else x)
    return clip_value(x, bound)


def sanitise_diverged(q, qd, diverged, position_bound, speed_bound):  # type: ignore[no-untyped-def]
    """In every env flagged in ``diverged`` (B,), q (B, m, n) rad and q̇ rad/s made finite
    and inside ±position_bound and ±speed_bound, as :meth:`sync_env.core.SyncCore._sanitise`
    does in numpy (the same values)."""
    for b in range(q.shape[0]):
        if diverged[b]:
            for i in range(q.shape[1]):
                for c in range(q.shape[2]):
                    q[b, i, c] = finite_within(q[b, i, c], position_bound)
                    qd[b, i, c] = finite_within(qd[b, i, c], speed_bound)


def no_features(obs):  # type: ignore[no-untyped-def]
    """The feature stage of a layout without learning features."""


def step_chain_loop(acknowledge, advance, sanitise, rewards, observe, features):  # type: ignore[no-untyped-def]
    """One step's stage kernels in turn, as one compiled function, after
    ``acknowledge(ack)`` (:func:`sync_env.spin_waits.acknowledge`): ``advance``
    (:func:`advance_two_link`, 16 arguments), :func:`sanitise_diverged` on its new
    state, ``rewards`` (:func:`reward_loop`'s, 15 arguments, its out (3, B, m) whole),
    ``observe`` (:func:`observation_loop`'s, 11 arguments) and ``features`` on the
    observations. ``envs`` (b,) are the indices of the envs in the call (an env slice
    of the batch when threaded): the reward terms of envs lo..lo+b go to out[:, lo:lo+b]."""

    def chain(  # type: ignore[no-untyped-def]
        envs, ack, q0, qd0, tau, external, limit, params, h, substeps, speed_bound, position_bound, q, qd,
        applied, clipped, diverged, friction, rq, rq_applied, rq0, rtau, rparams, rindex, rweight, w_track,
        w_sync, w_effort, floor, log_norm, effort_norm, effort_ratio, terms, index, mask, leader_q, leader_qd,
        leader_qdd, leader_mask, gain, weight, obs,
    ):  # fmt: skip
        acknowledge(ack)
        advance(
            q0, qd0, tau, external, limit, params, h, substeps, speed_bound, position_bound, q, qd, applied,
            clipped, diverged, friction,
        )  # fmt: skip
        sanitise(q, qd, diverged, position_bound, speed_bound)
        b = envs.shape[0]
        lo = envs[0]
        whole = b == terms.shape[1]
        out = terms if whole else np.empty((3, b, terms.shape[2]))
        rewards(
            rq, rq_applied, rq0, rtau, rparams, rindex, rweight, w_track, w_sync, w_effort, floor, log_norm,
            effort_norm, effort_ratio, out,
        )  # fmt: skip
        if not whole:  # loops: a slice assignment took 5 s to compile
            for r in range(3):
                for e in range(b):
                    for i in range(terms.shape[2]):
                        terms[r, lo + e, i] = out[r, e, i]
        observe(q, qd, index, mask, leader_q, leader_qd, leader_qdd, leader_mask, gain, weight, obs)
        features(obs)

    return chain


OBSERVATION_FIELDS: tuple[str, ...] = ObservationLayout(n_dof=1, max_degree=1).names
"""The fields the observation kernel writes, in the order of its ``starts``: the
layout's fields without the packet-loss flags (the kernel runs only without a channel)."""

# The observation loop runs over joints (n) and neighbour slots (K), a few
# each. Made compile-time constants (closure variables), the loops unroll and every
# field offset folds into the address: 2.3x faster at 4096 envs than the same loops
# on run-time sizes. Each (n, K) is compiled once and cached on disk.


def observation_loop(n: int, K: int, starts: tuple[int, ...]):  # type: ignore[no-untyped-def]
    """The observation kernel for n joints, K neighbour slots and the layout whose
    OBSERVATION_FIELDS start at ``starts``:

    ``observations(q, qd, nbr_index, nbr_mask, q0, qd0, qdd0, leader_mask, leader_gain,
    nbr_weight, out)`` writes every agent's observation, gathered straight from the
    true state: q, q̇ (B, m, n); nbr_index (m, K); q0, q̇0, q̈0 (B, n); the graph's
    arrays have a leading axis of 1 (fixed graph) or B (switching topology): nbr_mask,
    nbr_weight (·, m, K), leader_mask (·, m, 3), leader_gain (·, m); out (B, m, dim).
    Same values as gathering ``q[:, nbr_index] * nbr_mask`` and calling
    :func:`~sync_env.observation.build_observations`.
    """
    s_q, s_qd, s_l0, s_l1, s_l2, s_lm, s_lg, s_nq, s_nqd, s_nw, s_nm = starts

    def observations(q, qd, nbr_index, nbr_mask, q0, qd0, qdd0, leader_mask, leader_gain, nbr_weight, out):  # type: ignore[no-untyped-def]
        shared = nbr_mask.shape[0] == 1
        # plain indexing, no row views: a view costs two atomic reference-count updates
        for b in range(q.shape[0]):
            g = 0 if shared else b
            for i in range(q.shape[1]):
                for c in range(n):
                    out[b, i, s_q + c] = q[b, i, c]
                    out[b, i, s_qd + c] = qd[b, i, c]
                    out[b, i, s_l0 + c] = q0[b, c] * leader_mask[g, i, 0]
                    out[b, i, s_l1 + c] = qd0[b, c] * leader_mask[g, i, 1]
                    out[b, i, s_l2 + c] = qdd0[b, c] * leader_mask[g, i, 2]
                for c in range(3):
                    out[b, i, s_lm + c] = leader_mask[g, i, c]
                out[b, i, s_lg] = leader_gain[g, i]
                for k in range(K):
                    j, w = nbr_index[i, k], nbr_mask[g, i, k]
                    for c in range(n):
                        out[b, i, s_nq + k * n + c] = q[b, j, c] * w
                        out[b, i, s_nqd + k * n + c] = qd[b, j, c] * w
                    out[b, i, s_nw + k] = nbr_weight[g, i, k]
                    out[b, i, s_nm + k] = w

    return observations


def arm_reward_terms(  # type: ignore[no-untyped-def]
    q1, q2, q01, q02, weighted, degree, qa1, qa2, tau1, tau2, m1, m2, l1, l2, g0, w_effort, effort_norm, r1,
    r2,
):  # fmt: skip
    """(‖q_i − q0‖ rad, the rms distance to the neighbours rad, the effort term) of one
    two-link arm: q (rad) after the step, the leader's q0, the sync sums
    Σ_j a_ij ‖q_i − q_j‖² (rad²) and Σ_j a_ij, the state q_applied where τ (N·m) was
    applied, the arm's parameters; w_effort, effort_norm and the joints' effort ratios
    r1, r2 as :func:`reward_loop`'s.
    The per-arm arithmetic of :func:`reward_loop` and
    :func:`sync_env.neighbour_sums.arc_rewards`, in the order of
    :func:`sync_env.reward.reward_terms`; :func:`log_reward_terms` finishes the terms."""
    d0 = q1 - q01
    d1 = q2 - q02
    track = d0 * d0 + d1 * d1
    rms = np.sqrt(weighted / degree)  # then selected: a conditional sqrt does not vectorise
    rms = rms if degree > 0 else 0.0
    g1, g2 = robot.two_link_gravity(qa1, qa2, m1, m2, l1, l2, g0)
    g1 = g1 if g1 - g1 == 0.0 else 0.0  # a poked, non-finite start state (x − x is 0 iff x is finite)
    g2 = g2 if g2 - g2 == 0.0 else 0.0
    x0 = (tau1 - g1) * r1  # r = 1 (one effort scale): x·1 is x, the bits of the plain sum
    x1 = (tau2 - g2) * r2
    excess = (x0 * x0 + x1 * x1) / effort_norm
    return np.sqrt(track), rms, -w_effort * np.minimum(excess, 1.0)


def log_reward_terms(out, w_track, w_sync, floor, log_norm):  # type: ignore[no-untyped-def]
    """Replace out[0] (‖q_i − q0‖) and out[1] (the rms distance) of ``out`` (3, B, m,
    C-contiguous) by the tracking and sync terms, in one flat loop over the B·m agents
    that LLVM vectorises (log_cost's log1p is branch-free)."""
    flat = out.reshape(3, out.shape[1] * out.shape[2])
    for f in range(flat.shape[1]):
        flat[0, f] = -w_track * reward.log_cost(flat[0, f], floor, log_norm)
        flat[1, f] = -w_sync * reward.log_cost(flat[1, f], floor, log_norm)


def reward_loop(K: int):  # type: ignore[no-untyped-def]
    """The log-shaped reward kernel of the two-link arm, for K neighbour slots:

    ``rewards(q, q_applied, q0, tau, params, nbr_index, nbr_weight, w_track, w_sync,
    w_effort, floor, log_norm, effort_norm, effort_ratio, out)`` writes out[0..3] = tracking, sync,
    effort terms and their sum, each (B, m). q (after the step) and q_applied (where τ
    was applied), τ: (B, m, 2); q0 (B, n); params (1 or B, m, 5); nbr_index (m, K);
    nbr_weight (1 or B, m, K); w_*: the weights over their sum; effort_norm = n τ_ref²
    and effort_ratio (2,) = τ_ref / τ_s per joint (:func:`sync_env.reward.effort_normaliser`);
    out C-contiguous.
    The formulas and order of :func:`sync_env.reward.reward_terms` (log shape).
    """

    def rewards(  # type: ignore[no-untyped-def]
        q, q_applied, q0, tau, params, nbr_index, nbr_weight, w_track, w_sync, w_effort, floor, log_norm,
        effort_norm, effort_ratio, out,
    ):  # fmt: skip
        B, m = q.shape[0], q.shape[1]
        N = B * m
        shared_w = nbr_weight.shape[0] == 1
        shared_p = params.shape[0] == 1
        r1 = effort_ratio[0]
        r2 = effort_ratio[1]
        flat = out.reshape(3, N)
        x = np.empty((15, ARM_BLOCK))
        for lo in range(0, N, ARM_BLOCK):
            size = ARM_BLOCK if N - lo > ARM_BLOCK else N - lo  # not min(): a function of its own
            b = lo // m
            i = lo - b * m
            for k in range(size):  # gather: the agent's inputs and its neighbour sums
                g = 0 if shared_w else b
                pb = 0 if shared_p else b
                weighted = 0.0
                degree = 0.0
                for s in range(K):
                    j = nbr_index[i, s]
                    e0 = q[b, i, 0] - q[b, j, 0]
                    e1 = q[b, i, 1] - q[b, j, 1]
                    w = nbr_weight[g, i, s]
                    weighted += w * (e0 * e0 + e1 * e1)
                    degree += w
                x[0, k] = q[b, i, 0]
                x[1, k] = q[b, i, 1]
                x[2, k] = q0[b, 0]
                x[3, k] = q0[b, 1]
                x[4, k] = weighted
                x[5, k] = degree
                x[6, k] = q_applied[b, i, 0]
                x[7, k] = q_applied[b, i, 1]
                x[8, k] = tau[b, i, 0]
                x[9, k] = tau[b, i, 1]
                for c in range(5):
                    x[10 + c, k] = params[pb, i, c]
                i += 1
                if i == m:
                    i = 0
                    b += 1
            for k in range(size):  # the vectorised loop (it reads and writes the scratch only)
                t0, t1, t2 = arm_reward_terms(
                    x[0, k], x[1, k], x[2, k], x[3, k], x[4, k], x[5, k], x[6, k], x[7, k], x[8, k], x[9, k],
                    x[10, k], x[11, k], x[12, k], x[13, k], x[14, k], w_effort, effort_norm, r1, r2,
                )  # fmt: skip
                x[0, k] = t0
                x[1, k] = t1
                x[2, k] = t2
            for k in range(size):
                flat[0, lo + k] = x[0, k]
                flat[1, lo + k] = x[1, k]
                flat[2, lo + k] = x[2, k]
        log_reward_terms(out, w_track, w_sync, floor, log_norm)

    return rewards


def any_model_reward_loop(n: int, K: int):  # type: ignore[no-untyped-def]
    """The log-shaped reward kernel for any model of n joints and K neighbour slots,
    given the plant's static load (its gravity, computed by the model):

    ``rewards(q, q0, tau, static_load, nbr_index, nbr_weight, w_track, w_sync, w_effort,
    floor, log_norm, effort_norm, effort_ratio, out)`` writes out[0..2] = tracking,
    sync and effort terms, each (B, m): q (after the step), τ (N·m) and static_load
    g_i(q_applied) (N·m; a non-finite entry, from a poked start state, counts as 0):
    (B, m, n); q0 (B, n); nbr_index (m, K); nbr_weight (1 or B, m, K); the constants as
    :func:`reward_loop`'s, effort_ratio (n,); out (3, B, m) C-contiguous. The formulas
    and order of :func:`sync_env.reward.reward_terms` (log shape): the same bits.
    """

    def rewards(  # type: ignore[no-untyped-def]
        q, q0, tau, static_load, nbr_index, nbr_weight, w_track, w_sync, w_effort, floor, log_norm,
        effort_norm, effort_ratio, out,
    ):  # fmt: skip
        shared_w = nbr_weight.shape[0] == 1
        for b in range(q.shape[0]):
            g = 0 if shared_w else b
            for i in range(q.shape[1]):
                track = 0.0
                excess = 0.0
                for c in range(n):  # Σ_c from 0.0: the same bits as x0² + x1² + ...
                    d = q[b, i, c] - q0[b, c]
                    track += d * d
                    load = static_load[b, i, c]
                    x = (tau[b, i, c] - (load if np.isfinite(load) else 0.0)) * effort_ratio[c]
                    excess += x * x
                weighted = 0.0
                degree = 0.0
                for k in range(K):
                    j = nbr_index[i, k]
                    dist = 0.0
                    for c in range(n):
                        e = q[b, i, c] - q[b, j, c]
                        dist += e * e
                    w = nbr_weight[g, i, k]
                    weighted += w * dist
                    degree += w
                out[0, b, i] = np.sqrt(track)
                out[1, b, i] = np.sqrt(weighted / degree) if degree > 0 else 0.0
                out[2, b, i] = -w_effort * np.minimum(excess / effort_norm, 1.0)
        log_reward_terms(out, w_track, w_sync, floor, log_norm)

    return rewards


FEATURE_INPUTS = (
    "own_q", "own_qd", "leader_q", "leader_qd", "leader_qdd", "leader_mask", "leader_gain",
    "nbr_q", "nbr_qd", "nbr_weight", "nbr_mask",
)  # fmt: skip
"""The fields the feature kernel reads, in the order of its ``starts`` (then FEATURE_FIELDS)."""


# the log-scaled features' floors and norms, and the linear scales (compile-time constants)
_ANGLE_FLOOR, _SPEED_FLOOR = observation.ANGLE_LOG[0], observation.SPEED_LOG[0]
_ANGLE_NORM, _SPEED_NORM = (
    observation.log_norm(observation.ANGLE_LOG),
    observation.log_norm(observation.SPEED_LOG),
)


def feature_values(q, qd, qd0, xi, xi_rate, e, qdd0):  # type: ignore[no-untyped-def]
    """Joint c's eleven learning features, in the order of observation.FEATURE_FIELDS,
    from its own q (rad), q̇ (rad/s), the leader's q̇0 (rad/s), the consensus error ξ
    (rad), its rate ξ̇ (rad/s), the leader error e (rad) and the leader's q̈0 (rad/s²),
    with the formulas and order of :func:`sync_env.observation.write_features`."""
    speed = observation.SPEED_SCALE
    sin_q, cos_q = robot.sincos(q)
    return (
        sin_q,
        cos_q,
        qd / speed,
        xi / observation.ANGLE_SCALE,
        observation.symlog(xi, _ANGLE_FLOOR, _ANGLE_NORM),
        xi_rate / speed,
        observation.symlog(xi_rate, _SPEED_FLOOR, _SPEED_NORM),
        e / observation.ANGLE_SCALE,
        observation.symlog(e, _ANGLE_FLOOR, _ANGLE_NORM),
        qd0 / speed,
        qdd0 / observation.ACCEL_SCALE,
    )


def feature_entries(out, b, i, c, fields, q, qd, qd0, xi, xi_rate, e):  # type: ignore[no-untyped-def]
    """Write joint c's learning features (:func:`feature_values`) into row (b, i) of
    ``out``. ``fields``: the starts of observation.FEATURE_FIELDS, then that of the
    leader's q̈0 (read from ``out``). The aggregated feature kernel's writer
    (:mod:`sync_env.neighbour_sums`; the padded one writes through a scratch)."""
    f_sin, f_cos, f_qd, f_xi, f_xil, f_xir, f_xirl, f_e, f_el, f_l1, f_l2, s_l2 = fields
    v = feature_values(q, qd, qd0, xi, xi_rate, e, np.float64(out[b, i, s_l2 + c]))
    out[b, i, f_sin + c] = v[0]
    out[b, i, f_cos + c] = v[1]
    out[b, i, f_qd + c] = v[2]
    out[b, i, f_xi + c] = v[3]
    out[b, i, f_xil + c] = v[4]
    out[b, i, f_xir + c] = v[5]
    out[b, i, f_xirl + c] = v[6]
    out[b, i, f_e + c] = v[7]
    out[b, i, f_el + c] = v[8]
    out[b, i, f_l1 + c] = v[9]
    out[b, i, f_l2 + c] = v[10]


def feature_loop(n: int, K: int, starts: tuple[int, ...]):  # type: ignore[no-untyped-def]
    """The learning-feature kernel for n joints and K slots: ``features(out)`` fills the
    feature fields of every row of ``out`` (B, m, dim) from its other fields, with the
    formulas and order of :func:`sync_env.observation.write_features`. ``starts``: the
    starts of FEATURE_INPUTS, then of observation.FEATURE_FIELDS."""
    s_q, s_qd, s_l0, s_l1, s_l2, s_lm, s_lg, s_nq, s_nqd, s_nw, s_nm = starts[:11]
    f_sin, f_cos, f_qd, f_xi, f_xil, f_xir, f_xirl, f_e, f_el, f_l1, f_l2 = starts[11:]

    def features(out):  # type: ignore[no-untyped-def]
        # as the advance kernel: a gather pass fills a scratch, one column per (agent,
        # joint), a loop that reads and writes the scratch only (LLVM vectorises it) does
        # the arithmetic, a scatter pass writes the fields
        B, m = out.shape[0], out.shape[1]
        N = B * m
        o = out.reshape(N, out.shape[2])
        per = ARM_BLOCK // n  # agents per block
        x = np.empty((18, per * n))
        for lo in range(0, N, per):
            size = per if N - lo > per else N - lo  # not min(): a function of its own
            for a in range(size):  # gather (plain indexing, no row views: see observation_loop)
                f = lo + a
                gain = np.float64(o[f, s_lg])
                gain_q = gain * np.float64(o[f, s_lm])
                gain_qd = gain * np.float64(o[f, s_lm + 1])
                has_q0 = np.float64(o[f, s_lm])
                for c in range(n):
                    q = np.float64(o[f, s_q + c])
                    qd = np.float64(o[f, s_qd + c])
                    q0 = np.float64(o[f, s_l0 + c])
                    qd0 = np.float64(o[f, s_l1 + c])
                    xi = 0.0
                    xi_rate = 0.0
                    for k in range(K):
                        w = np.float64(o[f, s_nw + k]) * np.float64(o[f, s_nm + k])
                        xi += w * (q - np.float64(o[f, s_nq + k * n + c]))
                        xi_rate += w * (qd - np.float64(o[f, s_nqd + k * n + c]))
                    col = a * n + c
                    x[0, col] = q
                    x[1, col] = qd
                    x[2, col] = qd0
                    x[3, col] = xi + gain_q * (q - q0)
                    x[4, col] = xi_rate + gain_qd * (qd - qd0)
                    x[5, col] = has_q0 * (q - q0)
                    x[6, col] = np.float64(o[f, s_l2 + c])
            for col in range(size * n):  # the vectorised loop
                v = feature_values(
                    x[0, col], x[1, col], x[2, col], x[3, col], x[4, col], x[5, col], x[6, col]
                )
                x[7, col] = v[0]
                x[8, col] = v[1]
                x[9, col] = v[2]
                x[10, col] = v[3]
                x[11, col] = v[4]
                x[12, col] = v[5]
                x[13, col] = v[6]
                x[14, col] = v[7]
                x[15, col] = v[8]
                x[16, col] = v[9]
                x[17, col] = v[10]
            for a in range(size):  # scatter, cast to the observation dtype
                f = lo + a
                for c in range(n):
                    col = a * n + c
                    o[f, f_sin + c] = x[7, col]
                    o[f, f_cos + c] = x[8, col]
                    o[f, f_qd + c] = x[9, col]
                    o[f, f_xi + c] = x[10, col]
                    o[f, f_xil + c] = x[11, col]
                    o[f, f_xir + c] = x[12, col]
                    o[f, f_xirl + c] = x[13, col]
                    o[f, f_e + c] = x[14, col]
                    o[f, f_el + c] = x[15, col]
                    o[f, f_l1 + c] = x[16, col]
                    o[f, f_l2 + c] = x[17, col]

    return features


# ----------------------------------------------------------------------------- compile


# ----------------------------------------------------------------------------- threads
# A threaded call runs the serial kernel on slices of the batch (split along the env
# axis), one slice per thread: numba's thread count of Python threads (sync_env.thread_pool),
# the kernels release the GIL (nogil). A waiting thread spins for at most
# thread_pool.SPIN_SECONDS, yielding its core to any thread that wants it, then sleeps
# (numba's OpenMP layer spins for longer, and on a busy machine a spinning thread took
# the core its partner needed: 13-20x slower than one thread at load 3-8.7). Nothing
# extra is compiled but the two-link step chain, and each arm's arithmetic is that of
# the serial call.

# Per positional argument of a kernel: the env axis of a per-env array, sliced where
# that axis is the batch's (a shared one, of length 1 there, passes whole), or None
# (passed whole). advance_two_link: q qd tau external | limit | params | h substeps
# bounds | outputs; the reward kernel's out is (3, B, m)
_ADVANCE_SPLIT = (0,) * 4 + (None, 0) + (None,) * 4 + (0,) * 5
_OBSERVATION_SPLIT = (0, 0, None, 0, 0, 0, 0, 0, 0, 0, 0)
_FEATURE_SPLIT = (0,)
_REWARD_SPLIT = (0, 0, 0, 0, 0, None, 0) + (None,) * 7 + (1,)
# the step chain: envs, ack, the advance kernel's 16, the reward kernel's 15 but its out (whole:
# the chain writes its rows), the observation kernel's 11 but q, q̇ (the advance's)
_CHAIN_SPLIT = (0, None, *_ADVANCE_SPLIT, None, *_REWARD_SPLIT[:-1], None, *_OBSERVATION_SPLIT[2:])


@functools.cache  # asked at every threaded call
def _spinner() -> thread_pool.Spinner | None:
    """The pool's compiled waits where numba is in use."""
    return thread_pool.load_spinner() if jit_unavailable_reason() is None else None


_POOL = thread_pool.Pool(_spinner)
"""The process's pool of threads (they start on first use)."""


class ThreadChoice:
    """A kernel on one thread or on numba's thread count (:data:`_POOL`), chosen per call:
    the one that has lately been faster on the call's workload (the shape of its first
    argument), so that threads are used where they pay and cost at most a few percent
    where they do not (another process holding a core, a learner beside the env).

    While numba has one thread (``numba.set_num_threads(1)``, ``NUMBA_NUM_THREADS=1``)
    the serial call runs alone. Otherwise, once the serial call has spent
    :data:`THREADS_AFTER` s on a workload, both are timed, three calls each; then the
    faster runs and the other is timed once every ``interval`` calls, ``interval``
    chosen so that those calls cost at most :data:`EXPLORE_COST` of the time:
    (ratio − 1) / EXPLORE_COST calls, within [16, 4096]. Both give the same bits, so
    the choice never changes a result.
    """

    def __init__(self, serial: Any, split: tuple[int | None, ...], ack: int | None = None) -> None:
        self.serial = serial
        self.split = split
        self.ack = ack  # the position of the kernel's acknowledgement argument (thread_pool.Pool.run)
        self._stats: dict[Any, _Workload] = {}

    def threaded(self, *args: Any) -> None:
        """The call on numba's thread count, whatever the timings say."""
        _POOL.run(self.serial, args, self.split, Kernels.threads(), self.ack)

    def __call__(self, *args: Any) -> Any:
        if Kernels.threads() == 1:
            return self.serial(*args)
        key = getattr(args[0], "shape", None)
        work = self._stats.get(key)
        if work is None:
            work = self._stats[key] = _Workload()
        threaded, kind = work.pick()
        start = time.perf_counter()
        result = self.threaded(*args) if threaded else self.serial(*args)
        work.record(threaded, kind, time.perf_counter() - start)
        return result


THREADS_AFTER = 0.05
"""Seconds of serial calls on one workload (its first call, the compile, among them)
after which :class:`ThreadChoice` times the threaded call."""

EXPLORE_COST = 0.02
"""The share of its time :class:`ThreadChoice` may spend re-timing the slower call."""


class _Workload:
    """:class:`ThreadChoice`'s timings of one workload."""

    __slots__ = ("countdown", "probes", "seconds", "serial_seconds")

    def __init__(self) -> None:
        self.serial_seconds = 0.0  # serial time spent before the comparison
        self.seconds: dict[bool, float] = {}  # threaded? -> s per call, once compared
        self.probes: list[tuple[bool, str]] = []  # the comparison's calls still to make
        self.countdown = 0

    def pick(self) -> tuple[bool, str]:
        """(threaded?, what the call's time is for: "serial", "warm-up", "probe", "run")."""
        if self.probes:
            return self.probes.pop()
        if len(self.seconds) < 2:
            if self.serial_seconds < THREADS_AFTER:
                return False, "serial"
            # popped from the end: a threaded call to start the threads, not timed, then
            # three calls of each
            self.probes = [(False, "probe"), (True, "probe")] * 3 + [(True, "warm-up")]
            return self.probes.pop()
        best = self.seconds[True] < self.seconds[False]
        self.countdown -= 1
        if self.countdown > 0:
            return best, "run"
        ratio = self.seconds[not best] / self.seconds[best]
        self.countdown = int(min(4096, max(16, (ratio - 1.0) / EXPLORE_COST)))
        return not best, "run"  # time the slower call once

    def record(self, threaded: bool, kind: str, seconds: float) -> None:
        if kind == "serial":
            self.serial_seconds += seconds
        elif kind == "probe":  # the best of three
            self.seconds[threaded] = min(self.seconds.get(threaded, seconds), seconds)
        elif kind == "run":  # the call in use follows slowly, the one re-timed at once
            in_use = threaded == (self.seconds[True] < self.seconds[False])
            self.seconds[threaded] += (0.1 if in_use else 0.5) * (seconds - self.seconds[threaded])


def _through_contiguous_out(kernel: Any) -> Callable[..., None]:
    """``kernel(*args, out)`` for an ``out`` that may be a non-contiguous slice: the kernel
    writes a contiguous scratch of its shape, copied into ``out`` (the same values)."""

    def run(*args: Any) -> None:
        out = args[-1]
        if out.flags.c_contiguous:
            kernel(*args)
            return
        scratch = np.empty(out.shape, dtype=out.dtype)
        kernel(*args[:-1], scratch)
        out[...] = scratch

    run.serial = kernel  # type: ignore[attr-defined]  # the plain call (see sync_env.core)
    return run


class Kernels:
    """The compiled kernels (numba dispatchers with the signatures above); the
    observation kernels are built per (n, K) on first request. The ``threaded`` kernels
    are :class:`ThreadChoice` objects over the serial ones."""

    def __init__(self, compile_fn: Callable[..., Any], status: dict[str, str]) -> None:
        self._compile = compile_fn
        self._status = status
        self.advance_two_link = compile_fn(advance_two_link, vector_bits=512)
        self.advance_two_link_threaded = ThreadChoice(self.advance_two_link, _ADVANCE_SPLIT)
        self._specialised: dict[tuple[Any, ...], Any] = {}

    @staticmethod
    def threads() -> int:
        """numba's current thread count (``numba.set_num_threads``, ``NUMBA_NUM_THREADS``)."""
        import numba

        return int(numba.get_num_threads())

    @property
    def cache(self) -> str:
        """ "disk", or why compiled code is not cached on disk."""
        return self._status["cache"]

    # ``threaded``: a ThreadChoice over the serial kernel (every env's arithmetic is the
    # same in a slice, so are the bits)

    def rewards(self, K: int, threaded: bool = False) -> Any:
        """The two-link arm's log-shaped reward kernel for K slots (see :func:`reward_loop`);
        threaded, an env slice of its (3, B, m) output, not contiguous, is written through
        a contiguous scratch (:func:`_through_contiguous_out`)."""
        # LLVM's default vector width: 512 bits measured no faster here (1.45x vs 1.42x over the
        # one-loop kernel, 4096 envs, CPU time)
        serial = self._specialise(("rewards", K), reward_loop, None)
        if not threaded:
            return serial
        key = ("rewards", K, "threaded")
        if key not in self._specialised:
            self._specialised[key] = ThreadChoice(_through_contiguous_out(serial), _REWARD_SPLIT)
        return self._specialised[key]

    def any_model_rewards(self, n: int, K: int) -> Any:
        """The log-shaped reward kernel of any model, given its static load (see
        :func:`any_model_reward_loop`): the compiled reward path of the models that
        have no two-link kernel (planar10, ur5)."""
        return self._specialise(("any_model_rewards", n, K), any_model_reward_loop, None)

    def features(self, n: int, K: int, starts: tuple[int, ...], threaded: bool = False) -> Any:
        """The learning-feature kernel for this layout (see :func:`feature_loop`)."""
        key = ("features", n, K, tuple(int(s) for s in starts))
        return self._specialise(key, feature_loop, _FEATURE_SPLIT if threaded else None)

    def observations(self, n: int, K: int, starts: tuple[int, ...], threaded: bool = False) -> Any:
        """The observation kernel for this layout (see :func:`observation_loop`)."""
        key = ("observations", n, K, tuple(int(s) for s in starts))
        return self._specialise(key, observation_loop, _OBSERVATION_SPLIT if threaded else None)

    def observations_and_features(
        self, n: int, K: int, starts: tuple[int, ...], feature_starts: tuple[int, ...], threaded: bool = False
    ) -> Any:
        """The observation kernel, then the feature kernel on its output, as one call of
        the observation kernel's arguments: threaded, each slice of envs runs both on one
        thread (one hand-off to the pool per step instead of two)."""
        key = ("observations+features", n, K, tuple(int(s) for s in starts), tuple(feature_starts), threaded)
        if key not in self._specialised:
            observe, features = self.observations(n, K, starts), self.features(n, K, feature_starts)

            def both(*args: Any) -> None:
                observe(*args)
                features(args[-1])

            self._specialised[key] = ThreadChoice(both, _OBSERVATION_SPLIT) if threaded else both
        return self._specialised[key]

    def step_chain(self, rewards: Any, observe: Any, features: Any, threaded: bool) -> Any:
        """The two-link step's kernels as one compiled call (see :func:`step_chain_loop`)
        of the serial ``rewards``, ``observe`` and ``features`` (or None) kernels.
        Threaded, a :class:`ThreadChoice` over it: each env slice runs all four stages
        on one thread without the GIL, one hand-off to the pool per step instead of three."""
        key = ("step chain", rewards, observe, features, threaded)
        if key not in self._specialised:
            if "sanitise" not in self._specialised:
                self._specialised["sanitise"] = self._compile(sanitise_diverged)
                self._specialised["no features"] = self._compile(no_features)
            from sync_env.spin_waits import acknowledge  # the kernels exist: numba is in use

            chain = self._compile(
                step_chain_loop(
                    acknowledge, self.advance_two_link, self._specialised["sanitise"], rewards,
                    observe, self._specialised["no features"] if features is None else features,
                )
            )  # fmt: skip
            self._specialised[key] = ThreadChoice(chain, _CHAIN_SPLIT, ack=1) if threaded else chain
        return self._specialised[key]

    def _specialise(
        self, key: tuple[Any, ...], build: Callable[..., Any], split: tuple[int | None, ...] | None
    ) -> Any:
        if key not in self._specialised:
            self._specialised[key] = self._compile(build(*key[1:]))
        if split is None:
            return self._specialised[key]
        threaded = (*key, "threaded")
        if threaded not in self._specialised:
            self._specialised[threaded] = ThreadChoice(self._specialised[key], split)
        return self._specialised[threaded]


def sources_digest(modules: Sequence[ModuleType] = ()) -> str:
    """sha256 over the sources compiled into the kernels (the disk cache's key), then
    over those of ``modules`` (the files of other kernels built with :func:`compiler`)."""
    digest = hashlib.sha256()
    for module in (*_INLINED_MODULES, inspect.getmodule(sources_digest), *modules):
        with open(inspect.getfile(module), "rb") as f:  # type: ignore[arg-type]
            digest.update(f.read())
    return digest.hexdigest()


def _cache_class(numba: Any, stamp: str, suffix: str = "") -> Any:
    """numba's per-function disk cache, with the source stamp replaced by ``stamp``, a
    :func:`sources_digest` (numba's own stamp covers only this file, so an edit of
    robot.py would otherwise keep serving the old compiled dynamics), in files named
    with ``suffix`` after the function (numba's cache key leaves out the compile
    options: without it a 512-bit and a default build of one function would serve each
    other's code)."""
    from numba.core import caching

    base_impl = caching.CompileResultCacheImpl

    def filename_base(self: Any, fullname: str, abiflags: str) -> str:
        return base_impl.get_filename_base(self, fullname + suffix, abiflags)

    def stamped(base: type) -> type:
        return type(f"SyncEnv{base.__name__}", (base,), {"get_source_stamp": lambda self: stamp})

    locators = [
        stamped(c)
        for c in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator, caching.UserWideCacheLocator)
    ]
    impl = type(
        "SyncEnvCacheImpl", (base_impl,), {"_locator_classes": locators, "get_filename_base": filename_base}
    )
    # an unreadable entry (a run killed while writing it) is removed and recompiled
    return jit_cache.healing(type("SyncEnvFunctionCache", (caching.FunctionCache,), {"_impl_class": impl}))


@functools.cache
def _wide_pipeline(vector_bits: int) -> Any:
    """A numba compiler class that marks the kernel's LLVM function
    ``"prefer-vector-width"="<vector_bits>"``, for this kernel alone: LLVM's x86 backend
    prefers 256-bit vectors on CPUs with AVX-512 unless told otherwise (its cost model
    avoids the frequency drop of 512-bit code on older Xeons), and the advance kernel
    measured 1.35-1.5x faster with 512 (the same bits). None when numba's or llvmlite's
    internals have moved (the kernel is then built with the default width)."""
    try:
        from numba.core import compiler, lowering, typed_passes
        from numba.core.compiler_machinery import register_pass

        attribute = f'"prefer-vector-width"="{vector_bits}"'

        class WideLower(lowering.Lower):  # type: ignore[misc]
            def setup_function(self, fndesc: Any) -> None:
                super().setup_function(fndesc)
                # llvmlite's attribute set takes only LLVM's enum attributes by name; a
                # string attribute is written into the IR as it is
                set.add(self.function.attributes, attribute)

        @register_pass(mutates_CFG=True, analysis_only=False)
        class WideNativeLowering(typed_passes.NativeLowering):  # type: ignore[misc]
            _name = f"sync_env_native_lowering_{vector_bits}"

            @property
            def lowering_class(self) -> type:
                return WideLower

        class WideCompiler(compiler.CompilerBase):  # type: ignore[misc]
            def define_pipelines(self) -> list[Any]:
                pm = compiler.DefaultPassBuilder.define_nopython_pipeline(self.state)
                pm.passes = [
                    (WideNativeLowering if p is typed_passes.NativeLowering else p, d) for p, d in pm.passes
                ]
                pm.finalize()
                return [pm]

        return WideCompiler
    except (ImportError, AttributeError, TypeError):  # pragma: no cover - numba internals moved
        return None


@functools.cache
def load() -> Kernels | None:
    """Compile-on-first-call dispatchers for every kernel, or None without the JIT."""
    if jit_unavailable_reason() is not None:
        return None
    from numba.extending import register_jitable

    fastmath.register()
    # As overloads too, for loops compiled by other means than :func:`compiler` (those
    # inline the same functions at the untyped level, see _rebound).
    for fn in (*_INLINED_FUNCTIONS, arm_reward_terms, feature_values, feature_entries):
        register_jitable(error_model="numpy", inline="always")(fn)
    for fn in (*_CALLED_FUNCTIONS, clip_value, finite_within):
        register_jitable(error_model="numpy")(fn)
    for fn in (within, reward.log_cost, log_reward_terms):
        register_jitable(error_model="numpy", inline="always")(fn)
    compile_fn, status = compiler()
    return Kernels(compile_fn, status)


# ----------------------------------------------------------------------------- inlining
# numba inlines a function in one of two ways. An overload with inline="always" (what
# register_jitable gives) is typed on its own for each signature, then copied into the
# caller and typed again, at every call site and every level of nesting: the advance
# kernel (four dynamics calls per RK4 step, each with the inertia, Coriolis and gravity
# terms inside) took 9-20 s to compile that way. A jitted function with inline="always"
# is copied into its caller's untyped IR before any typing, so the caller is typed once,
# flat: 2-5 s for the same kernel, the same LLVM IR and the same bits. The kernels' Python
# functions stay plain Python (the numpy backend calls them on arrays), so the compiler
# gives each kernel a copy whose globals name jitted copies of the inlined functions.


def _inline_dispatcher(fn: Callable[..., Any], inline: frozenset[Callable[..., Any]]) -> Any:
    """``fn`` jitted with inline="always" (never compiled on its own: only copied into callers)."""
    key = (fn, inline)
    if key not in _INLINE_DISPATCHERS:
        import numba

        _INLINE_DISPATCHERS[key] = numba.njit(inline="always", error_model="numpy")(_rebound(fn, inline))
    return _INLINE_DISPATCHERS[key]


_INLINE_DISPATCHERS: dict[tuple[Any, frozenset[Any]], Any] = {}
_PROXY_MODULES: dict[tuple[str, frozenset[Any]], ModuleType] = {}


def _substitute(value: Any, inline: frozenset[Callable[..., Any]]) -> Any:
    """What a global or closure value becomes in a kernel's copy: an inlined function
    its dispatcher; a module holding inlined functions a copy of it with those replaced
    (the kernels call ``robot.two_link_accel`` and the like through their modules)."""
    if isinstance(value, FunctionType):
        return _inline_dispatcher(value, inline) if value in inline else value
    if isinstance(value, ModuleType):
        held = {k: v for k, v in vars(value).items() if isinstance(v, FunctionType) and v in inline}
        if not held:
            return value
        key = (value.__name__, inline)
        if key not in _PROXY_MODULES:
            proxy = ModuleType(value.__name__, value.__doc__)
            proxy.__dict__.update(vars(value))
            proxy.__dict__.update({k: _inline_dispatcher(v, inline) for k, v in held.items()})
            _PROXY_MODULES[key] = proxy
        return _PROXY_MODULES[key]
    return value


def _rebound(fn: Callable[..., Any], inline: frozenset[Callable[..., Any]]) -> Callable[..., Any]:
    """A copy of ``fn`` (same code, so the same disk-cache entry) whose globals and
    closure cells that name a function of ``inline``, or a module holding one, name its
    jitted, inline="always" copy instead (see the section comment); ``fn`` itself when
    none does."""
    if not isinstance(fn, FunctionType):
        return fn
    code = fn.__code__
    globals_ = fn.__globals__
    changed = {
        name: new
        for name in code.co_names
        if name in globals_ and (new := _substitute(globals_[name], inline)) is not globals_[name]
    }
    cells = fn.__closure__
    new_cells = None
    if cells is not None:
        values = [c.cell_contents for c in cells]
        subs = [_substitute(v, inline) for v in values]
        if any(a is not b for a, b in zip(subs, values, strict=True)):
            new_cells = tuple(CellType(v) for v in subs)
    if not changed and new_cells is None:
        return fn
    copy = FunctionType(
        code, {**globals_, **changed}, fn.__name__, fn.__defaults__, new_cells if new_cells else cells
    )
    copy.__qualname__, copy.__module__, copy.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    copy.__kwdefaults__ = fn.__kwdefaults__
    return copy


def compiler(
    modules: Sequence[ModuleType] = (), inline: Sequence[Callable[..., Any]] = ()
) -> tuple[Callable[..., Any], dict[str, str]]:
    """(compile, status): ``compile(fn, vector_bits=None)`` is
    ``numba.njit(nogil=True, error_model="numpy")(fn)`` (numpy's error model: a float
    division by zero gives inf or NaN, with no check in the loop that would stop LLVM
    vectorising it; nogil: the threaded calls run slices on several threads) with the
    disk cache keyed on :func:`sources_digest` of ``modules`` (every file, beyond this
    one's, whose functions the compiled code inlines), this module's inlined functions
    (the dynamics, the reward and feature terms) and those of ``inline`` copied into the
    kernel before typing (see :func:`_rebound`), and with ``vector_bits`` (512) the
    kernel's loops vectorised that wide where the CPU allows (:func:`_wide_pipeline`);
    ``status["cache"]`` is "disk" or why not. Needs numba: check
    :func:`jit_unavailable_reason` first."""
    import numba

    status = {"cache": "disk"}
    try:
        stamp = sources_digest(modules)
        cache_class = functools.cache(functools.partial(_cache_class, numba, stamp))
    except (ImportError, AttributeError, TypeError) as exc:  # numba internals moved
        cache_class, status["cache"] = None, f"no disk cache ({type(exc).__name__}: {exc})"
    inlined = frozenset(
        (
            *_INLINED_FUNCTIONS,
            *_INLINED_SMALL,
            arm_reward_terms,
            feature_values,
            feature_entries,
            log_reward_terms,
            *inline,
        )
    )
    _cache_status.update(status)
    _listen_for_compiles()

    def compile_fn(fn: Callable[..., Any], vector_bits: int | None = None) -> Any:
        pipeline = None if vector_bits is None else _wide_pipeline(vector_bits)
        options = {} if pipeline is None else {"pipeline_class": pipeline}
        dispatcher = numba.njit(cache=False, nogil=True, error_model="numpy", **options)(
            _rebound(fn, inlined)
        )
        if cache_class is not None:
            try:
                dispatcher._cache = cache_class("" if pipeline is None else f"-v{vector_bits}")(
                    dispatcher.py_func
                )
            except (OSError, RuntimeError) as exc:  # no writable cache directory
                status["cache"] = _cache_status["cache"] = f"no disk cache ({exc})"
        return dispatcher

    return compile_fn, status


__all__ = [
    "ARM_BLOCK",
    "DISABLE_ENV",
    "OBSERVATION_FIELDS",
    "PARALLEL_MIN_AGENTS",
    "PARALLEL_MIN_ARM_STEPS",
    "Kernels",
    "ThreadChoice",
    "compiler",
    "jit_unavailable_reason",
    "load",
    "sources_digest",
]
