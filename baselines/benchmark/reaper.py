"""End a local Ray instance's processes when the benchmark process ends, even by SIGKILL.

``ray.init()`` starts its head (GCS server, raylet, the raylet's agents and workers) as
descendants of the calling process. When that process is killed, Ray's own processes notice
only after their heartbeat timeouts, and some of its agents were measured alive 30 s later.

:func:`start` launches a small watcher process in its own session. While the benchmark
process lives, the watcher records its descendants started after it every :data:`POLL_S` seconds (pid and
start time, so that a reused pid is never taken for one of them). The benchmark process holds
the write end of a pipe to the watcher's stdin; the kernel closes it however the process ends,
and at that end of file the watcher terminates what it recorded (SIGTERM, then SIGKILL after
:data:`GRACE_S`) and exits. Linux only (it reads ``/proc``); elsewhere :func:`start` returns None.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

POLL_S = 0.25
"""How often the watcher records the benchmark process's descendants, s."""

GRACE_S = 2.0
"""How long a recorded process has to end after SIGTERM before SIGKILL, s."""

Process = tuple[int, int]  # (pid, start time in clock ticks since boot)


READY_TIMEOUT_S = 30.0
"""How long :func:`start` waits for the watcher's first record of the descendants, s."""


def start() -> subprocess.Popen[bytes] | None:
    """Start the watcher of this process's descendants (None where ``/proc`` is missing) and
    return once it watches: what this process starts from then on is recorded within
    :data:`POLL_S`. Keep the handle; :func:`stop` ends the watcher after a clean shutdown."""
    if not Path("/proc/self/stat").is_file():
        return None
    watcher = subprocess.Popen(  # this file as a script: the standard library only, a fast start
        [sys.executable, "-I", "-S", str(Path(__file__).resolve()), str(os.getpid())],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        start_new_session=True,  # a Ctrl-C to the terminal's group must not end it first
    )
    assert watcher.stdout is not None
    ready, _, _ = select.select([watcher.stdout], [], [], READY_TIMEOUT_S)
    if not ready or watcher.stdout.readline() != b"watching\n":
        stop(watcher, timeout_s=1.0)
        raise RuntimeError(f"the Ray process watcher did not start within {READY_TIMEOUT_S:g} s")
    return watcher


def stop(watcher: subprocess.Popen[bytes] | None, timeout_s: float = 10.0) -> None:
    """Close the watcher's pipe (it then ends whatever of Ray is left) and wait for it."""
    if watcher is None:
        return
    if watcher.stdin is not None:
        watcher.stdin.close()
    try:
        watcher.wait(timeout_s)
    except subprocess.TimeoutExpired:
        watcher.kill()
        watcher.wait()
    if watcher.stdout is not None:
        watcher.stdout.close()


def _stat(pid: int) -> tuple[int, int] | None:
    """(parent pid, start time) of ``pid`` from /proc, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # the name may hold spaces and parentheses
    return int(fields[1]), int(fields[19])


def descendants(root: int) -> set[Process]:
    """Every live descendant of ``root``, as (pid, start time)."""
    children: dict[int, list[Process]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None:
                children.setdefault(st[0], []).append((int(entry), st[1]))
    found: set[Process] = set()
    stack = [root]
    while stack:
        for proc in children.get(stack.pop(), []):
            if proc not in found:
                found.add(proc)
                stack.append(proc[0])
    return found


def _alive(proc: Process) -> bool:
    st = _stat(proc[0])
    return st is not None and st[1] == proc[1]


def end(processes: set[Process], grace_s: float = GRACE_S) -> None:
    """SIGTERM each recorded process still alive (same pid and start time), SIGKILL the rest
    after ``grace_s``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        live = [p for p in processes if _alive(p)]
        for pid, _ in live:
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        deadline = time.monotonic() + grace_s
        while live and time.monotonic() < deadline:
            time.sleep(0.05)
            live = [p for p in live if _alive(p)]
        if not live:
            return


def watch(parent: int) -> None:
    """The watcher's loop: record ``parent``'s descendants until stdin ends, then end them."""
    closed = threading.Event()

    def wait_for_eof() -> None:
        sys.stdin.buffer.read()
        closed.set()

    threading.Thread(target=wait_for_eof, daemon=True).start()
    me = os.getpid()
    born = _stat(me)
    after = born[1] if born else 0  # only what started after the watcher: Ray's, not older children
    seen: set[Process] = set()
    told = False
    while not closed.is_set():
        seen |= {p for p in descendants(parent) if p[0] != me and p[1] >= after}
        if not told:  # the parent waits for this line: from now on what it starts is seen
            sys.stdout.buffer.write(b"watching\n")
            sys.stdout.buffer.flush()
            told = True
        closed.wait(POLL_S)
    # what was started from a recorded process after the last poll is reparented now: take
    # the recorded ones' current descendants too
    for proc in list(seen):
        if _alive(proc):
            seen |= descendants(proc[0])
    end(seen)


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watch(int(sys.argv[1]))
