"""Faults never lose finished work or pass silently (train, evaluate, benchmark).

Round two: signals at random instants. Round three (below): model folders, run
folders, records, locks, interrupts and full disks, as a hostile user meets them.

Each try starts a small run in this process and sends SIGINT or SIGTERM to it from a
timer thread after a random delay, so the signal lands anywhere: while the env is
built, during a rollout, inside a checkpoint write, during the final save, or after
the run ended. Afterwards every checkpoint folder is complete (or absent), every run
record loads, the command exited with 0 or 130 without a traceback, and the same
command (train: ``--resume``) finishes the run.
"""

from __future__ import annotations

import errno
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sync_env.baselines.benchmark as benchmark
import sync_env.baselines.train as train_mod
from sync_env.agents.learned import INTEGRITY_KEY, LearnedPolicy, ModelFolderError, seal, verify
from sync_env.baselines import evaluate as evaluate_mod
from sync_env.baselines.benchmark import ResultStore, SuiteError, load_suite, parse_suite
from sync_env.baselines.benchmark.runner import RAY_CONNECT_TIMEOUT_S
from sync_env.baselines.output import FolderLock, write_folder
from sync_env.baselines.rl_config import TrainConfig

from sync_env import describe_agents, make_scenario
from sync_env.perturbations import (
    TORQUE_BOUND,
    ImpulseDisturbance,
    NoiseDisturbance,
    SinusoidDisturbance,
    StepDisturbance,
    ViscousFriction,
)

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


# ============================================================================= round three
# Inputs that were accepted and gave a wrong or unusable result, or data lost, in the
# third hostile-user round: each case gives a clear error naming what to fix, or the
# correct result.

TINY_TRAIN = [
    "--num-envs",
    "1",
    "--n-steps",
    "25",
    "--batch-size",
    "25",
    "--n-epochs",
    "1",
    "--net-arch",
    "8",
]
REPO = Path(__file__).resolve().parent.parent


# ----------------------------------------------------------------------------- model folders


@pytest.fixture(scope="module")
def sealed_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model folder as sync-env train writes it (an untrained PPO, plain mode)."""
    root = tmp_path_factory.mktemp("model")
    cfg = TrainConfig(num_envs=1, n_steps=8, batch_size=8, net_arch=(8,), total_timesteps=8)
    scenario = train_mod.training_scenario(cfg)
    env = train_mod.build_env(cfg, scenario)
    model = train_mod.build_model(cfg, env, root / "tb")
    train_mod.save_model_folder(root / "run", model, {"train_config": cfg.to_dict()})
    return root / "run"


def _copy(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(folder, out)
    return out


def _edit_config(folder: Path, **changes: Any) -> None:
    info = json.loads((folder / "model.json").read_text())
    info["train_config"].update(changes)
    (folder / "model.json").write_text(json.dumps(info))


SPECS = describe_agents(make_scenario("rl"))


def test_a_sealed_folder_loads(sealed_folder: Path) -> None:
    assert LearnedPolicy.load(sealed_folder, SPECS).mode == "plain"


@pytest.mark.parametrize(
    "changes",
    [
        {"mode": "residual"},  # residual on a plain model
        {"law": "pd"},
        {"residual_scale": 3.0},
        {"scenario": "paper"},
    ],
)
def test_an_edited_model_json_is_refused_and_trust_overrides_with_a_warning(
    sealed_folder: Path, tmp_path: Path, changes: dict[str, Any]
) -> None:
    folder = _copy(sealed_folder, tmp_path)
    _edit_config(folder, **changes)
    with pytest.raises(ModelFolderError, match="was edited after training") as info:
        LearnedPolicy.load(folder, SPECS)
    assert str(folder / "model.json") in str(info.value)
    with pytest.warns(UserWarning, match="fails its check"):
        policy = LearnedPolicy.load(folder, SPECS, trust=True)
    assert policy.info["train_config"][next(iter(changes))] == next(iter(changes.values()))


def test_a_missing_vecnormalize_is_refused_by_path_in_load_and_evaluate(
    sealed_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = _copy(sealed_folder, tmp_path)
    (folder / "vecnormalize.pkl").unlink()
    with pytest.raises(FileNotFoundError, match=r"vecnormalize\.pkl is missing"):
        LearnedPolicy.load(folder, SPECS)
    argv = ["--seeds", "0", "--horizon", "0.05", "--no-plot", "--no-progress", "--policy", str(folder)]
    assert evaluate_mod.main([*argv, "--out", str(tmp_path / "eval")]) == 2
    assert str(folder / "vecnormalize.pkl") in capsys.readouterr().err
    assert not (tmp_path / "eval").exists()
    with pytest.warns(UserWarning):  # trusted: loads, and says it sees raw observations
        LearnedPolicy.load(folder, SPECS, trust=True)


def test_statistics_of_another_shape_are_refused_naming_the_file(sealed_folder: Path, tmp_path: Path) -> None:
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    folder = _copy(sealed_folder, tmp_path)
    with open(folder / "vecnormalize.pkl", "rb") as fh:
        norm = pickle.load(fh)
    norm.obs_rms = RunningMeanStd(shape=(1,))  # would broadcast over every entry
    norm.class_attributes = {}  # VecNormalize pickles itself without these (and its env)
    norm.venv, norm.returns = None, None
    with open(folder / "vecnormalize.pkl", "wb") as fh:
        pickle.dump(norm, fh)
    info = json.loads((folder / "model.json").read_text())
    info[INTEGRITY_KEY] = seal(folder, info["train_config"])  # sealed as if trained so
    (folder / "model.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"statistics of shape \(1,\)") as err:
        LearnedPolicy.load(folder, SPECS)
    assert str(folder / "vecnormalize.pkl") in str(err.value)


class _Payload:
    """A pickle that runs code when it is loaded (writes a marker file)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (self.marker, "ran"))


def test_nothing_is_unpickled_before_the_cheap_checks_pass(sealed_folder: Path, tmp_path: Path) -> None:
    folder = _copy(sealed_folder, tmp_path)
    marker = tmp_path / "payload-ran"
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(ModelFolderError, match="does not match the size and sha256"):
        LearnedPolicy.load(folder, SPECS)
    assert not marker.exists()


def test_a_folder_without_a_record_is_refused_naming_the_override(
    sealed_folder: Path, tmp_path: Path
) -> None:
    folder = _copy(sealed_folder, tmp_path)
    info = json.loads((folder / "model.json").read_text())
    del info[INTEGRITY_KEY]
    (folder / "model.json").write_text(json.dumps(info))
    with pytest.raises(ModelFolderError, match=r"records no digests.*--trust-model"):
        LearnedPolicy.load(folder, SPECS)


def test_every_shipped_model_folder_verifies() -> None:
    folders = sorted(p.parent for p in (REPO / "docs" / "models").glob("*/model.json"))
    assert folders
    for folder in folders:
        verify(folder, json.loads((folder / "model.json").read_text()))


# ----------------------------------------------------------------------------- train: folders


def _trained(run_dir: Path, *extra: str) -> None:
    argv = [
        "--out",
        str(run_dir),
        "--total-timesteps",
        "100",
        "--checkpoint-every",
        "25",
        *TINY_TRAIN,
        *extra,
    ]
    assert train_mod.main([*argv, "--no-progress"]) == 0


def test_pruning_a_shared_symlinked_checkpoints_folder_keeps_every_entry_it_did_not_write(
    tmp_path: Path,
) -> None:
    """REGRESSION: --resume on a run whose checkpoints/ is a symlink to a folder shared
    with another run deleted that run's step_* checkpoints (and a symlinked entry made
    resume fail with 'Cannot call rmtree on a symbolic link')."""
    run_dir = tmp_path / "run"
    _trained(run_dir)
    shared = tmp_path / "shared"
    (run_dir / "checkpoints").rename(shared)
    (run_dir / "checkpoints").symlink_to(shared, target_is_directory=True)
    own = sorted(p.name for p in shared.glob("step_*"))
    template = shared / own[-1]
    foreign = []
    for steps in (1, 2, 999_999):  # older and newer than this run's: none is this run's
        other = shared / f"step_{steps:010d}"
        shutil.copytree(template, other)
        _edit_model_json(other, run_id="another-run", timesteps=steps)
        foreign.append(other.name)
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(template, elsewhere)
    (shared / "step_0000000003").symlink_to(elsewhere, target_is_directory=True)  # a link entry
    (shared / ".tmp_step_0000000004").symlink_to(elsewhere, target_is_directory=True)
    before = {name: sorted(q.name for q in (shared / name).iterdir()) for name in foreign}
    assert train_mod.main(["--resume", str(run_dir), "--total-timesteps", "300", "--no-progress"]) == 0
    for name, files in before.items():  # every entry it did not write, as it was
        assert sorted(q.name for q in (shared / name).iterdir()) == files
    assert (shared / "step_0000000003").is_symlink() and sorted(p.name for p in elsewhere.iterdir())
    assert (shared / ".tmp_step_0000000004").is_symlink()
    final = json.loads((run_dir / "model.json").read_text())
    assert 300 <= final["timesteps"] < 999_999  # resumed from its own checkpoint, not the foreign one
    mine = [p for p in shared.glob("step_*") if not p.is_symlink() and p.name not in foreign]
    assert len(mine) == train_mod.KEEP_CHECKPOINTS


def _edit_model_json(folder: Path, **changes: Any) -> None:
    info = json.loads((folder / "model.json").read_text())
    info.update(changes)
    (folder / "model.json").write_text(json.dumps(info))


def test_a_second_train_on_a_locked_run_folder_stops_and_changes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`train --resume R` while `train --out R` runs (or two --resume at once): the lock
    on R (flock: a second open in this process counts as another process)."""
    run_dir = tmp_path / "run"
    _trained(run_dir)
    before = (run_dir / "model.zip").read_bytes()
    capsys.readouterr()
    with FolderLock(run_dir, "sync-env train"):  # the running one
        assert train_mod.main(["--resume", str(run_dir), "--total-timesteps", "200", "--no-progress"]) == 2
        assert "another sync-env train is writing to" in capsys.readouterr().err
        link = tmp_path / "link"
        link.symlink_to(run_dir, target_is_directory=True)  # the same folder by another path
        assert train_mod.main(["--resume", str(link), "--total-timesteps", "200", "--no-progress"]) == 2
    assert (run_dir / "model.zip").read_bytes() == before


def test_resume_while_the_run_trains_in_another_process_is_refused_and_loses_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    command = [sys.executable, "-m", "sync_env.baselines.train", "--out", str(run_dir), "--total-timesteps",
               "1000000", "--checkpoint-every", "50", *TINY_TRAIN, "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not list((run_dir / "checkpoints").glob("step_*")):
            assert proc.poll() is None and time.monotonic() < deadline, (
                proc.stderr.read() if proc.stderr else ""
            )
            time.sleep(0.2)
        assert train_mod.main(["--resume", str(run_dir), "--no-progress"]) == 2
        assert "another sync-env train is writing to" in capsys.readouterr().err
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert not (run_dir / "model.zip").exists()  # the running one was not replaced by a resumer's
    newest = max((run_dir / "checkpoints").glob("step_*"))
    LearnedPolicy.load(newest, SPECS)  # whole and verified


def test_a_run_killed_before_its_config_is_reused_by_out_and_resume_says_how(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / ".config.json.k3j2.tmp").write_text('{"train_co')  # killed inside write_atomic
    assert train_mod.main(["--resume", str(run_dir), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "stopped before it wrote it" in err and f"--out {run_dir}" in err
    _trained(run_dir)
    assert json.loads((run_dir / "model.json").read_text())["timesteps"] >= 100
    assert not list(run_dir.glob(".config.json.*"))


def test_an_edited_config_json_is_refused_on_resume(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    _trained(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    config["train_config"]["net_arch"] = [16, 16]
    (run_dir / "config.json").write_text(json.dumps(config))
    assert train_mod.main(["--resume", str(run_dir), "--total-timesteps", "200", "--no-progress"]) == 2
    assert "was edited after the run started" in capsys.readouterr().err
    del config["config_digest"]  # as an older train wrote it: the network itself is compared
    (run_dir / "config.json").write_text(json.dumps(config))
    assert train_mod.main(["--resume", str(run_dir), "--total-timesteps", "200", "--no-progress"]) == 2
    assert "net_arch [16, 16]" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["1e9", "-1e9", "nan", "inf"])
def test_log_std_init_out_of_range_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str
) -> None:
    assert train_mod.main(["--out", str(tmp_path / "r"), f"--log-std-init={value}", *TINY_TRAIN]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "log_std_init must lie in [-20, 5]" in err[0]
    assert not (tmp_path / "r").exists()


def test_a_255_byte_out_name_gets_its_lock_and_temporary_names(tmp_path: Path) -> None:
    run_dir = tmp_path / ("r" * 250)
    _trained(run_dir)
    assert (run_dir / "model.zip").is_file()
    out = tmp_path / ("e" * 255)
    argv = ["--seeds", "0", "--horizon", "0.05", "--no-plot", "--no-progress", "--policy", "pd"]
    assert evaluate_mod.main([*argv, "--out", str(out)]) == 0 and (out / "results.json").is_file()


# ----------------------------------------------------------------------------- evaluate and output


def test_evaluate_refuses_a_window_beyond_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [
        "--seeds",
        "0",
        "--horizon",
        "0.5",
        "--policy",
        "pd",
        "--out",
        str(tmp_path / "e"),
        "--no-progress",
    ]
    assert evaluate_mod.main([*argv, "--window", "0", "1e9"]) == 2
    assert "ends after the run (0.5 s)" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_evaluate_on_a_full_disk_leaves_no_folder_that_looks_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = Path.write_bytes

    def full(self: Path, data: bytes) -> int:
        if self.name == "results.json":
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", full)
    out = tmp_path / "e"
    argv = [
        "--seeds",
        "0",
        "--horizon",
        "0.05",
        "--policy",
        "pd",
        "--out",
        str(out),
        "--no-progress",
        "--no-plot",
    ]
    with pytest.raises(OSError, match="No space left"):
        evaluate_mod.main(argv)
    assert list(tmp_path.iterdir()) == []  # neither the folder nor its temporary copy


def test_write_folder_through_a_symlink_replaces_its_target_and_keeps_the_link(tmp_path: Path) -> None:
    """`reproduce --overwrite` with --out a symlink to an earlier output."""
    target = tmp_path / "earlier"
    target.mkdir()
    (target / "old.txt").write_text("old")
    link = tmp_path / "out"
    link.symlink_to(target, target_is_directory=True)
    write_folder(link, {"new.txt": b"new"}, overwrite=True)
    assert link.is_symlink() and sorted(p.name for p in link.iterdir()) == ["new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["earlier", "out"]  # no .old left


@pytest.mark.parametrize(
    "command", [["--version"], ["simulate", "--horizon", "0.05", "--json", "--no-progress"]]
)
def test_a_write_error_on_stdout_is_a_nonzero_exit(command: list[str]) -> None:
    with open("/dev/full", "w") as full:
        out = subprocess.run(
            [sys.executable, "-m", "sync_env.baselines.cli", *command],
            stdout=full, stderr=subprocess.PIPE, text=True, timeout=300,
        )  # fmt: skip
    assert out.returncode != 0
    # the first-use compile notice may precede it (an empty numba cache)
    lines = [line for line in out.stderr.strip().splitlines() if "compiling the numba kernels" not in line]
    assert len(lines) == 1 and "No space left on device" in lines[0], out.stderr


# ----------------------------------------------------------------------------- benchmark


def _suite_file(tmp_path: Path, text: str = SUITE, name: str = "suite.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _bench(*args: str) -> int:
    return benchmark.main([*args, "--no-progress", "--no-plots"])


def test_a_benchmark_through_a_symlink_shares_the_folders_lock(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    suite_file = _suite_file(tmp_path)
    real, link = tmp_path / "real", tmp_path / "link"
    real.mkdir()
    link.symlink_to(real, target_is_directory=True)
    holder = ResultStore(link, load_suite(suite_file))  # running through the link
    try:
        assert _bench("--suite", str(suite_file), "--out", str(real)) == 2
        assert _bench("--suite", str(suite_file), "--out", str(real), "--fresh") == 2  # never moves it away
        assert "another sync-env benchmark is writing to" in capsys.readouterr().err
    finally:
        holder.close()
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == [
        "link",
        "real",
        "suite.toml",
    ]


@pytest.mark.parametrize("damage", ["edited metrics", "another run's record", "metrics a list", "no digest"])
def test_a_failing_record_is_reported_by_file_and_redone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    suite_file, out = _suite_file(tmp_path), tmp_path / "out"
    assert _bench("--suite", str(suite_file), "--out", str(out)) == 0
    records = sorted((out / "runs").glob("*.json"))
    path, other = records[0], records[1]
    good = json.loads(path.read_text())
    record = dict(good)
    if damage == "edited metrics":
        record["metrics"] = {k: 0.0 for k in record["metrics"]}
    elif damage == "another run's record":
        record = {**json.loads(other.read_text()), "key": path.stem}
    elif damage == "metrics a list":
        record["metrics"] = [1, 2]
    else:
        del record["digest"]
    path.write_text(json.dumps(record))
    capsys.readouterr()
    assert _bench("--suite", str(suite_file), "--out", str(out)) == 0
    captured = capsys.readouterr()
    assert f"sync-env benchmark: {path}" in captured.err and "running it again" in captured.err
    assert "Traceback" not in captured.err and "1 runs done now" in captured.out
    assert json.loads(path.read_text())["metrics"] == good["metrics"]


@pytest.mark.parametrize("name", ["../../x", "/tmp/anywhere", ".", "..", "a/b", ""])
def test_a_suite_name_must_be_a_plain_folder_name(name: str) -> None:
    import tomllib

    data = tomllib.loads(SUITE)
    data["suite"]["name"] = name
    with pytest.raises(SuiteError, match="plain folder name"):
        parse_suite(data)


def test_a_controller_gain_that_is_not_a_number_is_refused_when_the_suite_loads() -> None:
    import tomllib

    data = tomllib.loads(SUITE)
    data["controllers"]["bs"]["k"] = "fast"
    with pytest.raises(SuiteError, match=r"\[controllers.bs\] does not build.*fast"):
        parse_suite(data)


LONG_SUITE = SUITE.replace("seeds = [0, 1, 2]", "seeds = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]").replace(
    "horizon = 0.2\ntimes = [0.1]\nwindow = [0.1, 0.2]\nsync_after = 0.1",
    "horizon = 4.0\ntimes = [1.0]\nwindow = [1.0, 4.0]\nsync_after = 1.0",
)  # 72 runs of 4 s: far more than is left when the first record lands, even with warm kernels


def _start_benchmark(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen[str], Path]:
    suite_file = _suite_file(tmp_path, LONG_SUITE)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "sync_env.baselines.benchmark", "--suite", str(suite_file),
               "--out", str(out), "--jobs", "2", "--no-progress", "--no-plots", *extra]  # fmt: skip
    # a shell's background job (a CI runner's, say) starts with SIGINT ignored, and Python
    # keeps an inherited SIG_IGN: give the benchmark the default disposition a user's has
    proc = subprocess.Popen(
        command,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 240
    while not (out / "runs").is_dir() or not list((out / "runs").glob("*.json")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.1)
    return proc, out


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_benchmark_jobs_2_stops_promptly_on_a_signal_keeping_finished_runs(
    tmp_path: Path, signum: int
) -> None:
    psutil = pytest.importorskip("psutil")
    proc, out = _start_benchmark(tmp_path)
    workers = psutil.Process(proc.pid).children(recursive=True)
    start = time.monotonic()
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - start
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert took < 10, f"{took:.1f} s to stop"  # it waited for every queued run before (44 s)
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
    store = ResultStore(out, load_suite(tmp_path / "suite.toml"))
    try:
        for path in (out / "runs").glob("*.json"):
            store.load(path.stem)  # whole and valid
    finally:
        store.close()


def test_benchmark_workers_die_with_their_parent(tmp_path: Path) -> None:
    psutil = pytest.importorskip("psutil")
    proc, _ = _start_benchmark(tmp_path)
    workers = psutil.Process(proc.pid).children(recursive=True)  # the workers and the resource tracker
    assert len(workers) >= 2
    proc.kill()
    proc.communicate(timeout=60)
    _, alive = psutil.wait_procs(workers, timeout=15)
    for p in alive:  # clean up before failing
        p.kill()
    assert not alive, f"{len(alive)} processes outlived the benchmark"


@pytest.mark.slow
def test_a_local_ray_s_processes_die_with_the_benchmark(tmp_path: Path) -> None:
    psutil = pytest.importorskip("psutil")
    pytest.importorskip("ray")
    proc, _ = _start_benchmark(tmp_path, "--executor", "ray")
    ray_processes = psutil.Process(proc.pid).children(recursive=True)  # GCS, raylet, agents, workers
    names = " ".join(p.name() for p in ray_processes)
    assert "raylet" in names and "gcs_server" in names, names
    proc.kill()
    proc.communicate(timeout=60)
    _, alive = psutil.wait_procs(ray_processes, timeout=15)  # Ray's own agents lasted 30 s and more
    for p in alive:
        p.kill()
    assert not alive, f"{[p.name() for p in alive]} outlived the benchmark"


_REAPED_DRIVER = """
import subprocess, sys, time
older = subprocess.Popen(["sleep", "300"])  # started before the watcher: not the watcher's to end
from sync_env.baselines.benchmark import reaper
watcher = reaper.start()
child = subprocess.Popen(["sh", "-c", "sleep 300 & exec sleep 301"])  # a child and a grandchild
time.sleep(1.0)
print(older.pid, child.pid, watcher.pid, flush=True)
time.sleep(300)
"""


def test_the_reaper_ends_what_started_after_it_when_its_parent_is_killed() -> None:
    psutil = pytest.importorskip("psutil")
    driver = subprocess.Popen([sys.executable, "-c", _REAPED_DRIVER], stdout=subprocess.PIPE, text=True)
    older_pid, child_pid, watcher_pid = map(int, driver.stdout.readline().split())  # type: ignore[union-attr]
    child = psutil.Process(child_pid)
    later = [child, *child.children(recursive=True)]
    assert len(later) == 2
    older = psutil.Process(older_pid)
    driver.kill()
    driver.wait(10)
    _, alive = psutil.wait_procs([*later, psutil.Process(watcher_pid)], timeout=10)
    try:
        assert not alive, f"{alive} outlived the SIGKILLed parent"
        assert older.is_running() and older.status() != psutil.STATUS_ZOMBIE  # never the older child
    finally:
        for p in [older, *alive]:
            p.kill()
        driver.stdout.close()  # type: ignore[union-attr]


def test_a_ray_address_where_nothing_listens_fails_within_the_stated_timeout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("ray")
    import socket

    with socket.socket() as probe:  # a port where nothing listens
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Ray's own import-time deprecation notes
        code = _bench("--suite", str(_suite_file(tmp_path)), "--out", str(tmp_path / "o"),
                      "--executor", "ray", "--address", f"127.0.0.1:{port}")  # fmt: skip
    assert code == 2
    assert time.monotonic() - start < RAY_CONNECT_TIMEOUT_S + 30  # Ray's import included
    assert f"nothing answers at the Ray address 127.0.0.1:{port}" in capsys.readouterr().err


# ----------------------------------------------------------------------------- extremes


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda v: StepDisturbance(magnitude=v), "StepDisturbance.magnitude"),
        (lambda v: ImpulseDisturbance(impulse=v), "ImpulseDisturbance.impulse"),
        (lambda v: SinusoidDisturbance(amplitude=v), "SinusoidDisturbance.amplitude"),
        (lambda v: NoiseDisturbance(std=v), "NoiseDisturbance.std"),
        (lambda v: ViscousFriction(coefficient=v), "ViscousFriction.coefficient"),
    ],
)
def test_disturbances_and_friction_beyond_the_documented_bound_are_refused(
    build: Callable[[float], Any], field: str
) -> None:
    assert build(TORQUE_BOUND) is not None  # the bound itself is accepted
    for value in (TORQUE_BOUND * 1.0001, 1e39, 1e308):
        with pytest.raises(ValueError, match=rf"{field} must be at most 1e\+09"):
            build(value)


@pytest.mark.parametrize("model", ["two-link", None, 3])
def test_a_scenario_model_that_is_not_a_robot_model_is_named(model: Any) -> None:
    with pytest.raises(TypeError, match=r"Scenario\.model must be a robot model"):
        make_scenario("paper", model=model)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"dt": 5e-324}, "Scenario.dt"),
        ({"dt": 1e-300, "horizon": 1e-300}, "Scenario.dt"),
        ({"substeps": 10**6}, "substeps"),
    ],
)
def test_scenario_values_that_overflow_or_cannot_be_meant_are_named(
    overrides: dict[str, Any], match: str
) -> None:
    with pytest.raises((ValueError, TypeError), match=match):
        make_scenario("paper", **overrides)
