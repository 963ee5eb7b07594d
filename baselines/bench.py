"""``sync-env bench``: how fast the simulator steps, and how close to its arithmetic.

Prints one table and saves it, with the machine it ran on, as JSON. Every figure is
the median over ``--repeats`` timed repeats taken in this one process after a
warm-up (the JIT's compile time is the exception: it is one cold start, measured in a
fresh subprocess with an empty cache). Sections:

- ``parallel``: the PettingZoo ParallelEnv on ``paper``, steps/s, with pre-sampled
  random torques, on the numba and on the numpy backend.
- ``vector``: the vector env on the ``paper`` network (1 RK4 substep per step) and on
  the ``rl`` preset (10 substeps) at num_envs = 1, 64, 1024, 4096: env-steps/s,
  agent-steps/s, and the **overhead ratio**: our step time divided by the time of a
  bare RK4 kernel on the same batch (the same backend's integration loop alone, in
  place, no observations, rewards or checks), both timed in alternation in each
  repeat so that machine noise hits them alike. A plain numpy RK4 (``rk4_zoh``) on
  the same batch is timed too, as the reference kernel the issue quotes.
- ``stages``: where a step's time goes (each stage of the core timed alone).
- ``controller``: the backstepping law's batched throughput (agent-actions/s), and
  its time next to the step's.
- ``scale``: m = 10 … 10 000 followers on a ring and on a seeded random graph
  (average degree 4), one env: agent-steps/s and the cost per agent-step; graph and
  env construction time; peak traced memory at the largest size.
- ``targets``: every row of issue 13's target table, met or MISSED (wall clock and CPU
  time judged apart), each throughput also as arm-steps/s and the fraction of the
  1-core and 2-core peak it reaches. The peak is derived, not measured: the clock in
  /proc/cpuinfo × the vector width of the CPU's flags × 2 for FMA × 2 FMA ports per
  core (assumed), over FLOPS_PER_ARM_STEP = 468 flops per RK4 step of one arm,
  counted from the code below (188 arithmetic, 16 sin/cos at 17.5 each). The thread
  rows alternate ``numba.set_num_threads(1)`` and ``(2)`` call by call in this process
  and print the load average: they are meaningful on an idle machine only. A quick run
  measures every row at small sizes and judges none.
- ``glue``: where one ParallelEnv step (B = 1, ``paper``) spends its time, per stage, µs:
  the action check, the core's stages, its bookkeeping, the front's dicts and infos,
  and the bare RK4 kernel on the same arms.

Torques are uniform in ±10 N·m: the ``paper`` action box is ±5000 N·m, and torques
drawn from all of it drive the arms past the divergence bound within three steps, so
the timing would be of resets. Done envs reset as they would in training.

    sync-env bench                 # full run (a few minutes on 2 cores)
    sync-env bench --quick         # seconds; small sizes only (used by the tests)
    sync-env bench --out my.json   # where to save (never overwrites)
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import platform
import resource
import subprocess
import sys
import time
import tracemalloc
import weakref
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from sync_env.baselines.arguments import CommandParser, positive_int
from sync_env.baselines.output import write_json

from sync_env import graph as graphs
from sync_env import kernels
from sync_env.core import SyncCore, warm_up_kernels
from sync_env.fronts.parallel_env import SyncParallelEnv
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.integrator import rk4_zoh
from sync_env.scenario import Scenario, make_scenario

TORQUE = 10.0  # [N·m] half-width of the random torques
TARGET_BATCH = 4096  # the vector-env and controller targets are for this many envs
TARGET_M = 10_000  # the scale targets are for this many followers
# judged in their own sections (the issue-13 table's targets are ISSUE13_TARGETS)
TARGETS = {
    "overhead_ratio": 1.5,  # ≤, vector env step / bare kernel, paper, 4096 envs
    "per_agent_growth": 1.5,  # ≤, cost per agent-step at the largest m over 1/10 of it
    "controller_over_step": 1.0,  # ≤, backstepping time / step time at the largest batch
}
# issue 13's table: (target, at least?) per row of section "targets"
ISSUE13_TARGETS: dict[str, tuple[float, bool]] = {
    "bare_kernel_arm_steps_per_s": (50e6, True),  # one thread, 12,288 arms (paper, 4096 envs)
    "vector_paper_env_steps_per_s": (6e6, True),  # 4096 envs
    "vector_rl_env_steps_per_s": (1.2e6, True),  # 4096 envs, 10 substeps
    "parallel_paper_steps_per_s": (60e3, True),
    "ring_agent_steps_per_s": (20e6, True),  # one env, m = 10 000
    "star_aggregated_step_ms": (0.5, False),  # m = 1000, one step
    "friction_on_over_off": (1.3, False),  # rl, time per step
    "rbf_over_step": (10.0, False),  # 1024 envs, time per call
    "threads_2_over_1": (1.6, True),  # rl, 4096 envs, speed-up
    # rl, at 1 and 64 envs: no slowdown; the issue's "≥ ~1.0", with 5% for timing noise
    "threads_2_over_1_small": (0.95, True),
}

# Arithmetic of one RK4 substep of one two-link arm, counted from
# sync_env.integrator.rk4_two_link and sync_env.robot.two_link_accel (parameter-only
# products such as m2·l1·l2 hoisted, as a compiler does): each of the 4 dynamics calls
# is 34 flops (M: 4, C q̇: 10, g: 4, τ − C q̇ − g: 4, det and 1/det: 4, M⁻¹r: 8) and 4
# sin/cos (sin q2, cos q2, cos q1, cos(q1 + q2)); the stages and the update add 52.
FLOPS_ARITHMETIC = 4 * 34 + 52  # 188: +, −, ×, and one ÷ per dynamics call
SINCOS_PER_ARM_STEP = 16
FLOPS_PER_SINCOS = 17.5  # a range-reduced polynomial; the issue's 280 flops for the 16
FLOPS_PER_ARM_STEP = FLOPS_ARITHMETIC + SINCOS_PER_ARM_STEP * FLOPS_PER_SINCOS  # 468


@dataclass(frozen=True)
class Plan:
    """What to measure and how hard."""

    repeats: int
    batches: tuple[int, ...]
    scale_sizes: tuple[int, ...]
    budget: float  # [s] target length of one timed repeat
    compile_time: bool
    # the sizes of the issue-13 target rows (section "targets"); a quick run measures the
    # rows at small sizes and judges none of them
    target_batch: int = TARGET_BATCH  # envs: vector env, bare kernel (3 arms each), threads
    target_m: int = TARGET_M  # followers on one ring
    star_m: int = 1000  # followers on the star (one hub)
    rbf_batch: int = 1024  # envs for the RBF law against the env step
    small_batch: int = 64  # envs where two threads must not slow the step down (and at 1 env)
    memory_m: int = 100_000  # followers on the ring whose memory per follower is measured

    @property
    def judged(self) -> bool:
        """The target rows are judged only at the issue's sizes."""
        return (self.target_batch, self.target_m, self.star_m, self.rbf_batch, self.memory_m) == (
            TARGET_BATCH, TARGET_M, 1000, 1024, 100_000,
        )  # fmt: skip


FULL = Plan(
    repeats=7, batches=(1, 64, 1024, 4096), scale_sizes=(10, 100, 1000, 10_000), budget=0.1, compile_time=True
)
# quick: short repeats, but enough of them that the least CPU time is found at load 3
QUICK = Plan(
    repeats=11, batches=(1, 64), scale_sizes=(10, 100), budget=0.003, compile_time=False,
    target_batch=64, target_m=100, star_m=50, rbf_batch=8, small_batch=8, memory_m=1000,
)  # fmt: skip


@dataclass
class Row:
    """One figure of the table: the median over the repeats of wall-clock timings, and
    the same figure from CPU time (this process's, so time the shared machine gave to
    other processes is not counted)."""

    section: str
    name: str
    value: float
    unit: str
    config: dict[str, Any] = field(default_factory=dict)
    spread: tuple[float, float] | None = None  # (min, max) over the repeats, wall clock
    cpu: float | None = None  # from the repeats' least CPU time (see _cpu_figure)
    target: str = ""
    met: bool | None = None  # judged on the wall-clock median
    met_cpu: bool | None = None  # judged on the CPU-time figure
    note: str = ""  # printed after the verdict: peak fractions, why a row is not judged


# ----------------------------------------------------------------------------- timing


@dataclass(frozen=True)
class Timing:
    """Seconds per call, one value per repeat: wall clock and this process's CPU time."""

    wall: np.ndarray
    cpu: np.ndarray


def _calls_for(fn: Callable[[], Any], budget: float) -> int:
    """How many calls of ``fn`` fill about ``budget`` seconds (after one warm-up call)."""
    fn()
    start = time.perf_counter()
    fn()
    once = max(time.perf_counter() - start, 1e-7)
    return max(3, int(budget / once))


def time_alternating(fns: dict[str, Callable[[], Any]], repeats: int, budget: float) -> dict[str, Timing]:
    """Seconds per call of each function in each of ``repeats`` repeats.

    In each repeat every function runs its block of calls in turn, so slow phases of a
    shared machine fall on all of them alike; a first, untimed round is the warm-up.
    """
    calls = {name: _calls_for(fn, budget) for name, fn in fns.items()}
    wall: dict[str, list[float]] = {name: [] for name in fns}
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    for rep in range(repeats + 1):
        for name, fn in fns.items():
            n = calls[name]
            w0, c0 = time.perf_counter(), time.process_time()
            for _ in range(n):
                fn()
            w1, c1 = time.perf_counter(), time.process_time()
            if rep:
                wall[name].append((w1 - w0) / n)
                cpu[name].append((c1 - c0) / n)
    return {name: Timing(np.array(wall[name]), np.array(cpu[name])) for name in fns}


def _median(x: np.ndarray) -> float:
    return float(np.median(x))


def _cpu_least(x: np.ndarray) -> float:
    """The CPU-time figure of one contender: its least CPU seconds per call over the
    repeats. Another process can only add to a call's CPU time (the caches and memory
    bandwidth it takes, interrupts), never remove from it, so the least is the figure a
    busy machine disturbs least: at load 3-4, two quick runs' medians of paired CPU
    ratios were up to 39% apart."""
    return float(np.min(x))


def _spread(x: np.ndarray) -> tuple[float, float]:
    return float(np.min(x)), float(np.max(x))


def _rate(section: str, name: str, t: Timing, per_call: float, unit: str, **config: Any) -> Row:
    """per_call / seconds: env-steps/s and the like."""
    rates = per_call / t.wall
    return Row(section, name, _median(rates), unit, config, _spread(rates), cpu=per_call / _cpu_least(t.cpu))


def _micros(section: str, name: str, t: Timing, **config: Any) -> Row:
    us = t.wall * 1e6
    return Row(section, name, _median(us), "µs", config, _spread(us), cpu=_cpu_least(t.cpu) * 1e6)


def _ratio(section: str, name: str, a: Timing, b: Timing, wall_only: bool = False, **config: Any) -> Row:
    """a / b: wall clock paired repeat by repeat (both timed in the same repeat), CPU
    time as the ratio of the two least CPU times (:func:`_cpu_least`); ``wall_only`` for a
    threaded speed-up, which has no CPU-time equivalent (CPU time counts every thread)."""
    r = a.wall / b.wall
    cpu = None if wall_only else _cpu_least(a.cpu) / _cpu_least(b.cpu)
    return Row(section, name, _median(r), "x", config, _spread(r), cpu=cpu)


def _target_text(target: float, at_least: bool) -> str:
    return f"{'≥' if at_least else '≤'} " + (f"{target:,.0f}" if abs(target) >= 1e4 else f"{target:g}")


def _check(row: Row, target: float, at_least: bool) -> Row:
    row.target = _target_text(target, at_least)

    def ok(v: float | None) -> bool | None:
        return None if v is None else (v >= target if at_least else v <= target)

    row.met, row.met_cpu = ok(row.value), ok(row.cpu)
    return row


@contextmanager
def _backend_env(backend: str) -> Iterator[None]:
    """Build envs on ``backend`` through the documented switch (SYNC_ENV_DISABLE_JIT)."""
    old = os.environ.get(kernels.DISABLE_ENV)
    if backend == "numpy":
        os.environ[kernels.DISABLE_ENV] = "1"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(kernels.DISABLE_ENV, None)
        else:
            os.environ[kernels.DISABLE_ENV] = old


def _torques(shape: tuple[int, ...], seed: int, size: int = 16) -> list[np.ndarray]:
    """``size`` pre-sampled torque batches, N·m; cycled through, so each step reads its
    actions from memory as it would from a policy."""
    rng = np.random.default_rng(seed)
    return [rng.uniform(-TORQUE, TORQUE, shape) for _ in range(size)]


def _torque_pool(shape: tuple[int, ...], seed: int, size: int = 16) -> Iterator[np.ndarray]:
    return itertools.cycle(_torques(shape, seed, size))


def _backends() -> tuple[str, ...]:
    return ("numba", "numpy") if kernels.jit_unavailable_reason() is None else ("numpy",)


# ----------------------------------------------------------------------------- sections


def _parallel_stepper(env: SyncParallelEnv, seed: int = 0) -> Callable[[], None]:
    """One ParallelEnv step per call from pre-sampled action dicts; ended episodes reset."""
    rng = np.random.default_rng(seed)
    n = env.core.n
    actions = [
        {a: rng.uniform(-TORQUE, TORQUE, n).astype(np.float32) for a in env.possible_agents}
        for _ in range(256)
    ]
    pool = itertools.cycle(actions)

    def step() -> None:
        if not env.agents:  # the episode ended: start the next, as a training loop would
            env.reset()
        env.step(next(pool))

    return step


def bench_parallel(plan: Plan) -> list[Row]:
    rows = []
    for backend in _backends():
        with _backend_env(backend):
            env = SyncParallelEnv("paper")
        env.reset(seed=0)
        t = time_alternating({"step": _parallel_stepper(env)}, plan.repeats, plan.budget)["step"]
        rows.append(_rate("parallel", f"ParallelEnv paper, {backend}", t, 1.0, "steps/s", backend=backend))
    return rows


def _bare_kernels(core: SyncCore, torques: list[np.ndarray]) -> dict[str, Callable[[], Any]]:
    """The integration alone on the core's batch, with the same torques as the step:
    the backend's own loop writing into preallocated arrays, and numpy's generic RK4
    (the issue's reference kernel)."""
    sc = core.scenario
    q, qd = core.q.copy(), core.qd.copy()
    params = core.plant_params
    reference, bare = itertools.cycle(torques), itertools.cycle(torques)
    out: dict[str, Callable[[], Any]] = {
        "numpy rk4_zoh": lambda: rk4_zoh(core.model, q, qd, next(reference), params, sc.dt, sc.substeps),
    }
    k = kernels.load() if core.backend == "numba" else None
    if k is None:
        out["bare"] = lambda: rk4_zoh(core.model, q, qd, next(bare), params, sc.dt, sc.substeps)
    else:
        p3 = np.ascontiguousarray(params[None] if params.ndim == 2 else params)
        q_out, qd_out, applied = np.empty_like(q), np.empty_like(qd), np.empty_like(q)
        clipped, diverged = np.empty(q.shape[:2], dtype=bool), np.empty(q.shape[0], dtype=bool)
        h, inf = sc.dt / sc.substeps, np.inf  # no clipping, no bound: the RK4 of the fused step
        no_limit = np.full(core.n, inf)  # per joint, N·m
        out["bare"] = lambda: k.advance_two_link(
            q,
            qd,
            next(bare),
            None,
            no_limit,
            p3,
            h,
            sc.substeps,
            inf,
            inf,
            q_out,
            qd_out,
            applied,
            clipped,
            diverged,
        )
    return out


def bench_vector(plan: Plan) -> list[Row]:
    rows = []
    presets = {"paper": make_scenario("paper"), "rl": make_scenario("rl")}
    for (preset, scenario), B, backend in itertools.product(presets.items(), plan.batches, _backends()):
        env = SyncVectorEnv(scenario, num_envs=B, backend=backend)
        env.reset(seed=0)
        m = env.num_agents
        torques = _torques((B, m, 2), seed=B)
        pool = itertools.cycle(torques)
        fns = {"step": lambda env=env, pool=pool: env.step(next(pool))}
        fns.update(_bare_kernels(env.core, torques))
        t = time_alternating(fns, plan.repeats, plan.budget)
        cfg = {"preset": preset, "num_envs": B, "substeps": scenario.substeps, "backend": backend}
        tag = f"{preset} B={B} {backend}"
        env_rate = _rate("vector", f"{tag}: env-steps/s", t["step"], B, "env-steps/s", **cfg)
        ratio = _ratio("vector", f"{tag}: step / bare kernel", t["step"], t["bare"], **cfg)
        if preset == "paper" and B == TARGET_BATCH and backend == _backends()[0]:
            _check(ratio, TARGETS["overhead_ratio"], False)
        rows += [
            env_rate,
            _rate("vector", f"{tag}: agent-steps/s", t["step"], B * m, "agent-steps/s", **cfg),
            _micros("vector", f"{tag}: step time", t["step"], **cfg),
            _micros("vector", f"{tag}: bare kernel", t["bare"], **cfg),
            ratio,
            _rate(
                "vector", f"{tag}: numpy rk4_zoh arm-steps/s", t["numpy rk4_zoh"], B * m, "arm-steps/s", **cfg
            ),
        ]
    return rows


def bench_stages(plan: Plan) -> list[Row]:
    """Each stage of the core's step alone, on the paper network at B = 1 and at the
    largest batch: what the overhead ratio is made of. Stages timed alone run on
    warm caches; "in-step remainder" is the whole step minus their sum (Python glue,
    plus the cache misses of running the stages one after another)."""
    rows = []
    for B in sorted({1, max(plan.batches)}):
        core = SyncCore(make_scenario("paper"), num_envs=B)
        core.reset(seed=0)
        # τ = 0: the arms swing under gravity with bounded energy however often a stage
        # is repeated (a held random torque would spin them up to divergence); the
        # arithmetic does not depend on the values
        tau = np.zeros((B, core.m, core.n))
        leader, graph = core.leader(), core._graph_now()
        alive = np.zeros(B, dtype=bool)  # no env diverges in the timed calls
        fns = {
            # the step counter is rewound so that the leader stays in its table
            "whole step": lambda core=core, tau=tau: (core.steps.fill(0), core.step(tau)),
            "check action": lambda core=core, tau=tau: core.check_action(tau),
            # clip, RK4 and the divergence check (one fused kernel on the plain arm)
            "advance": lambda core=core, tau=tau: core._advance(tau),
            "leader": lambda core=core: core.leader(),
            "rewards": lambda core=core, tau=tau, q0=leader[0], alive=alive: core._rewards(
                core.q, q0, tau, core.nbr_weight, alive
            ),
            "observations": lambda core=core, leader=leader, graph=graph: core._observe(leader, graph),
        }
        t = time_alternating(fns, plan.repeats, plan.budget)
        cfg = {"num_envs": B, "backend": core.backend}
        for name, v in t.items():
            rows.append(_micros("stages", f"paper B={B} {core.backend}: {name}", v, **cfg))
        parts = [v for k, v in t.items() if k != "whole step"]
        rest = Timing(
            t["whole step"].wall - sum(p.wall for p in parts), t["whole step"].cpu - sum(p.cpu for p in parts)
        )
        rows.append(_micros("stages", f"paper B={B} {core.backend}: in-step remainder", rest, **cfg))
    return rows


def bench_controller(plan: Plan) -> list[Row]:
    try:
        from sync_env.agents.backstepping import BacksteppingController
    except ImportError as exc:  # agents/ ships with this repo; say so if it is missing
        return [Row("controller", f"backstepping unavailable ({exc})", float("nan"), "")]
    rows = []
    for B in plan.batches:
        env = SyncVectorEnv("paper", num_envs=B)
        obs, _ = env.reset(seed=0)
        policy = BacksteppingController(env.agent_specs, gains="paper")
        policy.reset(num_envs=B)
        pool = _torque_pool((B, env.num_agents, 2), seed=B)
        t = time_alternating(
            {"policy": lambda p=policy, o=obs: p(o), "step": lambda env=env, pool=pool: env.step(next(pool))},
            plan.repeats,
            plan.budget,
        )
        cfg = {"num_envs": B, "preset": "paper"}
        share = _ratio(
            "controller", f"backstepping B={B}: policy time / step time", t["policy"], t["step"], **cfg
        )
        if B == TARGET_BATCH:
            _check(share, TARGETS["controller_over_step"], False)
        rows += [
            _rate(
                "controller",
                f"backstepping B={B}: agent-actions/s",
                t["policy"],
                B * env.num_agents,
                "agent-actions/s",
                **cfg,
            ),
            _micros("controller", f"backstepping B={B}: policy call", t["policy"], **cfg),
            share,
        ]
    return rows


def _scale_graph(kind: str, m: int) -> graphs.Graph:
    return graphs.ring(m) if kind == "ring" else graphs.random_connected(m, seed=0, average_degree=4.0)


def _scale_scenario(g: graphs.Graph) -> Scenario:
    """The paper's arm, leader and rates (1 ms, 1 substep) on graph ``g``, all at rest at 0."""
    return make_scenario("paper", graph=g, initial={"q": np.zeros(2)})


def bench_scale(plan: Plan) -> list[Row]:
    rows = []
    largest = max(plan.scale_sizes)
    cost: dict[tuple[str, int], float] = {}
    for kind, m in itertools.product(("ring", "random"), plan.scale_sizes):
        trace = m == largest  # peak memory at the largest size (tracing slows allocation)
        if trace:
            tracemalloc.start()
        start = time.perf_counter()
        g = _scale_graph(kind, m)
        g.padded_neighbours  # noqa: B018 (built lazily; part of construction)
        built = time.perf_counter() - start
        env = SyncVectorEnv(_scale_scenario(g), num_envs=1)
        env.reset(seed=0)
        made = time.perf_counter() - start - built
        if trace:
            build_peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        cfg = {"graph": kind, "m": m, "max_degree": g.max_degree, "edges": sum(map(len, g.neighbours)) // 2}
        pool = _torque_pool((1, m, 2), seed=m)
        t = time_alternating(
            {"step": lambda env=env, pool=pool: env.step(next(pool))}, plan.repeats, plan.budget
        )
        rate = _rate("scale", f"{kind} m={m}: agent-steps/s", t["step"], m, "agent-steps/s", **cfg)
        per_agent = Timing(t["step"].wall / m * 1e9, t["step"].cpu / m * 1e9)
        cost[kind, m] = _median(per_agent.wall)
        rows += [
            rate,
            Row(
                "scale",
                f"{kind} m={m}: cost per agent-step",
                _median(per_agent.wall),
                "ns",
                cfg,
                _spread(per_agent.wall),
                cpu=_cpu_least(per_agent.cpu),
            ),
            Row("scale", f"{kind} m={m}: graph construction", built, "s", cfg),
            Row("scale", f"{kind} m={m}: env construction", made, "s", cfg),
        ]
        if trace:
            tracemalloc.start()
            for _ in range(10):
                env.step(next(pool))
            step_peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            rows += [
                Row(
                    "scale",
                    f"{kind} m={m}: peak memory, graph + env construction",
                    build_peak / 2**20,
                    "MiB",
                    cfg,
                ),
                Row("scale", f"{kind} m={m}: peak memory while stepping", step_peak / 2**20, "MiB", cfg),
            ]
        del env, g
    sizes = sorted(plan.scale_sizes)
    if len(sizes) >= 2:
        lo = max([s for s in sizes if s <= sizes[-1] // 10] or sizes[:1])  # a tenth of the largest
        for kind in ("ring", "random"):
            growth = cost[kind, sizes[-1]] / cost[kind, lo]
            row = Row(
                "scale", f"{kind}: cost per agent at m={sizes[-1]} / at m={lo}", growth, "x", {"graph": kind}
            )
            rows.append(_check(row, TARGETS["per_agent_growth"], False) if sizes[-1] == TARGET_M else row)
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    rows.append(Row("scale", "process peak RSS (whole run)", peak_rss, "MiB"))
    return rows


# ----------------------------------------------------------------------------- issue-13 targets


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            line = next((x for x in f if x.startswith("flags")), "")
    except OSError:
        return set()
    return set(line.split(":", 1)[-1].split())


def _cpu_mhz() -> float | None:
    """The clock from /proc/cpuinfo ("cpu MHz"; a VM reports its TSC rate), else None."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            return next((float(x.split(":", 1)[1]) for x in f if x.startswith("cpu MHz")), None)
    except (OSError, ValueError):
        return None


@dataclass(frozen=True)
class Peak:
    """The machine's double-precision peak, derived (not measured) from its CPU flags and
    clock: vector lanes × 2 flops per FMA × ``fma_ports`` per cycle, per core."""

    mhz: float
    lanes: int  # doubles per vector register: 8 (AVX-512), 4 (AVX2/AVX), 2 (SSE2)
    fma: bool
    fma_ports: int  # vector FMA (or add + mul) issue ports per core: assumed 2
    cores: int

    @property
    def flops_per_core(self) -> float:
        return self.mhz * 1e6 * self.lanes * (2 if self.fma else 1) * self.fma_ports

    def arm_steps_per_s(self, cores: int) -> float:
        return cores * self.flops_per_core / FLOPS_PER_ARM_STEP

    def describe(self) -> str:
        return (
            f"derived from /proc/cpuinfo, not measured: {self.mhz:.0f} MHz × {self.lanes} doubles"
            f" × {'2 (FMA)' if self.fma else '1'} × {self.fma_ports} ports = "
            f"{self.flops_per_core / 1e9:.1f} GFLOP/s per core; at {FLOPS_PER_ARM_STEP:g} flops per"
            f" arm-step ({FLOPS_ARITHMETIC} arithmetic + {SINCOS_PER_ARM_STEP} sin/cos × "
            f"{FLOPS_PER_SINCOS:g}) {self.arm_steps_per_s(1) / 1e6:.0f}M arm-steps/s per core, "
            f"{self.arm_steps_per_s(2) / 1e6:.0f}M for 2"
        )


def machine_peak() -> Peak | None:
    """The derived peak (:class:`Peak`), or None where /proc/cpuinfo gives no clock."""
    mhz = _cpu_mhz()
    if mhz is None:
        return None
    flags = _cpu_flags()
    lanes = 8 if "avx512f" in flags else 4 if "avx" in flags else 2
    return Peak(mhz, lanes, "fma" in flags, 2, os.cpu_count() or 1)


def _peak_note(row: Row, arm_steps_per_call: float, peak: Peak | None) -> Row:
    """Append to ``row`` (a rate per call) the fractions of the 1- and 2-core peak it reaches."""
    arm_rate = row.value * arm_steps_per_call
    row.config["arm_steps_per_s"] = arm_rate
    if peak is not None:
        one, two = arm_rate / peak.arm_steps_per_s(1), arm_rate / peak.arm_steps_per_s(2)
        row.config["peak_fraction"] = {"1_core": one, "2_cores": two}
        row.note = (
            f"{arm_rate / 1e6:.3g}M arm-steps/s: {100 * one:.2g}% of 1-core peak, {100 * two:.2g}% of 2-core"
        )
    return row


def _judge(row: Row, key: str, plan: Plan, note: str = "") -> Row:
    """Judge ``row`` against issue 13's target ``key`` (only at the issue's sizes)."""
    target, at_least = ISSUE13_TARGETS[key]
    if plan.judged:
        _check(row, target, at_least)
    else:
        row.target = _target_text(target, at_least)
        note = "; ".join(x for x in ("not judged: quick sizes", note) if x)
    row.config["target_key"] = key
    if note:
        row.note = "; ".join(x for x in (row.note, note) if x)
    return row


@contextmanager
def _numba_threads(count: int) -> Iterator[None]:
    """numba's thread count set to ``count`` inside the block (restored after)."""
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(count)
    try:
        yield
    finally:
        numba.set_num_threads(old)


def _max_threads() -> int:
    if kernels.jit_unavailable_reason() is not None:
        return 1
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def _vector_step(env: SyncVectorEnv, seed: int) -> Callable[[], Any]:
    pool = _torque_pool((env.num_envs, env.num_agents, env.core.n), seed=seed)
    return lambda: env.step(next(pool))


def _target_bare_kernel(plan: Plan, peak: Peak | None) -> Row:
    B = plan.target_batch
    env = SyncVectorEnv("paper", num_envs=B)
    env.reset(seed=0)
    arms = B * env.num_agents
    bare = _bare_kernels(env.core, _torques((B, env.num_agents, 2), seed=B))["bare"]
    with _numba_threads(1):
        t = time_alternating({"bare": bare}, plan.repeats, plan.budget)["bare"]
    row = _rate(
        "targets", f"bare RK4 kernel, 1 thread, {arms:,} arms", t, arms, "arm-steps/s",
        arms=arms, backend=env.core.backend,
    )  # fmt: skip
    return _judge(_peak_note(row, 1.0, peak), "bare_kernel_arm_steps_per_s", plan)


def _target_vector(plan: Plan, preset: str, peak: Peak | None) -> Row:
    B = plan.target_batch
    env = SyncVectorEnv(preset, num_envs=B)
    env.reset(seed=0)
    t = time_alternating({"step": _vector_step(env, B)}, plan.repeats, plan.budget)["step"]
    sub = env.scenario.substeps
    row = _rate(
        "targets", f"vector env, {preset}, {B} envs", t, B, "env-steps/s",
        preset=preset, num_envs=B, substeps=sub, backend=env.core.backend, threads=_max_threads(),
    )  # fmt: skip
    return _judge(_peak_note(row, env.num_agents * sub, peak), f"vector_{preset}_env_steps_per_s", plan)


def _target_parallel(plan: Plan, peak: Peak | None) -> Row:
    env = SyncParallelEnv("paper")
    env.reset(seed=0)
    t = time_alternating({"step": _parallel_stepper(env)}, plan.repeats, plan.budget)["step"]
    row = _rate("targets", "ParallelEnv, paper", t, 1.0, "steps/s", backend=env.core.backend)
    return _judge(_peak_note(row, env.core.m, peak), "parallel_paper_steps_per_s", plan)


def _target_ring(plan: Plan, peak: Peak | None) -> Row:
    m = plan.target_m
    env = SyncVectorEnv(_scale_scenario(graphs.ring(m)), num_envs=1)
    env.reset(seed=0)
    t = time_alternating({"step": _vector_step(env, m)}, plan.repeats, plan.budget)["step"]
    row = _rate("targets", f"one env, ring, m = {m:,}", t, m, "agent-steps/s", m=m, backend=env.core.backend)
    return _judge(_peak_note(row, 1.0, peak), "ring_agent_steps_per_s", plan)


def _has_scenario_field(name: str) -> bool:
    return name in {f.name for f in fields(Scenario)}


def _target_star(plan: Plan) -> list[Row]:
    """One step of a star (hub linked to all) in the padded and the aggregated
    neighbour mode, ms; the aggregated row says so when this build has no such mode."""
    m = plan.star_m
    g = graphs.star(m)
    modes = {"padded": _scale_scenario(g)}
    if _has_scenario_field("neighbour_obs"):
        modes["aggregated"] = make_scenario(
            "paper", graph=g, initial={"q": np.zeros(2)}, neighbour_obs="aggregated"
        )
    steps = {}
    for mode, scenario in modes.items():
        env = SyncVectorEnv(scenario, num_envs=1)
        env.reset(seed=0)
        steps[mode] = _vector_step(env, m)
    t = time_alternating(steps, plan.repeats, plan.budget)
    rows = []
    for mode in ("padded", "aggregated"):
        name = f"star, m = {m:,}, one step, {mode} neighbours"
        if mode not in t:
            rows.append(
                _judge(
                    Row("targets", name, float("nan"), "ms", {"m": m, "neighbour_obs": mode}),
                    "star_aggregated_step_ms",
                    plan,
                    "not available: this build's Scenario has no neighbour_obs option",
                )
            )
            continue
        ms = Timing(t[mode].wall * 1e3, t[mode].cpu * 1e3)
        row = Row(
            "targets", name, _median(ms.wall), "ms", {"m": m, "neighbour_obs": mode},
            _spread(ms.wall), cpu=_cpu_least(ms.cpu),
        )  # fmt: skip
        rows.append(_judge(row, "star_aggregated_step_ms", plan) if mode == "aggregated" else row)
    return rows


def _target_friction(plan: Plan) -> Row:
    """ParallelEnv steps on ``rl`` with joint friction on (0.5 N·m·s/rad) over off, paired."""
    envs = {
        "on": SyncParallelEnv("rl", friction={"coefficient": (0.5,)}),
        "off": SyncParallelEnv("rl"),
    }
    for env in envs.values():
        env.reset(seed=0)
    t = time_alternating({k: _parallel_stepper(e) for k, e in envs.items()}, plan.repeats, plan.budget)
    row = _ratio("targets", "friction on / off, rl, ParallelEnv (time per step)", t["on"], t["off"],
                 friction_Nms_per_rad=0.5, backend=envs["on"].core.backend)  # fmt: skip
    return _judge(row, "friction_on_over_off", plan)


def _target_rbf(plan: Plan) -> Row:
    try:
        from sync_env.agents.rbf import RBFAdaptiveController
    except ImportError as exc:  # agents/ ships with this repo; say so if it is missing
        return Row("targets", f"RBF act / env step: unavailable ({exc})", float("nan"), "x")
    B = plan.rbf_batch
    env = SyncVectorEnv("paper", num_envs=B)
    obs, _ = env.reset(seed=0)
    policy = RBFAdaptiveController(env.agent_specs, preset="working")
    policy.reset(num_envs=B)
    t = time_alternating(
        {"policy": lambda: policy(obs), "step": _vector_step(env, B)}, plan.repeats, plan.budget
    )
    row = _ratio("targets", f"RBF act / env step, paper, {B} envs", t["policy"], t["step"],
                 num_envs=B, preset="working")  # fmt: skip
    row.note = f"act {_median(t['policy'].wall) * 1e3:.3g} ms, step {_median(t['step'].wall) * 1e3:.3g} ms"
    return _judge(row, "rbf_over_step", plan)


def _target_threads(plan: Plan) -> list[Row]:
    """Speed-up of two numba threads over one on ``rl``, in one process, alternating
    ``numba.set_num_threads`` call by call; at the target batch, at 1 env and at a small
    batch (no slowdown is the target there)."""
    load = os.getloadavg()
    idle = f"needs an idle machine: load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    rows = []
    sizes = [(plan.target_batch, "threads_2_over_1")]
    sizes += [(B, "threads_2_over_1_small") for B in sorted({1, plan.small_batch})]
    for B, key in sizes:
        name = f"2 threads / 1 thread, rl, {B} envs (speed-up)"
        if _max_threads() < 2:
            why = "numba unavailable" if kernels.jit_unavailable_reason() else "numba has 1 thread"
            rows.append(_judge(Row("targets", name, float("nan"), "x", {"num_envs": B}), key, plan, why))
            continue
        import numba

        env = SyncVectorEnv("rl", num_envs=B)
        env.reset(seed=0)
        step = _vector_step(env, B)
        old = numba.get_num_threads()
        fns = {
            k: lambda k=k, step=step: (
                numba.set_num_threads(k),
                step(),
            )  # the setting is per call: alternation
            for k in (1, 2)
        }
        try:
            t = time_alternating({str(k): f for k, f in fns.items()}, plan.repeats, plan.budget)
        finally:
            numba.set_num_threads(old)
        row = _ratio("targets", name, t["1"], t["2"], wall_only=True, num_envs=B, load_average=load)
        rows.append(_judge(row, key, plan, idle))
    return rows


def bench_targets(plan: Plan) -> list[Row]:
    """Each row of issue 13's target table, measured here at the issue's sizes (a quick
    run: small sizes, not judged), with the fraction of the machine's peak each
    throughput reaches (:class:`Peak`; the flop count is FLOPS_PER_ARM_STEP)."""
    peak = machine_peak()
    rows: list[Row] = []
    if kernels.jit_unavailable_reason() is None:
        rows.append(_target_bare_kernel(plan, peak))
    else:
        rows.append(_judge(Row("targets", "bare RK4 kernel, 1 thread", float("nan"), "arm-steps/s"),
                           "bare_kernel_arm_steps_per_s", plan, "numba unavailable"))  # fmt: skip
    rows += [_target_vector(plan, "paper", peak), _target_vector(plan, "rl", peak)]
    rows += [_target_parallel(plan, peak), _target_ring(plan, peak)]
    rows += _target_star(plan)
    rows += [_target_friction(plan), _target_rbf(plan)]
    rows += _target_threads(plan)
    rows.append(
        Row("targets", "peak assumed", float("nan"), "", {"peak": None if peak is None else asdict(peak)},
            note="no clock in /proc/cpuinfo" if peak is None else peak.describe())
    )  # fmt: skip
    return rows


# ----------------------------------------------------------------------------- issue-23 targets

# issue 23's targets (and issue 21's compile time): (target, at least?) per row key
ISSUE23_TARGETS: dict[str, tuple[float, bool]] = {
    "compile_cold_s": (5.0, False),  # parallel_env("rl") + 100 steps, empty numba cache, wall
    "threads_default_over_1_idle": (0.95, True),  # default threads / 1 thread, speed; never 5% slower
    "threads_default_over_1_busy": (0.95, True),  # the same with one core held by a spinning process
    "threads_gain_idle": (1.5, True),  # 2 threads / 1 thread at the target batch, idle machine
    "reset_cost_ratio": (1.1, False),  # rl step with divergences (and their resets) / without
    "kernel_over_reference": (0.6, True),  # bare kernel / C reference, 1 thread, same arms
    "vector_paper_over_reference": (0.25, True),  # vector env paper, 1 thread / reference, arm-steps/s
    "ur5_over_aba_floor": (3.0, False),  # ur5 env step / 16 Pinocchio ABA calls
    "memory_per_follower_kB": (0.5, False),  # beyond the arrays, m = 10^5
}

SPINNER = "while True: pass"
"""What holds a core busy for the "busy" thread rows: a spinning Python process."""


def _judge23(row: Row, key: str, plan: Plan, note: str = "") -> Row:
    """Judge ``row`` against ISSUE23_TARGETS[key] at full sizes; a quick run shows the
    target and judges nothing."""
    target, at_least = ISSUE23_TARGETS[key]
    if plan.judged:
        _check(row, target, at_least)
    else:
        row.target = _target_text(target, at_least)
        note = "; ".join(x for x in ("not judged: quick sizes", note) if x)
    row.config["target_key"] = key
    row.note = "; ".join(x for x in (row.note, note) if x)
    return row


def _load_note() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


@contextmanager
def _core_held_busy() -> Iterator[None]:
    """One core held by a spinning Python process (started here, ended here)."""
    spinner = subprocess.Popen([sys.executable, "-c", SPINNER])
    try:
        time.sleep(0.5)  # let it take its core
        yield
    finally:
        spinner.kill()
        spinner.wait()


def _random_policy_stepper(env: SyncVectorEnv, seed: int) -> Callable[[], Any]:
    """Steps under uniform random torques over the whole action box (an untrained policy):
    on ``rl`` about 26 of 4096 envs diverge and reset per step, so windows of consecutive
    steps sample the steady state of resets."""
    limit = env.scenario.torque_limit if env.scenario.torque_limit is not None else TORQUE
    rng = np.random.default_rng(seed)
    pool = itertools.cycle(
        [rng.uniform(-limit, limit, (env.num_envs, env.num_agents, env.core.n)) for _ in range(16)]
    )
    return lambda: env.step(next(pool))


def _rl_episode(plan: Plan) -> Scenario:
    """``rl`` whole episodes: its 1000 steps at full sizes, 50 in a quick run."""
    return make_scenario("rl") if plan.judged else make_scenario("rl", horizon=0.5)


def _threads_rows(plan: Plan, busy: bool) -> list[Row]:
    """Default threads against one, alternating ``numba.set_num_threads`` step by step,
    on ``rl`` under a random policy (resets included), idle or with a core held busy."""
    B = plan.target_batch
    state = "one core held by a spinning process" if busy else "no load of ours"
    key = "threads_default_over_1_busy" if busy else "threads_default_over_1_idle"
    name = f"default threads / 1 thread, rl, {B} envs, {state} (speed-up)"
    if _max_threads() < 2:
        why = "numba unavailable" if kernels.jit_unavailable_reason() else "numba has 1 thread"
        return [_judge23(Row("issue23", name, float("nan"), "x", {"num_envs": B}), key, plan, why)]
    import numba

    env = SyncVectorEnv(_rl_episode(plan), num_envs=B)
    env.reset(seed=0)
    step = _random_policy_stepper(env, B)
    default = _max_threads()

    def on(count: int) -> Callable[[], Any]:
        return lambda: (numba.set_num_threads(count), step())

    old = numba.get_num_threads()
    try:
        with _core_held_busy() if busy else contextlib.nullcontext():
            note = _load_note()
            t = time_alternating({"1": on(1), "default": on(default)}, plan.repeats, max(plan.budget, 0.05))
    finally:
        numba.set_num_threads(old)
    speed_up = _ratio("issue23", name, t["1"], t["default"], wall_only=True, num_envs=B, threads=default)
    why = f"{note}; wall only: a threaded speed-up has no CPU-time equivalent"
    rows = [_judge23(speed_up, key, plan, why)]
    if not busy:
        gain = _ratio("issue23", f"2 threads / 1 thread gain, rl, {B} envs, idle", t["1"], t["default"],
                      wall_only=True, num_envs=B, threads=default)  # fmt: skip
        rows.append(_judge23(gain, "threads_gain_idle", plan, note))
    return rows


def _steady_rows(plan: Plan) -> list[Row]:
    """``rl`` at the target batch over whole episodes (every reset they contain), one
    timing per episode, under a random policy and under small torques (±10 N·m, no env
    diverges): the steady-state rate, and what divergences and their resets cost."""
    B = plan.target_batch
    sc = _rl_episode(plan)
    steps = sc.max_steps
    envs = {"random policy": SyncVectorEnv(sc, num_envs=B), "±10 N·m": SyncVectorEnv(sc, num_envs=B)}
    for env in envs.values():
        env.reset(seed=0)
    fns = {
        "random policy": _random_policy_stepper(envs["random policy"], 1),
        "±10 N·m": _vector_step(envs["±10 N·m"], 2),
    }
    episode = {k: (lambda f=f: [f() for _ in range(steps)]) for k, f in fns.items()}
    repeats = max(3, plan.repeats // 2)
    t = time_alternating(episode, repeats, 0.0)  # one whole episode per call
    rows = [
        _rate("issue23", f"rl, {B} envs, {k}: env-steps/s over whole episodes ({steps} steps, resets "
              "included)", v, B * steps, "env-steps/s", num_envs=B, steps_per_episode=steps)
        for k, v in t.items()
    ]  # fmt: skip
    ratio = _ratio("issue23", f"rl, {B} envs: time per step, random policy / ±10 N·m (divergences' cost)",
                   t["random policy"], t["±10 N·m"], num_envs=B)  # fmt: skip
    rows.append(_judge23(ratio, "reset_cost_ratio", plan, _load_note()))
    core = envs["random policy"].core
    mask = np.zeros(B, dtype=bool)
    mask[: min(3, B)] = True
    # an autoreset of k envs after a step (what the fronts call): the step's result with k ended
    ended = core.step(np.zeros((B, core.m, core.n)))
    ended.terminated, ended.truncated = mask, np.zeros(B, dtype=bool)
    parts = time_alternating(
        {
            "autoreset": lambda: core.restart_done(ended),
            "reset": lambda: core.reset(mask=mask),
            "observe": core.observe,
            "step": fns["±10 N·m"],
        },
        plan.repeats, plan.budget,
    )  # fmt: skip
    k = int(mask.sum())
    rows += [
        _micros("issue23", f"rl, {B} envs: autoreset of {k} envs (restart_done: their observations, the "
                "batch's state)", parts["autoreset"], num_envs=B),
        _micros("issue23", f"rl, {B} envs: reset(mask) of {k} envs without the current observations "
                "(observes every env)", parts["reset"], num_envs=B),
        _micros("issue23", f"rl, {B} envs: observe() of all envs", parts["observe"]),
        _ratio("issue23", f"rl, {B} envs: autoreset of {k} envs / one step", parts["autoreset"],
               parts["step"], num_envs=B),
    ]  # fmt: skip
    return rows


def _reference_rows(plan: Plan) -> list[Row]:
    """Our bare kernel and the vector env on ``paper`` (1 thread) against an independent
    C reference kernel (:mod:`sync_env.baselines.kernel_bench`) on the same arms,
    interleaved; the reference at 256- and 512-bit vectors, the faster taken."""
    from sync_env.baselines import kernel_bench

    B = plan.target_batch
    arms = B * 3
    env = SyncVectorEnv("paper", num_envs=B)
    env.reset(seed=0)
    torques = _torques((B, 3, 2), seed=B)
    fns = {"ours": _bare_kernels(env.core, torques)["bare"], "vector env": _vector_step(env, B)}
    sc, core = env.scenario, env.core
    h = sc.dt / sc.substeps
    notes = []
    for bits in (256, 512):
        ref = kernel_bench.reference_kernel(
            core.q, core.qd, torques[0], core.plant_params, h, sc.substeps, bits
        )
        if isinstance(ref, str):
            notes.append(f"reference {bits}-bit unavailable: {ref}")
        else:
            fns[f"reference {bits}-bit"] = ref[0]
    rows: list[Row] = []
    with _numba_threads(1):
        t = time_alternating(fns, plan.repeats, plan.budget)
    for name, v in t.items():
        per_call = arms * sc.substeps
        rows.append(
            _rate("issue23", f"{name}, 1 thread, {arms:,} arms: arm-steps/s", v, per_call, "arm-steps/s")
        )
    refs = [k for k in t if k.startswith("reference")]
    if not refs:
        for key, what in (
            ("kernel_over_reference", "bare kernel"),
            ("vector_paper_over_reference", "vector env paper"),
        ):
            row = Row("issue23", f"{what} / reference, 1 thread", float("nan"), "x")
            rows.append(_judge23(row, key, plan, "; ".join(notes)))
        return rows
    best = min(refs, key=lambda k: _median(t[k].wall))
    pairs = (("kernel_over_reference", "ours", "bare kernel"),
             ("vector_paper_over_reference", "vector env", "vector env paper"))  # fmt: skip
    for key, ours, what in pairs:
        name = f"{what} / reference ({best}), 1 thread, {arms:,} arms, interleaved"
        row = _ratio("issue23", name, t[best], t[ours], arms=arms)
        rows.append(_judge23(row, key, plan, "; ".join(notes)))
    return rows


def _ur5_rows(plan: Plan) -> list[Row]:
    """The ``ur5`` env step against its floor, 16 Pinocchio ABA calls (4 arms × 4 RK4
    stages), timed interleaved."""
    try:
        sc = make_scenario("ur5")
    except ImportError as exc:
        row = Row("issue23", "ur5 step / ABA floor", float("nan"), "x")
        return [_judge23(row, "ur5_over_aba_floor", plan, f"unavailable: {exc}")]
    env = SyncVectorEnv(sc, num_envs=1)
    env.reset(seed=0)
    model = env.core.model
    pin, pin_model, data = model._pin, model._model, model._data
    q, v, tau = env.core.q[0, 0].copy(), np.zeros(model.n_dof), np.zeros(model.n_dof)
    calls = 4 * env.num_agents * sc.substeps
    zero = np.zeros((1, env.num_agents, model.n_dof))

    def floor() -> None:
        for _ in range(calls):
            pin.aba(pin_model, data, q, v, tau)

    def step() -> None:
        env.core.steps.fill(0)  # the leader stays in its table; τ = 0 keeps the arms near the pose
        env.step(zero)

    t = time_alternating({"step": step, "floor": floor}, plan.repeats, plan.budget)
    rows = [
        _micros("issue23", "ur5 env step", t["step"]),
        _micros("issue23", f"ur5 floor: {calls} pinocchio.aba calls", t["floor"]),
    ]
    ratio = _ratio("issue23", "ur5 env step / its ABA floor", t["step"], t["floor"], aba_calls=calls)
    rows.append(_judge23(ratio, "ur5_over_aba_floor", plan, _load_note()))
    return rows + _planar10_rows(plan)


PLANAR10_REWARD_SHARE = 0.25
"""At most this share of the ``planar10`` env step in its reward stage: the issue's
"dominated by the numpy reward path" was 0.68 (158 of 233 µs, CPU time)."""


def _planar10_rows(plan: Plan) -> list[Row]:
    """The ``planar10`` env step and its reward stage (the compiled path: the any-model
    kernel on the arm's compiled gravity), timed interleaved; judged on the stage's share."""
    env = SyncVectorEnv(make_scenario("planar10"), num_envs=1)
    env.reset(seed=0)
    core = env.core
    zero = np.zeros((1, env.num_agents, core.n))
    q_applied = core.q.copy()
    leader, graph = core.plan.leader(core.steps), core.plan.graph(core.steps)
    diverged = np.zeros(1, dtype=bool)

    def step() -> None:
        core.steps.fill(0)  # the leader stays in its table; τ = 0 keeps the arms near the pose
        env.step(zero)

    def rewards() -> None:
        core.plan.rewards(q_applied, leader, zero, graph, diverged)

    t = time_alternating({"step": step, "rewards": rewards}, plan.repeats, plan.budget)
    binding = "compiled" if hasattr(core.plan.rewards, "kernel") else "numpy"
    share = _ratio("issue23", f"planar10 reward stage ({binding}) / its env step", t["rewards"], t["step"])
    if plan.judged:
        _check(share, PLANAR10_REWARD_SHARE, False)
    else:
        share.target = _target_text(PLANAR10_REWARD_SHARE, False)
        share.note = "not judged: quick sizes"
    share.note = "; ".join(x for x in (share.note, _load_note()) if x)
    return [_micros("issue23", "planar10 env step", t["step"]),
            _micros("issue23", f"planar10 reward stage ({binding})", t["rewards"]), share]  # fmt: skip


def _env_memory(m: int) -> tuple[int, int]:
    """(bytes an env on a ring of m followers keeps allocated after its construction and
    reset, graph included (tracemalloc), bytes of the numpy arrays reachable from it, by
    buffer). The graph is built while tracing: its arrays count on both sides."""
    import gc

    gc.collect()
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    env = SyncVectorEnv(_scale_scenario(graphs.ring(m)), num_envs=1)
    env.reset(seed=0)
    kept = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    arrays: dict[int, int] = {}
    seen: set[int] = set()
    todo: list[Any] = [env]
    while todo:
        obj = todo.pop()
        kind = type(obj)  # not isinstance: a dead weak proxy raises on any look through it
        if id(obj) in seen or kind in weakref.ProxyTypes or issubclass(kind, (type, type(os))):
            continue
        seen.add(id(obj))
        if issubclass(kind, np.ndarray):
            base = obj
            while isinstance(base.base, np.ndarray):
                base = base.base
            arrays[id(base)] = base.nbytes
            continue
        todo.extend(gc.get_referents(obj))
    return kept, sum(arrays.values())


def _memory_rows(plan: Plan) -> list[Row]:
    """Memory per follower beyond the arrays: the growth of what an env keeps allocated
    from a ring of m/10 to one of m followers, less the growth of its arrays' bytes,
    over the 0.9 m followers added (fixed costs, such as modules imported on the way,
    cancel out)."""
    m = plan.memory_m
    _env_memory(100)  # imports and compiles first: they are not per follower
    small, large = _env_memory(m // 10), _env_memory(m)
    per = ((large[0] - small[0]) - (large[1] - small[1])) / (m - m // 10) / 1024
    cfg = {"m": m, "kept_MiB": large[0] / 2**20, "arrays_MiB": large[1] / 2**20}
    row = Row("issue23", f"memory per follower beyond its arrays, ring m = {m:,}", per, "kB", cfg)
    return [_judge23(row, "memory_per_follower_kB", plan)]


COLD_SNIPPET = """
import json, sys, time
start, cpu = time.perf_counter(), time.process_time()
import sync_env
env = sync_env.parallel_env("rl")
env.reset(seed=0)
for _ in range(100):
    env.step({a: env.action_space(a).sample() for a in env.agents})
    if not env.agents:
        env.reset()
print(json.dumps({"wall": time.perf_counter() - start, "cpu": time.process_time() - cpu,
                  "backend": env.core.backend}))
"""


def _compile_rows(plan: Plan, cache_dir: Path) -> list[Row]:
    """issue 21's first use: ``parallel_env("rl")`` plus 100 steps in a fresh process
    with an empty numba cache (import, compile and steps), then again from that cache."""
    rows = []
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    for label in ("empty numba cache", "warm cache"):
        done = subprocess.run([sys.executable, "-c", COLD_SNIPPET], env=env, capture_output=True, text=True)
        name = f"import + parallel_env('rl') + 100 steps, {label}"
        if done.returncode != 0:
            error = (done.stderr.strip().splitlines() or ["no output"])[-1]
            rows.append(Row("issue23", f"{name}: failed ({error})", float("nan"), "s"))
            continue
        result = json.loads(done.stdout.strip().splitlines()[-1])
        row = Row("issue23", name, result["wall"], "s", {"backend": result["backend"], "single_shot": True},
                  cpu=result["cpu"], note=_load_note())  # fmt: skip
        rows.append(_judge23(row, "compile_cold_s", plan) if label.startswith("empty") else row)
    return rows


def bench_issue23(plan: Plan) -> list[Row]:
    """issue 23's targets (and issue 21's compile time), each met or MISSED, at an idle
    machine and with one core held busy; every rate says which phase it measures."""
    import tempfile

    rows: list[Row] = []
    if plan.compile_time:
        with tempfile.TemporaryDirectory() as tmp:
            rows += _compile_rows(plan, Path(tmp))
    else:
        row = Row("issue23", "import + parallel_env('rl') + 100 steps, empty numba cache", float("nan"), "s")
        rows.append(_judge23(row, "compile_cold_s", plan, "measured in full runs only"))
    rows += _threads_rows(plan, busy=False) + _threads_rows(plan, busy=True)
    rows += _steady_rows(plan)
    if kernels.jit_unavailable_reason() is None:
        rows += _reference_rows(plan)
    rows += _ur5_rows(plan) + _memory_rows(plan)
    return rows


def bench_glue(plan: Plan) -> list[Row]:
    """Where one ParallelEnv step on ``paper`` (B = 1) spends its time: each stage timed
    alone, µs, in alternation. The step is three parts: the action dict to torques, the
    core's step, and the PettingZoo dicts and infos; "core bookkeeping" is the core's
    step minus its stages (counters, flags, StepResult); "in sequence" is the whole step
    minus its three parts: what running them one after another costs over running each
    alone on warm caches. "RK4 kernel alone" is the bare compiled integration on the same
    arms (part of "advance"; at B = 1 mostly numba's call overhead)."""
    env = SyncParallelEnv("paper")
    env.reset(seed=0)
    core = env.core
    actions = {a: np.zeros(core.n, dtype=np.float32) for a in env.possible_agents}
    tau = env._stack(actions)
    leader, graph = core.leader(), core._graph_now()
    alive = np.zeros(1, dtype=bool)

    def whole() -> None:
        core.steps.fill(0)  # the leader stays in its table; τ = 0 keeps the arms bounded
        env.agents = env.possible_agents
        env.step(actions)

    res = core.step_checked(tau)
    fns: dict[str, Callable[[], Any]] = {
        "whole step": whole,
        "action dict -> torques": lambda: env._stack(actions),
        "core step": lambda: (core.steps.fill(0), core.step_checked(tau)),
        "front dicts and infos": lambda: env._outputs(res),
        "core advance": lambda: core._advance(tau),
        "core leader": core.leader,
        "core rewards": lambda: core._rewards(core.q, leader[0], tau, core.nbr_weight, alive),
        "core observations": lambda: core._observe(leader, graph),
    }
    if core.backend == "numba":
        fns["RK4 kernel alone"] = _bare_kernels(core, [np.zeros((1, core.m, core.n))])["bare"]
    t = time_alternating(fns, plan.repeats, plan.budget)
    env.agents = list(env.possible_agents)
    cfg = {"num_envs": 1, "backend": core.backend}
    rows = [_micros("glue", f"ParallelEnv paper B=1: {k}", v, **cfg) for k, v in t.items()]

    def minus(a: Timing, *parts: Timing) -> Timing:
        return Timing(a.wall - sum(p.wall for p in parts), a.cpu - sum(p.cpu for p in parts))

    stages = [t[k] for k in ("core advance", "core leader", "core rewards", "core observations")]
    front = [t[k] for k in ("action dict -> torques", "core step", "front dicts and infos")]
    derived = {
        "core bookkeeping (core step minus its stages)": minus(t["core step"], *stages),
        "in sequence (whole minus its three parts)": minus(t["whole step"], *front),
    }
    rows += [_micros("glue", f"ParallelEnv paper B=1: {k}", v, **cfg) for k, v in derived.items()]
    if "RK4 kernel alone" in t:
        rows.append(
            _ratio(
                "glue",
                "ParallelEnv paper B=1: whole step / RK4 kernel",
                t["whole step"],
                t["RK4 kernel alone"],
                **cfg,
            )
        )
    return rows


COMPILE_SNIPPET = """
import json, time
start = time.perf_counter()
from sync_env import kernels
from sync_env.core import warm_up_kernels
imported = time.perf_counter() - start
seconds = warm_up_kernels()
print(json.dumps({"import": imported, "warm_up": seconds, "cache": kernels.load().cache}))
"""


def bench_compile(plan: Plan, cache_dir: Path) -> list[Row]:
    """First-call compile time in a fresh process with an empty disk cache, then the
    load time from that cache in a second fresh process."""
    if not plan.compile_time or kernels.jit_unavailable_reason() is not None:
        return []
    rows = []
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    for label in ("cold (empty disk cache): compile", "warm (disk cache): load"):
        done = subprocess.run(
            [sys.executable, "-c", COMPILE_SNIPPET], env=env, capture_output=True, text=True
        )
        if done.returncode != 0:
            error = (done.stderr.strip().splitlines() or ["no output"])[-1]
            rows.append(Row("jit", f"first steps, {label}: failed ({error})", float("nan"), "s"))
            continue
        result = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append(
            Row(
                "jit",
                f"first steps incl. numba import, {label}",
                result["warm_up"],
                "s",
                {"cache": result["cache"], "single_shot": True, "import_sync_env_s": result["import"]},
            )
        )
    return rows


# ----------------------------------------------------------------------------- report


def machine() -> dict[str, Any]:
    def version(pkg: str) -> str | None:
        try:
            return metadata.version(pkg)
        except metadata.PackageNotFoundError:
            return None

    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    threads = {
        k: os.environ.get(k)
        for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
    }
    if kernels.jit_unavailable_reason() is None:
        import numba

        threads["numba.config.NUMBA_NUM_THREADS"] = numba.config.NUMBA_NUM_THREADS
        threads["numba.get_num_threads()"] = numba.get_num_threads()
    try:
        commit = (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                cwd=Path(__file__).parent,
                check=False,
            ).stdout.strip()
            or None
        )
    except OSError:
        commit = None
    return {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "versions": {
            p: version(p) for p in ("numpy", "numba", "llvmlite", "gymnasium", "pettingzoo", "sync-env")
        },
        "threads": threads,
        "jit": kernels.jit_unavailable_reason() or "numba kernels",
        "git_commit": commit,
    }


def format_table(rows: Sequence[Row]) -> str:
    def fmt(v: float | None) -> str:
        if v is None or not np.isfinite(v):
            return ""
        if abs(v) >= 1e5:
            return f"{v:,.0f}"
        return f"{v:.3g}" if abs(v) < 10 else f"{v:,.1f}"

    def verdict(r: Row) -> str:
        word = {True: "met", False: "MISSED"}
        text = r.target if r.met is None else f"{r.target}  wall {word[r.met]}"
        if r.met is not None and r.met_cpu is not None:
            text += f", cpu {word[r.met_cpu]}"
        return "  ".join(x for x in (text, r.note) if x)

    width = max(len(r.name) for r in rows)
    head = (
        f"{'figure':<{width}}  {'median':>13}  {'cpu-time':>13}  {'unit':<16}{'min … max (wall)':>26}  target"
    )
    lines, section = [], None
    for r in rows:
        if r.section != section:
            section = r.section
            lines += ["", f"[{section}]", head]
        spread = f"{fmt(r.spread[0])} … {fmt(r.spread[1])}" if r.spread else ""
        line = f"{r.name:<{width}}  {fmt(r.value):>13}  {fmt(r.cpu):>13}  {r.unit:<16}{spread:>26}"
        lines.append(f"{line}  {verdict(r)}".rstrip())
    return "\n".join(lines)


def default_out() -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path("results") / "bench" / f"bench-{stamp}.json"


SECTIONS: dict[str, Callable[[Plan], list[Row]]] = {
    "parallel": bench_parallel,
    "vector": bench_vector,
    "stages": bench_stages,
    "controller": bench_controller,
    "scale": bench_scale,
    "targets": bench_targets,
    "glue": bench_glue,
    "issue23": bench_issue23,
}


def run(
    plan: Plan, progress: bool = True, only: Sequence[str] | None = None, cache_dir: Path | None = None
) -> tuple[list[Row], dict[str, Any]]:
    """The sections named in ``only`` (default all, and the JIT compile time); returns
    (rows, run info)."""
    import tempfile

    chosen = list(SECTIONS) if only is None else [name for name in only if name != "jit"]
    sections = [(name, lambda name=name: SECTIONS[name](plan)) for name in chosen]
    compile_time = plan.compile_time and (only is None or "jit" in only)
    info: dict[str, Any] = {"load_average_before": os.getloadavg()}
    warm_up_kernels()
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=len(sections) + compile_time, desc="bench", file=sys.stderr)
        except ImportError:
            bar = None
    rows: list[Row] = []
    if compile_time:
        with tempfile.TemporaryDirectory() as tmp:
            rows += bench_compile(plan, cache_dir or Path(tmp))
        if bar is not None:
            bar.update()
    for name, fn in sections:
        if bar is not None:
            bar.set_postfix_str(name)
        rows += fn()
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    info["load_average_after"] = os.getloadavg()
    return rows, info


def main(argv: Sequence[str] | None = None) -> int:
    parser = CommandParser(prog="sync-env bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes and short repeats (seconds)")
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write (default results/bench/…)")
    parser.add_argument(
        "--repeats", type=positive_int, default=None, help="timed repeats per figure (median)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--only",
        default=None,
        help=f"comma-separated sections to run, of: jit, {', '.join(SECTIONS)} (default all)",
    )
    args = parser.parse_args(argv)
    plan = QUICK if args.quick else FULL
    only = None if args.only is None else [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = sorted(set(only or ()) - {"jit", *SECTIONS})
    if unknown:
        parser.error(f"unknown section(s) {unknown}; choose from jit, {', '.join(SECTIONS)}")
    if args.repeats is not None:
        if args.repeats < 1:
            parser.error("--repeats must be >= 1")
        plan = Plan(**{**asdict(plan), "repeats": args.repeats})
    out = args.out or default_out()
    if out.exists():
        print(
            f"sync-env bench: {out} exists; give another --out (results are never overwritten)",
            file=sys.stderr,
        )
        return 2
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    rows, info = run(plan, progress=not args.no_progress, only=only)
    table = format_table(rows)
    print(table.lstrip("\n"))
    record = {
        "command": " ".join(["sync-env bench", *(argv if argv is not None else sys.argv[1:])]),
        "started": started,
        "plan": asdict(plan),
        "torque_half_width_Nm": TORQUE,
        "targets": TARGETS,
        "issue13_targets": ISSUE13_TARGETS,
        "flops_per_arm_step": {
            "total": FLOPS_PER_ARM_STEP,
            "arithmetic": FLOPS_ARITHMETIC,
            "sincos": SINCOS_PER_ARM_STEP,
            "flops_per_sincos": FLOPS_PER_SINCOS,
        },
        "machine": machine(),
        **info,
        "rows": [asdict(r) for r in rows],
    }
    if out.exists():
        print(f"sync-env bench: {out} appeared while running; not overwriting it", file=sys.stderr)
        return 2
    write_json(out, record)  # an unavailable figure's NaN is written "nan" (sync_env.baselines.output)
    print(f"\nsaved {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
