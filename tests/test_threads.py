"""Threads that never lose: :class:`sync_env.kernels.ThreadChoice` runs whichever build
has lately been faster on a workload, re-timing the other rarely."""

from __future__ import annotations

import warnings
from collections import Counter

import numpy as np
import pytest

from sync_env import kernels, thread_pool


class _Clock:
    """A fake perf_counter that the fake builds below advance."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> _Clock:
    clock = _Clock()
    monkeypatch.setattr(kernels.time, "perf_counter", clock)
    monkeypatch.setattr(kernels.Kernels, "threads", staticmethod(lambda: 2))
    return clock


def _choice(clock: _Clock, cost: dict[str, float]) -> tuple[kernels.ThreadChoice, Counter[str]]:
    """A ThreadChoice over two fake builds whose calls take cost["serial"] and
    cost["threaded"] seconds of the fake clock (read at each call, so a test can change them)."""
    calls: Counter[str] = Counter()

    def build(name: str):  # type: ignore[no-untyped-def]
        def fn(x: np.ndarray) -> str:
            calls[name] += 1
            clock.now += cost[name]
            return name

        return fn

    choice = kernels.ThreadChoice(build("serial"), (0,))
    choice.threaded = build("threaded")  # type: ignore[method-assign]
    return choice, calls


def test_serial_alone_with_one_thread(monkeypatch: pytest.MonkeyPatch, clock: _Clock) -> None:
    monkeypatch.setattr(kernels.Kernels, "threads", staticmethod(lambda: 1))
    choice, calls = _choice(clock, {"serial": 1.0, "threaded": 0.1})
    for _ in range(100):
        choice(np.zeros(3))
    assert calls == Counter(serial=100)


def test_threads_only_after_the_serial_build_has_run_a_while(clock: _Clock) -> None:
    cost = {"serial": 0.01, "threaded": 0.005}
    choice, calls = _choice(clock, cost)
    x = np.zeros(3)
    n = int(kernels.THREADS_AFTER / cost["serial"])
    for _ in range(n - 1):
        choice(x)
    assert calls == Counter(serial=n - 1)
    for _ in range(1000):
        choice(x)
    assert calls["threaded"] > 900  # it settled on the faster build


@pytest.mark.parametrize("slowdown", [1.2, 13.0])
def test_a_slower_threaded_build_costs_at_most_a_few_percent(clock: _Clock, slowdown: float) -> None:
    """Another process holds a core: threads are slower; the choice runs serial and
    pays for its re-timing at most about EXPLORE_COST of the time."""
    cost = {"serial": 0.01, "threaded": 0.01 * slowdown}
    choice, calls = _choice(clock, cost)
    x = np.zeros(3)
    while calls["threaded"] == 0 or sum(calls.values()) < 500:  # past the first comparison
        choice(x)
    start, before = clock.now, sum(calls.values())
    for _ in range(20_000):
        choice(x)
    spent = (clock.now - start) / (sum(calls.values()) - before)
    assert spent <= cost["serial"] * (1 + 1.5 * kernels.EXPLORE_COST)


def test_it_follows_a_change_of_load(clock: _Clock) -> None:
    cost = {"serial": 0.01, "threaded": 0.006}
    choice, calls = _choice(clock, cost)
    x = np.zeros(3)
    for _ in range(1000):
        choice(x)
    cost["threaded"] = 0.1  # a busy machine
    calls.clear()
    for _ in range(5000):
        choice(x)
    late = Counter()
    for _ in range(2000):
        late[choice(x)] += 1
    assert late["serial"] > 1900
    cost["threaded"] = 0.006  # idle again
    for _ in range(20_000):
        choice(x)
    late.clear()
    for _ in range(2000):
        late[choice(x)] += 1
    assert late["threaded"] > 1900


def test_workloads_are_timed_apart(clock: _Clock) -> None:
    """Shapes differ: a small batch may run serial while a large one runs threaded."""
    choice, _ = _choice(clock, {"serial": 0.01, "threaded": 0.005})
    for _ in range(1000):
        choice(np.zeros(3))
    assert set(choice._stats) == {(3,)}
    choice(np.zeros(4))
    assert set(choice._stats) == {(3,), (4,)}


def test_threaded_calls_give_the_serial_bits_and_survive_a_fork() -> None:
    """Slices of the batch on a pool of threads, and the pool in a forked child."""
    import multiprocessing

    calls: list[tuple[int, int]] = []

    def kernel(x: np.ndarray, shared: np.ndarray, out: np.ndarray) -> None:
        calls.append(x.shape)
        out[:] = x * shared[0] + 1.0

    x, shared = np.arange(10.0).reshape(5, 2), np.array([[3.0, 3.0]])
    out = np.empty_like(x)
    kernels._POOL.run(kernel, (x, shared, out), (0, 0, 0), parts=2)
    np.testing.assert_array_equal(out, x * 3.0 + 1.0)
    assert sorted(calls) == [(2, 2), (3, 2)]  # the shared row passed whole, envs split
    context = multiprocessing.get_context("fork")
    with warnings.catch_warnings():  # Python >= 3.12 warns on forking a process with threads
        warnings.simplefilter("ignore", DeprecationWarning)
        with context.Pool(1) as pool:
            assert pool.apply(_threaded_sum_in_child, ()) == 2.0 * 7


def test_an_output_split_on_its_second_axis_is_written_through_a_contiguous_scratch() -> None:
    """The reward kernel's (3, B, m) output: env slices are not contiguous; the kernel
    writes a contiguous scratch, copied into its slice."""
    seen: list[bool] = []

    def kernel(x: np.ndarray, out: np.ndarray) -> None:
        seen.append(out.flags.c_contiguous)
        out[:] = x[None] * np.arange(1.0, 4.0)[:, None, None]

    x, out = np.arange(10.0).reshape(5, 2), np.zeros((3, 5, 2))
    kernels._POOL.run(kernels._through_contiguous_out(kernel), (x, out), (0, 1), parts=2)
    np.testing.assert_array_equal(out, x[None] * np.arange(1.0, 4.0)[:, None, None])
    assert seen == [True, True]


def _threaded_sum_in_child() -> float:
    def kernel(x: np.ndarray, out: np.ndarray) -> None:
        out[:] = 2.0 * x

    x, out = np.ones(7), np.empty(7)
    kernels._POOL.run(kernel, (x, out), (0, 0), parts=2)
    return float(out.sum())


def test_a_worker_error_reaches_the_caller_and_the_pool_goes_on() -> None:
    def kernel(x: np.ndarray, out: np.ndarray) -> None:
        if x[0] >= 3:  # the worker's slice
            raise ValueError("bad slice")
        out[:] = x

    x, out = np.arange(6.0), np.zeros(6)
    with pytest.raises(ValueError, match="bad slice"):
        kernels._POOL.run(kernel, (x, out), (0, 0), parts=2)
    kernels._POOL.run(lambda x, out: out.__setitem__(slice(None), 2 * x), (x, out), (0, 0), parts=2)
    np.testing.assert_array_equal(out, 2 * x)


@pytest.mark.skipif(kernels.jit_unavailable_reason() is not None, reason="numba is not available")
@pytest.mark.parametrize("pause", [0.0, 3 * thread_pool.SPIN_SECONDS])
def test_acknowledged_calls_after_a_spin_or_a_sleep(pause: float) -> None:
    """A kernel that acknowledges its start (the step chain's protocol) runs its slices
    whether the worker is still spinning for work or has gone to sleep."""
    import time

    import numba

    spinner = thread_pool.load_spinner() if kernels.jit_unavailable_reason() is None else None
    assert spinner is not None and spinner.loads() > 0
    from sync_env.spin_waits import acknowledge

    @numba.njit(nogil=True)
    def kernel(x, ack, out):  # type: ignore[no-untyped-def]
        acknowledge(ack)
        for i in range(x.shape[0]):
            out[i] = 3.0 * x[i]

    x = np.arange(101.0)
    for k in range(20):
        out, ack = np.zeros(101), np.zeros(2, dtype=np.int64)
        time.sleep(pause)
        kernels._POOL.run(kernel, (x + k, ack, out), (0, None, 0), parts=2, ack=1)
        np.testing.assert_array_equal(out, 3.0 * (x + k))
    assert kernels._POOL._workers[0].ack[0] == kernels._POOL._workers[0].ack[1]  # the worker acknowledged


def test_a_caller_that_went_to_sleep_is_woken_when_the_worker_finishes() -> None:
    """The worker's slice outlasts the caller's spin: the caller sleeps and is woken by
    the worker's post, not by its sleep's timeout."""
    import time

    def kernel(x: np.ndarray, out: np.ndarray) -> None:
        if x[0] >= 3:  # the worker's slice
            time.sleep(4 * thread_pool.SPIN_SECONDS)
        out[:] = x

    x, out = np.arange(6.0), np.zeros(6)
    took = []
    for _ in range(5):
        start = time.perf_counter()
        kernels._POOL.run(kernel, (x, out), (0, 0), parts=2)
        took.append(time.perf_counter() - start)
    np.testing.assert_array_equal(out, x)
    assert min(took) < 4 * thread_pool.SPIN_SECONDS + 0.02  # the poll timeout is 50 ms
