"""The compiled-code cache heals and numba's environment is named, not a traceback
(sync_env.jit_cache). Each case runs in a fresh interpreter: numba reads its
variables once, at import."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sync_env import jit_cache, kernels

PROGRAM = """
from sync_env.kernels import compiler
compile_fn, status = compiler()
def twice(x):
    return 2.0 * x + 1.0
print(compile_fn(twice)(3.0), status["cache"])
"""

STEP = """
import numpy as np, sync_env
env = sync_env.SyncVectorEnv("paper", num_envs=2)
env.reset(seed=0)
env.step(np.zeros((2, 3, 2)))
print(env.core.backend)
"""


def _python(code: str, cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    environ = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "SYNC_ENV_"))}
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        env={**environ, **env},
        capture_output=True,
        text=True,
        timeout=300,
    )


needs_numba = pytest.mark.skipif(
    kernels.jit_unavailable_reason() is not None, reason="numba is not usable here"
)


@needs_numba
@pytest.mark.parametrize(
    ("damage", "error"),
    [
        ("nbi", "EOFError"),  # an index cut short (killed while writing it)
        ("nbi-data", "UnpicklingError"),  # an index whose version is whole but not its table
        ("nbc", "UnpicklingError"),  # a data file cut short
        ("garbage", "UnpicklingError"),  # a data file of random bytes
    ],
)
def test_a_corrupt_cache_entry_is_removed_and_recompiled_with_one_line(
    tmp_path: Path, damage: str, error: str
) -> None:
    cache = tmp_path / "cache"
    (tmp_path / "prog.py").write_text(PROGRAM)
    run = lambda: _python("import prog", tmp_path, NUMBA_CACHE_DIR=str(cache))  # noqa: E731
    first = run()
    assert first.returncode == 0 and first.stdout.split() == ["7.0", "disk"], first.stderr
    (index,) = cache.rglob("*.nbi")
    (data,) = cache.rglob("*.nbc")
    if damage == "nbi":
        index.write_bytes(b"")
    elif damage == "nbi-data":
        index.write_bytes(index.read_bytes()[:20])
    elif damage == "nbc":
        data.write_bytes(data.read_bytes()[:100])
    else:
        data.write_bytes(os.urandom(3000))
    healed = run()
    assert healed.returncode == 0 and healed.stdout.split() == ["7.0", "disk"], healed.stderr
    lines = healed.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and "prog.twice" in lines[0]
        and error in lines[0]
        and "compiling it again" in lines[0]
    )
    again = run()  # the fresh entry was saved and loads without a word
    assert again.returncode == 0 and again.stderr == "" and again.stdout.split() == ["7.0", "disk"]


@pytest.mark.parametrize(
    ("variable", "value"),
    [
        ("NUMBA_NUM_THREADS", "0"),
        ("NUMBA_NUM_THREADS", "-3"),
        ("NUMBA_NUM_THREADS", "four"),
        ("NUMBA_THREADING_LAYER", "nonsense"),
    ],
)
def test_a_bad_numba_variable_is_one_line_naming_it_and_numpy_runs(
    tmp_path: Path, variable: str, value: str
) -> None:
    out = _python(STEP, tmp_path, **{variable: value})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["numpy"]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and variable in lines[0] and repr(value) in lines[0]


@needs_numba
def test_an_unparseable_numba_setting_is_one_line_and_numba_keeps_its_default(tmp_path: Path) -> None:
    out = _python(STEP, tmp_path, NUMBA_OPT="x")
    assert out.returncode == 0 and out.stdout.split() == ["numba"], out.stderr
    compiling = kernels.COMPILING.split("(")[0]  # the first compile's own notice
    lines = [line for line in out.stderr.strip().splitlines() if not line.startswith(compiling)]
    assert len(lines) == 1 and "NUMBA_OPT='x'" in lines[0]


def test_environment_problem_names_the_variable() -> None:
    assert jit_cache.environment_problem({}) is None
    assert jit_cache.environment_problem({"NUMBA_NUM_THREADS": "2", "NUMBA_THREADING_LAYER": "omp"}) is None
    assert "NUMBA_NUM_THREADS" in str(jit_cache.environment_problem({"NUMBA_NUM_THREADS": "1.5"}))
    assert "NUMBA_THREADING_LAYER" in str(jit_cache.environment_problem({"NUMBA_THREADING_LAYER": "x"}))


CLOSURE = """
import numba
from numba.core import event
from sync_env.kernels import compiler

compiled = []


class Count(event.Listener):
    def on_start(self, ev):
        compiled.append(getattr(ev.data.get("dispatcher"), "py_func", None))

    def on_end(self, ev):
        pass


event.register("numba:compile", Count())
compile_fn, status = compiler()
law = numba.njit(lambda x: 3.0 * x)  # a dispatcher in the closure, as the agents' arm loops hold


def make(law, offset):
    def loop(x):
        return law(x) + offset

    return loop


print(compile_fn(make(law, 1.0))(2.0), compile_fn(make(law, 2.0))(2.0), len(compiled), status["cache"])
"""


@needs_numba
def test_a_closure_over_a_compiled_law_loads_from_the_cache_in_the_next_process(tmp_path: Path) -> None:
    """REGRESSION: numba's index key pickles a closure's cells, and a dispatcher's pickle
    carries a random per-process id: every run compiled the agents' arm loops again (3 s
    a command) and wrote one more data file. Two closures that differ only in a cell
    still get two entries."""
    cache = tmp_path / "cache"
    (tmp_path / "closure_prog.py").write_text(CLOSURE)
    run = lambda: _python("import closure_prog", tmp_path, NUMBA_CACHE_DIR=str(cache))  # noqa: E731
    first = run()
    assert first.returncode == 0, first.stderr
    values, compiles, status = first.stdout.split()[:2], int(first.stdout.split()[2]), first.stdout.split()[3]
    assert values == ["7.0", "8.0"] and compiles >= 2 and status == "disk"
    files = sorted(p.name for p in cache.rglob("*.nb*"))
    second = run()
    assert second.returncode == 0 and second.stdout.split() == ["7.0", "8.0", "0", "disk"], second.stdout
    assert sorted(p.name for p in cache.rglob("*.nb*")) == files  # nothing new written
