"""Side-by-side timing of the advance kernel against another git revision's.

    python -m sync_env.baselines.kernel_bench [--rev main] [--repeats 7] [--budget 0.2]

Copies ``sync_env`` as of ``--rev`` into a temporary package (``sync_env_<rev>``),
then times, alternating the contenders in each repeat (``sync_env.baselines.bench.
time_alternating``) and printing medians:

- the bare advance kernel, one thread, 12,288 arms (4096 envs × 3), 1 substep:
  arm-steps/s of the old and the new serial kernel;
- the vector core's step (``SyncCore.step``) on ``paper`` and ``rl`` at B = 1, 64,
  1024, 4096, old and new, env-steps/s;
- one env on a ring of m = 10⁴ followers (``paper`` rates), old and new, agent-steps/s;
- ``rl`` with friction on and off (new), and the threaded kernel against the serial
  one at each B (new), the figures behind ``kernels.PARALLEL_MIN_ARM_STEPS``.

Timings are ratios on a shared machine: read the ratios, not the absolute rates.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from sync_env.baselines.bench import time_alternating

from sync_env import graph as graphs
from sync_env import kernels
from sync_env.core import SyncCore
from sync_env.perturbations import ViscousFriction
from sync_env.scenario import make_scenario


def import_revision(rev: str) -> Any:
    """``sync_env`` as of git revision ``rev``, imported as a separate package."""
    root = Path(subprocess.check_output(["git", "rev-parse", "--show-toplevel"], text=True).strip())
    name = "sync_env_" + re.sub(r"\W", "_", rev)
    target = Path(tempfile.mkdtemp(prefix="kernel_bench_"))
    files = subprocess.check_output(
        ["git", "-C", str(root), "ls-tree", "-r", "--name-only", rev, "sync_env"], text=True
    )
    for path in files.split():
        if not path.endswith(".py"):
            continue
        text = subprocess.check_output(["git", "-C", str(root), "show", f"{rev}:{path}"], text=True)
        text = re.sub(r"\bsync_env\b", name, text)
        out = target / name / Path(path).relative_to("sync_env")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    sys.path.insert(0, str(target))
    return importlib.import_module(name)


def _bare(k: Any, B: int, m: int, substeps: int, threaded: bool = False) -> Callable[[], Any]:
    rng = np.random.default_rng(0)
    q, qd, tau = (rng.uniform(-1, 1, (B, m, 2)) for _ in range(3))
    params = np.array([[1.0, 0.8, 1.0, 0.8, 9.81]] * m)[None]
    q_out, qd_out, applied = np.empty_like(q), np.empty_like(q), np.empty_like(q)
    clipped, diverged = np.empty((B, m), dtype=bool), np.empty(B, dtype=bool)
    fn = k.advance_two_link_threaded if threaded else k.advance_two_link
    inf = np.inf
    # the torque limit: per joint (2,) since the per-joint limits, one number before
    per_joint = "limit[0]" in inspect.getsource(k.advance_two_link.py_func)
    limit = np.full(2, inf) if per_joint else inf

    def call() -> None:
        fn(
            q, qd, tau, None, limit, params, 1e-3, substeps, inf, inf, q_out, qd_out, applied, clipped,
            diverged,
        )  # fmt: skip

    return call


def _stepper(core_cls: Any, scenario: Any, B: int) -> Callable[[], Any]:
    core = core_cls(scenario, B, backend="numba")
    core.reset(seed=0)
    rng = np.random.default_rng(B)
    pool = [rng.uniform(-10, 10, (B, core.m, core.n)) for _ in range(8)]
    state = {"i": 0}

    def step() -> None:
        res = core.step(pool[state["i"] % 8])
        state["i"] += 1
        if (res.terminated | res.truncated).any():
            core.reset(mask=res.terminated | res.truncated)

    return step


def _report(title: str, t: dict[str, Any], per_call: dict[str, float], unit: str) -> dict[str, float]:
    rates = {name: per_call[name] / float(np.median(t[name].wall)) for name in t}
    print(title)
    for name, rate in rates.items():
        print(f"  {name:32s} {rate / 1e6:10.3f} M {unit}")
    return rates


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rev", default="main")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--budget", type=float, default=0.2)
    parser.add_argument("--batches", type=int, nargs="*", default=[1, 64, 1024, 4096])
    args = parser.parse_args(argv)
    import numba

    old = import_revision(args.rev)
    old_core = importlib.import_module(old.__name__ + ".core")
    old_k, new_k = old.kernels.load(), kernels.load()
    assert old_k is not None and new_k is not None, "needs numba"
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    N = 4096 * 3
    t = time_alternating(
        {"old": _bare(old_k, 4096, 3, 1), "new": _bare(new_k, 4096, 3, 1)}, args.repeats, args.budget
    )
    r = _report(f"bare RK4 kernel, 1 thread, {N} arms, 1 substep", t, {"old": N, "new": N}, "arm-steps/s")
    print(f"  new / old {r['new'] / r['old']:.2f}x")
    numba.set_num_threads(threads)
    for preset in ("paper", "rl"):
        sc = make_scenario(preset)
        for B in args.batches:
            fns = {"old": _stepper(old_core.SyncCore, old.scenario.make_scenario(preset), B)}
            fns["new"] = _stepper(SyncCore, sc, B)
            t = time_alternating(fns, args.repeats, args.budget)
            r = _report(f"{preset} B={B} ({threads} threads)", t, {"old": B, "new": B}, "env-steps/s")
            print(f"  new / old {r['new'] / r['old']:.2f}x")
    ring_old = old.scenario.make_scenario("paper", graph=old.graph.ring(10_000), initial={"q": np.zeros(2)})
    ring_new = make_scenario("paper", graph=graphs.ring(10_000), initial={"q": np.zeros(2)})
    fns = {"old": _stepper(old_core.SyncCore, ring_old, 1), "new": _stepper(SyncCore, ring_new, 1)}
    t = time_alternating(fns, args.repeats, args.budget)
    r = _report("one env, ring, m = 10^4", t, {"old": 10_000, "new": 10_000}, "agent-steps/s")
    print(f"  new / old {r['new'] / r['old']:.2f}x")
    for B in args.batches:
        sc = make_scenario("rl")
        fr = make_scenario("rl", friction=ViscousFriction((0.5,)))
        t = time_alternating(
            {"off": _stepper(SyncCore, sc, B), "on": _stepper(SyncCore, fr, B)}, args.repeats, args.budget
        )
        r = _report(f"rl B={B}: friction", t, {"off": B, "on": B}, "env-steps/s")
        print(f"  off / on {r['off'] / r['on']:.2f}x")
    for B in args.batches:
        for substeps in (1, 10):
            fns = {"serial": _bare(new_k, B, 3, substeps), "threaded": _bare(new_k, B, 3, substeps, True)}
            t = time_alternating(fns, args.repeats, args.budget)
            n = B * 3 * substeps
            r = _report(
                f"B={B} substeps={substeps} ({threads} threads)",
                t,
                {"serial": n, "threaded": n},
                "arm-steps/s",
            )
            print(f"  threaded / serial {r['threaded'] / r['serial']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
