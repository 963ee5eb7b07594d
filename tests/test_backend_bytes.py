"""Both backends give the same bytes, not only the same values: a run without numba
(NUMBA_DISABLE_JIT=1, or numba not installed) writes the observations the compiled
kernels write, down to the sign of zero."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sync_env import kernels

PROGRAM = """
import sys, numpy as np, sync_env
env = sync_env.SyncVectorEnv("rl", num_envs=2)
obs, _ = env.reset(seed=0)
rng = np.random.default_rng(0)
out = [obs.copy()]
for _ in range(5):
    out.append(env.step(rng.uniform(-5, 5, (2, 3, 2)))[0].copy())
np.save(sys.argv[1], np.stack(out))
print(env.core.backend)
"""


def _observations(tmp_path: Path, name: str, **env: str) -> np.ndarray:
    path = tmp_path / f"{name}.npy"
    environ = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "SYNC_ENV_"))}
    out = subprocess.run(
        [sys.executable, "-c", PROGRAM, str(path)],
        env={**environ, **env},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    return np.load(path)


@pytest.mark.slow
@pytest.mark.needs_jit
def test_the_numpy_backend_writes_the_compiled_kernels_bytes(tmp_path: Path) -> None:
    assert kernels.jit_unavailable_reason() is None
    compiled = _observations(tmp_path, "numba")
    plain = _observations(tmp_path, "numpy", NUMBA_DISABLE_JIT="1")
    np.testing.assert_array_equal(compiled, plain)  # the values agree already
    assert compiled.tobytes() == plain.tobytes()
