"""Running the suite: one record per (condition, controller, seed), in one process or
several, each saved as it finishes."""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
import warnings
from typing import Any

import numpy as np
from sync_env.agents import sampling_ratio
from sync_env.agents.backstepping import inertia_range
from sync_env.agents.lyapunov import lyapunov_rate, slow_mode_rate
from sync_env.baselines.benchmark.store import ResultStore
from sync_env.baselines.benchmark.suite import RunSpec, Suite, SuiteError
from sync_env.baselines.metrics import decay_rate, max_after, network, summarize, tracking_error
from sync_env.baselines.output import jsonable
from sync_env.baselines.progress import bar as progress_bar
from sync_env.baselines.rollout import Rollout
from sync_env.baselines.runner import run as run_rollout

from sync_env.scenario import Scenario
from sync_env.topology import all_graphs


def smallest_mode(h_matrix: Any) -> float:
    """λmin(H) of a symmetric H; min Re λ(H) of a digraph's (the same number when symmetric)."""
    H = np.asarray(h_matrix)
    if np.array_equal(H, H.T):
        return float(np.linalg.eigvalsh(H)[0])
    return float(np.linalg.eigvals(H).real.min())


def graph_facts(scenario: Scenario) -> dict[str, Any]:
    """λmin(H) (min Re λ(H) on a digraph; the smallest over a switching schedule), size
    and degree of the graph."""
    lam = min(smallest_mode(g.h_matrix) for g in all_graphs(scenario))
    g = scenario.graph
    return {
        "m": g.num_followers,
        "max_degree": max(x.max_degree for x in all_graphs(scenario)),
        "pinned": len(g.pinned),
        "lambda_min_H": lam,
    }


def execute(spec: RunSpec) -> dict[str, Any]:
    """Run one (condition, controller, seed) and return its record (JSON-ready)."""
    suite, cond = spec.suite, spec.condition
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # recorded into the result, never raised
        scenario = suite.scenario_for(cond)
        controller = spec.controller.build(scenario)
        rollout = run_rollout(controller, scenario, num_envs=1, seed=spec.seed, stride=suite.stride)
        metrics = {
            k: float(v[0]) for k, v in summarize(rollout, suite.times, suite.window, suite.tol).items()
        }
    facts = graph_facts(scenario)
    predicted = predicted_rate(controller, scenario)
    bound = predicted_rate(controller, scenario, lyapunov=True)
    measured = float(decay_rate(rollout.t, network(tracking_error(rollout)))[0])
    ratio = _sampling_ratio(controller)
    worst = metrics.get(f"tracking_max_after_{suite.sync_after:g}s")
    if worst is None:
        worst = _worst_after(rollout, suite.sync_after)
    diverged_at = float(rollout.diverged_at[0])
    synchronised = bool(np.isnan(diverged_at) and worst is not None and worst <= suite.sync_tol)
    return jsonable(
        {
            "key": spec.key,
            "content": spec.content(),
            "condition": cond.name,
            "controller": spec.controller.name,
            "seed": spec.seed,
            "controller_config": rollout.config,
            "scenario": {**facts, "dt": scenario.dt, "horizon": scenario.horizon},
            "metrics": metrics,
            "worst_tracking_after_sync_s": worst,
            "synchronised": synchronised,
            "diverged_at": diverged_at,
            "slow_time_constant": None if predicted is None else 1.0 / predicted,
            "predicted_rate": predicted,
            "lyapunov_rate": bound,
            "measured_rate": measured,
            "sampling_ratio": ratio,
            "warnings": sorted({_short(str(w.message)) for w in caught}),
            "wall_time_s": time.perf_counter() - start,
        }
    )


def predicted_rate(controller: Any, scenario: Scenario, lyapunov: bool = False) -> float | None:
    """The law's predicted slowest convergence rate on the scenario's graph (the
    slowest over a switching schedule), 1/s, or None when the law has no prediction.

    - A law with ``convergence_rate(H)`` (the computed-torque law): its exact-model
      closed loop's slowest rate (the real parts of its eigenvalues, on a digraph too).
    - A law with gains k, p, k_z (backstepping, the RBF law), two time scales of
      ė = −k H e + z, M ż ≈ −p H e − k_z z, the smaller of
      - the graph's slow mode with z in quasi-steady state (z ≈ −(p/k_z) H e), so
        ė = −diag(k + p/k_z) H e: min Re λ(GH) with G = diag(k + p/k_z)
        (:func:`sync_env.agents.lyapunov.slow_mode_rate`), which is λmin(G^½ H G^½) for an
        undirected graph and k·λmin(H)·(1 + p/(k·k_z)) for common gains (Table 1:
        1.125·k·λmin(H));
      - the z-loop's own rate min_i k_z,i / λmax(M_i) (20 / 3.98 = 5.0 1/s for the
        paper arm at Table 1's k_z), which is the slower one on the paper's graph.
    - A law with gains k only: k·λmin(H) (λmin(K^½ H K^½); min Re λ(KH) on a digraph).

    ``lyapunov=True``: for the laws with gains k (and p, k_z), the graph's slow mode is
    replaced by the rate the weighted Lyapunov function proves for ė = −GHe,
    λmin(½(PH + HᵀP))·min_i G_i/P_i with Qu's weights P
    (:func:`sync_env.agents.lyapunov.lyapunov_rate`): a lower bound, equal to the slow mode
    on an undirected graph with common gains. Other laws: None.
    """
    graphs = all_graphs(scenario)
    if hasattr(controller, "convergence_rate"):
        if lyapunov:
            return None
        return min(float(controller.convergence_rate(g.h_matrix)) for g in graphs)
    k = getattr(controller, "k", None)
    if k is None:
        return None
    gain = np.asarray(k, dtype=float)
    p, k_z = getattr(controller, "p", None), getattr(controller, "k_z", None)
    z_loop = np.inf
    if p is not None and k_z is not None:
        gain = gain + np.asarray(p, dtype=float) / np.asarray(k_z, dtype=float)
        heaviest = np.array([inertia_range(s)[1] for s in controller.specs])
        z_loop = float(np.min(np.asarray(k_z, dtype=float) / heaviest))
    mode = lyapunov_rate if lyapunov else slow_mode_rate
    slow = min(mode(g.h_matrix, gain) for g in graphs)
    return min(slow, z_loop)


def _worst_after(rollout: Rollout, t: float) -> float:
    return float(max_after(rollout.t, network(tracking_error(rollout)), t)[0])


def _sampling_ratio(controller: Any) -> float | None:
    """max_i dt·(k_z,i/λmin(M_i) + k_i·d_i) for laws with k and k_z (sync_env.agents.backstepping)."""
    if not (hasattr(controller, "k") and hasattr(controller, "k_z")):
        return None
    return float(np.max(sampling_ratio(controller.specs, controller.k, controller.k_z)))


def _short(message: str, limit: int = 240) -> str:
    return message if len(message) <= limit else message[: limit - 1] + "…"


def run_suite(
    suite: Suite,
    store: ResultStore,
    jobs: int = 1,
    progress: bool = True,
    executor: str = "process",
    address: str | None = None,
) -> tuple[dict[str, dict[str, Any]], int]:
    """Run every run of ``suite`` not yet in ``store``; return ({key: record}, runs done now).

    Runs that share their content (e.g. "delay = 0" and "ideal") are run once. With
    ``executor="ray"`` each run is a Ray task, on a local Ray instance (``jobs`` CPUs) or
    on the cluster at ``address``; records are saved by this process as tasks finish,
    so resume and records are the same as with processes.
    """
    unique: dict[str, RunSpec] = {}
    for spec in suite.runs():
        unique.setdefault(spec.key, spec)
    todo = [s for k, s in unique.items() if not store.has(k)]
    bar = _bar(len(unique), len(unique) - len(todo), progress)
    try:
        if executor == "ray" and todo:
            _run_on_ray(todo, store, bar, jobs, address)
        elif jobs <= 1 or len(todo) <= 1:
            for spec in todo:
                bar.set_postfix_str(
                    f"{spec.controller.name} · {spec.condition.name} · seed {spec.seed}", refresh=False
                )
                store.save(execute(spec))
                bar.update(1)
        else:
            _run_in_processes(todo, store, bar, jobs)
    finally:
        bar.close()
    return {k: store.load(k) for k in unique}, len(todo)


def _run_in_processes(todo: list[RunSpec], store: ResultStore, bar: Any, jobs: int) -> None:
    """Each run in a pool of ``jobs`` worker processes, each record saved here as it
    finishes. An interrupt (SIGINT, or SIGTERM turned into one) ends the workers at once,
    which fails the queued runs: what is saved stays, the rest is redone on resume.
    The workers ignore SIGINT (this process decides) and end with this process, however
    it ends (:func:`_worker_start`)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(
        jobs,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_start,
        initargs=(os.getpid(),),
    )
    futures = []
    try:
        futures = [pool.submit(execute, spec) for spec in todo]
        for fut in as_completed(futures):
            store.save(fut.result())
            bar.update(1)
    except BaseException:
        # ending the workers breaks the pool, which fails every queued run. Not cancelled
        # as well: Python 3.11's executor then fails a cancelled future and prints a
        # traceback (InvalidStateError) from its manager thread
        processes = list(getattr(pool, "_processes", {}).values())  # the runs under way
        for process in processes:
            process.terminate()
        if not processes:  # none started: nothing breaks the pool
            for fut in futures:
                fut.cancel()
        raise
    finally:
        pool.shutdown(wait=True)


PARENT_POLL_S = 1.0
"""How often a worker checks that the benchmark process is still there, s."""


def _worker_start(parent: int) -> None:
    """A worker process's set-up: ignore SIGINT (the benchmark process handles Ctrl-C
    and ends the workers), and end when that process is gone, even after a SIGKILL
    (Linux: the kernel's parent-death signal; elsewhere a thread polling the parent)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # it ended before the line above
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


RAY_CONNECT_TIMEOUT_S = 10.0
"""How long ``--address HOST:PORT`` may take to answer before the benchmark gives up, s."""


def _check_reachable(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """SuiteError unless something accepts a connection at Ray address ``HOST:PORT``
    (or ``ray://HOST:PORT``) within ``timeout_s``: ``ray.init`` would wait for minutes.
    Other forms ("auto", "local") are left to Ray."""
    bare = address.removeprefix("ray://")
    host, sep, port = bare.rpartition(":")
    if not sep or not port.isdigit():
        return
    try:
        with socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise SuiteError(
            f"nothing answers at the Ray address {address} within {timeout_s:g} s ({exc}): start the "
            "cluster there, fix --address, or leave it out to start a local Ray"
        ) from None


def _run_on_ray(todo: list[RunSpec], store: ResultStore, bar: Any, jobs: int, address: str | None) -> None:
    """Each run as a Ray task; each record saved here as its task finishes (in any order)."""
    import ray
    from sync_env.baselines.benchmark import reaper

    started = not ray.is_initialized()
    watcher = None
    if started:  # a local instance of ``jobs`` CPUs, or the cluster at ``address``
        if address is not None:
            _check_reachable(address)
        else:  # the local instance's processes end with this one, even after a SIGKILL
            watcher = reaper.start()
        local = {"num_cpus": jobs} if address is None else {}
        try:
            ray.init(address=address or "local", include_dashboard=False, log_to_driver=False, **local)
        except BaseException:
            reaper.stop(watcher)
            raise
    task = ray.remote(num_cpus=1)(execute)
    pending = {task.remote(spec): spec for spec in todo}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            pending.pop(done[0])
            store.save(ray.get(done[0]))
            bar.update(1)
    finally:
        for ref in pending:  # an interrupt: what is saved stays; the rest is redone on resume
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
            reaper.stop(watcher)


def _bar(total: int, done: int, enabled: bool) -> Any:
    return progress_bar(enabled, total=total, initial=done, unit="run", desc="benchmark", dynamic_ncols=True)
