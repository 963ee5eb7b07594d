"""What a first use says: the numpy fallback names itself once, and the first compile
prints one line (both through the ``sync_env`` logger, never as warnings)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sync_env import SyncCore, kernels, make_scenario


def _notices(caplog: pytest.LogCaptureFixture, text: str) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name == "sync_env" and text in r.getMessage()]


def test_missing_numba_says_once_that_numpy_is_the_slow_fallback(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.delenv(kernels.DISABLE_ENV, raising=False)
    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba now raises ImportError
    monkeypatch.setattr(kernels, "_noticed", set())
    caplog.set_level(logging.WARNING, logger="sync_env")
    cores = [SyncCore(make_scenario("rl", horizon=0.05), backend="auto") for _ in range(2)]
    assert [c.backend for c in cores] == ["numpy", "numpy"]
    cores[0].reset(seed=0)
    cores[0].step(np.zeros((1, cores[0].m, cores[0].n)))  # works, on numpy
    (record,) = _notices(caplog, "slow fallback")
    assert record.levelno == logging.WARNING
    assert "pip install numba" in record.getMessage()


def test_a_chosen_numpy_backend_says_nothing(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(kernels, "_noticed", set())
    caplog.set_level(logging.WARNING, logger="sync_env")
    SyncCore(make_scenario("rl"), backend="numpy")
    monkeypatch.setenv(kernels.DISABLE_ENV, "1")
    SyncCore(make_scenario("rl"))
    assert not _notices(caplog, "sync-env")


_COMPILE_RL = """
import numpy as np
from sync_env import SyncCore, make_scenario
core = SyncCore(make_scenario("rl"))
core.reset(seed=0)
core.step(np.zeros((1, core.m, core.n)))
assert core.backend == "numba"
"""


@pytest.mark.needs_jit
def test_the_first_compile_prints_one_line_and_a_cached_run_none(tmp_path: Path) -> None:
    """A cold compile of the rl kernels (observations, features, advance, rewards),
    under -W error: no numba warning either (a CI with an empty cache compiles them)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}

    def stderr() -> list[str]:
        run = subprocess.run(
            [sys.executable, "-W", "error", "-c", _COMPILE_RL], env=env, capture_output=True, text=True
        )
        assert run.returncode == 0, run.stderr
        return [line for line in run.stderr.splitlines() if line.startswith("sync-env:")]

    (line,) = stderr()  # four kernels compile, one line
    assert line.startswith("sync-env: compiling the numba kernels") and "cached on disk" in line
    assert stderr() == []  # loaded from the disk cache: nothing to say
