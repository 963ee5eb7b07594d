"""Signals at random instants never lose finished work (train and benchmark).

Each try starts a small run in this process and sends SIGINT or SIGTERM to it from a
timer thread after a random delay, so the signal lands anywhere: while the env is
built, during a rollout, inside a checkpoint write, during the final save, or after
the run ended. Afterwards every checkpoint folder is complete (or absent), every run
record loads, the command exited with 0 or 130 without a traceback, and the same
command (train: ``--resume``) finishes the run.
"""

from __future__ import annotations

import json
import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import sync_env.baselines.benchmark as benchmark
import sync_env.baselines.train as train_mod
from sync_env.baselines.benchmark import load_suite

TRIES = 30
SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signal_after(delay_s: float, signum: int, interrupt: bool) -> Iterator[None]:
    """Send ``signum`` to this process after ``delay_s``. Where the command has no
    handler of its own, SIGINT raises KeyboardInterrupt as Python's default handler does
    (if ``interrupt``) and SIGTERM, which would end the process, is absorbed; a signal
    that arrives after the block (the command had returned) is absorbed too."""
    inside = [True]

    def default(signum: int, frame: object) -> None:
        if interrupt and inside[0] and signum == signal.SIGINT:
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, default) for s in SIGNALS}
    timer = threading.Timer(delay_s, os.kill, (os.getpid(), signum))
    timer.start()
    try:
        yield
    finally:
        inside[0] = False
        timer.cancel()
        timer.join()
        for s, handler in previous.items():
            signal.signal(s, handler)


def _complete(folder: Path) -> bool:
    return all((folder / name).is_file() for name in ("model.zip", "vecnormalize.pkl", "model.json"))


def _tries(seed: int, earliest_s: float, latest_s: float) -> Iterator[tuple[int, float, int]]:
    """(try, delay in s uniform in [earliest_s, latest_s], signal), SIGINT and SIGTERM in turn."""
    rng = np.random.default_rng(seed)
    for k in range(TRIES):
        yield k, float(rng.uniform(earliest_s, latest_s)), SIGNALS[k % 2]


@pytest.mark.slow
def test_training_survives_signals_at_random_instants(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    small = ["--total-timesteps", "1000", "--checkpoint-every", "50", "--num-envs", "1", "--n-steps", "25",
             "--batch-size", "25", "--n-epochs", "1", "--net-arch", "8"]  # fmt: skip
    # one uninterrupted run first: torch imports parts of itself lazily, and a signal in
    # the middle of an import would break this test process (a real one would just exit)
    assert train_mod.main(["--out", str(tmp_path / "warm-up"), *small]) == 0
    outcomes = {0: 0, 130: 0}
    for k, delay, signum in _tries(seed=0, earliest_s=0.0, latest_s=0.4):  # a run: about 0.45 s here
        run_dir = tmp_path / f"run{k}"
        # train handles both signals itself while it trains; outside that window an
        # in-process KeyboardInterrupt can land in an import or a __del__ and break this
        # test process (a real one just exits), so there the signal is absorbed
        with signal_after(delay, signum, interrupt=False):
            code = train_mod.main(["--out", str(run_dir), *small])
        outcomes[code] += 1  # KeyError (a test failure) for any other exit code
        err = capsys.readouterr().err
        assert "Traceback" not in err, err
        for folder in (run_dir / "checkpoints").glob("step_*"):
            assert _complete(folder), f"try {k}: {folder} is incomplete"
        assert not list((run_dir / "checkpoints").glob(".tmp_*"))
        if code == 130 and not run_dir.exists():
            continue  # interrupted before the run folder was made: nothing to lose
        assert train_mod.main(["--resume", str(run_dir)]) == 0  # from step 0 if it had no checkpoint
        assert json.loads((run_dir / "model.json").read_text())["timesteps"] >= 1000
    assert outcomes[130] >= TRIES // 2 and sum(outcomes.values()) == TRIES  # most landed mid-run


SUITE = """
[suite]
name = "faults"
seeds = [0, 1, 2]
horizon = 0.2
times = [0.1]
window = [0.1, 0.2]
sync_after = 0.1
sync_tol = 0.5

[controllers.bs]
class = "backstepping"

[controllers.pd]
class = "pd"

[[sweeps]]
name = "delay"
label = "delay (ms)"
paths = ["delay.steps"]
values = [0, 2, 4]
"""


# an interrupt that lands in a __del__ is ignored by Python by design ("Exception ignored")
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_benchmark_survives_signals_at_random_instants(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    suite_file = tmp_path / "suite.toml"
    suite_file.write_text(SUITE)
    keys = {spec.key for spec in load_suite(suite_file).runs()}
    run: Callable[[Path], int] = lambda out: benchmark.main(  # noqa: E731
        ["--suite", str(suite_file), "--out", str(out), "--no-progress", "--no-plots"]
    )
    assert run(tmp_path / "warm-up") == 0  # the imports done before any signal (see above)
    interrupted = 0
    for k, delay, signum in _tries(seed=1, earliest_s=0.0, latest_s=0.6):
        out = tmp_path / f"out{k}"
        with signal_after(delay, signum, interrupt=True):  # benchmark relies on KeyboardInterrupt
            code = run(out)
        assert code in (0, 130)
        interrupted += code == 130
        assert "Traceback" not in capsys.readouterr().err
        store_records = list((out / "runs").glob("*.json")) if out.exists() else []
        for path in store_records:  # every record written is whole and the run's own
            record = json.loads(path.read_text())
            assert record["key"] == path.stem
        assert run(out) == 0  # the same command finishes the job
        assert {p.stem for p in (out / "runs").glob("*.json")} == keys
        assert (out / "summary.md").exists()
    assert interrupted >= 5
