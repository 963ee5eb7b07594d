"""The worker threads that run env slices of a batch through a compiled kernel.

A kernel call on several threads hands each worker a slice and runs the first slice
itself. Waking a sleeping thread on another core is slow on virtual machines: a
no-op round trip through ``concurrent.futures`` measured 100 µs at 2 vCPUs, 40-90 µs
of it the wake-up, against a 1 ms step. So a worker that has finished a task waits for
the next one by spinning for :data:`SPIN_SECONDS` first, and the caller waits for the
workers the same way. The spin runs in compiled code that holds no GIL, reading a
sequence number with an acquire load; only then does the thread sleep on an event.
A spin is bounded and yields the core every few hundred reads, so on a machine where
another process holds the cores the pool costs at most that spin per call, and
:class:`sync_env.kernels.ThreadChoice` stops calling it where threads lose.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

SPIN_SECONDS = 0.0005
"""How long a thread waits by spinning before it sleeps: longer than the Python between
the kernels of a step (about 0.2 ms at 4096 envs), so a step's hand-offs find the
worker awake."""


class Spinner(NamedTuple):
    """The compiled waits (GIL-free) and how many flag loads a second they make."""

    spin: Callable[[Any, int, int], bool]
    """``spin(flag, value, loads)``: whether flag[0] ≥ value within that many loads."""
    post_then_spin: Callable[[Any, int, Any, int, int], bool]
    """``post_then_spin(posted, v, flag, value, loads)``: posted[0] = v (a release
    store, made after the GIL is let go, so the thread it wakes finds the GIL free),
    then :attr:`spin` on flag."""
    loads_per_s: float

    def loads(self) -> int:
        return int(SPIN_SECONDS * self.loads_per_s)


@functools.cache
def load_spinner() -> Spinner:
    """The compiled waits (:mod:`sync_env.spin_waits`; numba must be usable: the caller
    checks), with their read rate measured here."""
    from sync_env.spin_waits import post_then_spin, spin

    never = np.zeros(1, dtype=np.int64)
    post_then_spin(np.zeros(1, dtype=np.int64), 0, never, 1, 1)  # compile or load both
    loads, seconds = 100_000, []
    for _ in range(5):  # the fastest of five: a slow one was interrupted
        start = time.perf_counter()
        spin(never, 1, loads)
        seconds.append(time.perf_counter() - start)
    return Spinner(spin, post_then_spin, loads / max(min(seconds), 1e-9))


class _Signal:
    """A sequence number one thread advances and another waits for: by spinning on it
    first, then asleep on an event (set by a post while the waiter sleeps)."""

    __slots__ = ("event", "sleeping", "value")

    def __init__(self) -> None:
        self.value = np.zeros(1, dtype=np.int64)
        self.event = threading.Event()
        self.sleeping = False

    def post(self, value: int) -> None:
        self.value[0] = value
        self.wake()

    def wake(self) -> None:
        if self.sleeping:  # read after the post, under the GIL: a waiter sees one or the other
            self.event.set()

    def wait(self, value: int, spinner: Spinner | None, spun: bool = False) -> None:
        """Return once the number reaches ``value``; ``spun``: the caller has spun already."""
        if not spun and spinner is not None and spinner.spin(self.value, value, spinner.loads()):
            return
        self.sleeping = True
        while self.value[0] < value:
            # a post made without the GIL sets no event: its poster wakes the waiter after
            # (Pool.run, _Worker._loop); the timeout only guards against a missed wake
            self.event.wait(0.05)
            self.event.clear()
        self.sleeping = False


class _Worker:
    """One pool thread: runs the task posted with each new sequence number."""

    def __init__(self, spinner: Callable[[], Spinner | None]) -> None:
        self.spinner = spinner
        self.task: tuple[Callable[..., Any], tuple[Any, ...]] | None = None
        self.error: BaseException | None = None
        self.start, self.done = _Signal(), _Signal()
        self.ack = np.zeros(2, dtype=np.int64)  # [acknowledged, to acknowledge]: spin_waits.acknowledge
        self.seq = 0
        threading.Thread(target=self._loop, name="sync_env", daemon=True).start()

    def _loop(self) -> None:
        spinner, seq = self.spinner(), 1
        self.start.wait(seq, spinner)
        while True:
            fn, args = self.task  # type: ignore[misc]
            try:
                fn(*args)
            except BaseException as exc:  # re-raised in the caller
                self.error = exc
            if spinner is None or self.done.sleeping:  # a caller asleep is woken at once
                self.done.post(seq)
                self.start.wait(seq + 1, spinner)
            else:  # the caller finds the GIL free when it sees the post
                done, start = self.done.value, self.start.value
                started = spinner.post_then_spin(done, seq, start, seq + 1, spinner.loads())
                self.done.wake()
                if not started:
                    self.start.wait(seq + 1, spinner, spun=True)
            seq += 1


class Pool:
    """Worker threads that run slices of a batch through a kernel. ``spinner`` gives
    the compiled waits (:func:`load_spinner`), or None where numba is not to be used:
    threads then only sleep."""

    def __init__(self, spinner: Callable[[], Spinner | None]) -> None:
        self._spinner = spinner
        self._workers: list[_Worker] = []
        self._lock = threading.Lock()
        if hasattr(os, "register_at_fork"):  # a forked child has none of the parent's threads
            os.register_at_fork(after_in_child=self._forget)

    def _forget(self) -> None:
        self._workers = []
        self._lock = threading.Lock()

    def run(
        self,
        fn: Callable[..., Any],
        args: tuple[Any, ...],
        split: tuple[int | None, ...],
        parts: int,
        ack: int | None = None,
    ) -> None:
        """``fn(*args)`` as ``parts`` calls on consecutive slices of the envs, at once:
        an argument whose ``split`` entry is an axis of length B is sliced on it.

        ``ack``: the position of an argument ``fn`` passes to
        :func:`sync_env.spin_waits.acknowledge` before its work. Each worker gets its own there,
        and this thread waits (spinning, GIL-free) until every worker has acknowledged
        before it takes its own slice: the workers then take the GIL, to start, while no
        one holds it. Without it, a worker waits for the GIL this thread holds while it
        slices and calls, and a sleeping wait costs tens of µs to end on a VM."""
        B = args[0].shape[0]
        parts = min(parts, B)
        if parts < 2:
            fn(*args)
            return
        edges = [B * p // parts for p in range(parts + 1)]
        axes = (*split, *(None,) * (len(args) - len(split)))
        sliced = [
            axis is not None and isinstance(a, np.ndarray) and a.shape[axis] == B
            for a, axis in zip(args, axes, strict=True)
        ]
        cut = [(slice(None),) * axis if s else None for axis, s in zip(axes, sliced, strict=True)]

        def chunk(lo: int, hi: int) -> tuple[Any, ...]:
            return tuple(a if c is None else a[(*c, slice(lo, hi))] for a, c in zip(args, cut, strict=True))

        with self._lock:  # one batch on the workers at a time
            while len(self._workers) < parts - 1:
                self._workers.append(_Worker(self._spinner))
            workers = self._workers[: parts - 1]
            spinner = self._spinner()
            for p, worker in enumerate(workers, start=1):  # theirs first, to start sooner
                theirs = chunk(edges[p], edges[p + 1])
                worker.seq += 1
                if ack is not None:
                    worker.ack[1] = worker.seq
                    theirs = (*theirs[:ack], worker.ack, *theirs[ack + 1 :])
                worker.task, worker.error = (fn, theirs), None
                if ack is None or spinner is None:
                    worker.start.post(worker.seq)
                    continue
                # then a bounded wait for the start, without the GIL, so the worker finds it free
                if worker.start.sleeping:
                    worker.start.post(worker.seq)
                    acked = spinner.spin(worker.ack, worker.seq, spinner.loads())
                else:  # posted without the GIL too
                    start = worker.start.value
                    acked = spinner.post_then_spin(start, worker.seq, worker.ack, worker.seq, spinner.loads())
                if not acked:
                    worker.start.wake()  # it may have gone to sleep meanwhile
            mine = chunk(edges[0], edges[1])
            try:
                fn(*mine)  # this thread takes the first slice
            finally:
                for worker in workers:
                    worker.done.wait(worker.seq, spinner)
            for worker in workers:
                if worker.error is not None:
                    raise worker.error
