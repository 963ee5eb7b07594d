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
- ``rl`` with friction on and off (new), and the threaded call (slices on numba's
  thread count) against the serial one at each B (new), the figures behind
  ``kernels.PARALLEL_MIN_ARM_STEPS``.

It also holds the independent C reference kernel that ``sync-env bench`` measures the
kernel against (:func:`reference_kernel`).

Timings are ratios on a shared machine: read the ratios, not the absolute rates.
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import importlib
import inspect
import re
import shutil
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


# ----------------------------------------------------------------------------- reference
# An independent kernel to measure ours against: the textbook two-link arm (point masses
# at the link ends, angles from the horizontal) and the classical RK4, written straight
# in C, compiled by the system's C compiler with -O3 -march=native -ffast-math, the
# arms as a structure of arrays in one vectorised loop, sin and cos from glibc's vector
# math library (libmvec). It shares no code with sync_env; tests/test_bench.py checks
# that it agrees with ours to 1e-13 after one step.

REFERENCE_C = r"""
#include <math.h>
#include <stddef.h>
static inline void accel(double q1, double q2, double v1, double v2, double t1, double t2,
                         double m1, double m2, double l1, double l2, double g,
                         double *a1, double *a2) {
    double c2 = cos(q2), s2 = sin(q2);
    double M11 = (m1 + m2) * l1 * l1 + m2 * l2 * l2 + 2.0 * m2 * l1 * l2 * c2;
    double M12 = m2 * l2 * l2 + m2 * l1 * l2 * c2;
    double M22 = m2 * l2 * l2;
    double h = -m2 * l1 * l2 * s2;
    double g2 = m2 * g * l2 * cos(q1 + q2);
    double g1 = (m1 + m2) * g * l1 * cos(q1) + g2;
    double r1 = t1 - (h * v2 * v1 + h * (v1 + v2) * v2) - g1;
    double r2 = t2 + h * v1 * v1 - g2;
    double det = M11 * M22 - M12 * M12;
    *a1 = (M22 * r1 - M12 * r2) / det;
    *a2 = (M11 * r2 - M12 * r1) / det;
}
void rk4(long n, double *restrict q1, double *restrict q2, double *restrict v1, double *restrict v2,
         const double *restrict t1, const double *restrict t2, const double *restrict m1,
         const double *restrict m2, const double *restrict l1, const double *restrict l2,
         const double *restrict g, double h, int substeps) {
    for (int s = 0; s < substeps; s++) {
        #pragma omp simd
        for (long i = 0; i < n; i++) {
            double x1 = q1[i], x2 = q2[i], y1 = v1[i], y2 = v2[i];
            double a1, a2, b1, b2, c1, c2, d1, d2;
            accel(x1, x2, y1, y2, t1[i], t2[i], m1[i], m2[i], l1[i], l2[i], g[i], &a1, &a2);
            double p1 = y1 + 0.5 * h * a1, p2 = y2 + 0.5 * h * a2;
            accel(x1 + 0.5 * h * y1, x2 + 0.5 * h * y2, p1, p2, t1[i], t2[i], m1[i], m2[i], l1[i], l2[i],
                  g[i], &b1, &b2);
            double r1 = y1 + 0.5 * h * b1, r2 = y2 + 0.5 * h * b2;
            accel(x1 + 0.5 * h * p1, x2 + 0.5 * h * p2, r1, r2, t1[i], t2[i], m1[i], m2[i], l1[i], l2[i],
                  g[i], &c1, &c2);
            double u1 = y1 + h * c1, u2 = y2 + h * c2;
            accel(x1 + h * r1, x2 + h * r2, u1, u2, t1[i], t2[i], m1[i], m2[i], l1[i], l2[i], g[i], &d1, &d2);
            q1[i] = x1 + h / 6.0 * (y1 + 2.0 * p1 + 2.0 * r1 + u1);
            q2[i] = x2 + h / 6.0 * (y2 + 2.0 * p2 + 2.0 * r2 + u2);
            v1[i] = y1 + h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1);
            v2[i] = y2 + h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2);
        }
    }
}
"""

# -fno-builtin-sin/cos: otherwise GCC fuses sin and cos of one angle into a scalar
# sincos call and the loop does not vectorise; -fopenmp: glibc declares its vector
# sin and cos only under OpenMP (the loop itself runs on one thread)
REFERENCE_FLAGS = ("-O3", "-march=native", "-ffast-math", "-fopenmp", "-fno-builtin-sin", "-fno-builtin-cos")


@functools.cache
def reference_library(vector_bits: int) -> ctypes.CDLL | str:
    """The reference kernel compiled for ``vector_bits``-bit vectors (256 or 512), or
    why it cannot be (no C compiler, no libmvec, ...)."""
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return "no C compiler (cc) on PATH"
    folder = Path(tempfile.mkdtemp(prefix="sync_env_reference_"))
    source, library = folder / "reference.c", folder / f"reference{vector_bits}.so"
    objects = folder / f"reference{vector_bits}.o"
    source.write_text(REFERENCE_C)
    # compiled with -ffast-math but linked without it: linking a library with -ffast-math
    # adds crtfastmath, whose load sets flush-to-zero for the whole process (every later
    # float in this interpreter, numpy's and hypothesis's subnormals included)
    compile_cmd = [
        cc,
        *REFERENCE_FLAGS,
        f"-mprefer-vector-width={vector_bits}",
        "-fPIC",
        "-c",
        "-o",
        str(objects),
        str(source),
    ]
    link_cmd = [cc, "-shared", "-fopenmp", "-o", str(library), str(objects), "-lmvec", "-lm"]
    for command in (compile_cmd, link_cmd):
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            return f"{Path(cc).name} failed: {(done.stderr.strip().splitlines() or ['?'])[-1]}"
    lib = ctypes.CDLL(str(library))
    lib.rk4.restype = None
    return lib


def reference_kernel(
    q: np.ndarray,
    qd: np.ndarray,
    tau: np.ndarray,
    params: np.ndarray,
    h: float,
    substeps: int,
    vector_bits: int = 512,
) -> tuple[Callable[[], None], list[np.ndarray]] | str:
    """(a call that advances copies of the arms q, q̇, τ (B, m, 2) with params (m, 5) or
    (B, m, 5) by ``substeps`` RK4 steps of h s in place, those copies [q1, q2, q̇1, q̇2]
    (B·m,) each), or why the reference is unavailable."""
    lib = reference_library(vector_bits)
    if isinstance(lib, str):
        return lib
    n = q.shape[0] * q.shape[1]
    flat = [np.ascontiguousarray(a[..., c], dtype=np.float64).ravel() for a in (q, qd) for c in (0, 1)]
    state = [flat[0], flat[1], flat[2], flat[3]]
    torque = [np.ascontiguousarray(tau[..., c], dtype=np.float64).ravel() for c in (0, 1)]
    p = np.broadcast_to(params, (*q.shape[:2], 5))
    plant = [np.ascontiguousarray(p[..., c], dtype=np.float64).ravel() for c in range(5)]
    ptr = ctypes.POINTER(ctypes.c_double)
    args = [ctypes.c_long(n), *(a.ctypes.data_as(ptr) for a in (*state, *torque, *plant))]
    args += [ctypes.c_double(h), ctypes.c_int(substeps)]
    keep = (state, torque, plant)  # the arrays must outlive the pointers

    def run() -> None:
        lib.rk4(*args)
        assert keep

    return run, state


def _bare(k: Any, B: int, m: int, substeps: int, threaded: bool = False) -> Callable[[], Any]:
    rng = np.random.default_rng(0)
    q, qd, tau = (rng.uniform(-1, 1, (B, m, 2)) for _ in range(3))
    params = np.array([[1.0, 0.8, 1.0, 0.8, 9.81]] * m)[None]
    q_out, qd_out, applied = np.empty_like(q), np.empty_like(q), np.empty_like(q)
    clipped, diverged = np.empty((B, m), dtype=bool), np.empty(B, dtype=bool)
    # the threaded call forced (advance_two_link_threaded itself chooses per call)
    fn = k.advance_two_link_threaded.threaded if threaded else k.advance_two_link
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
