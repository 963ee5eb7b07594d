"""The command line on the core install: with every optional dependency made
unimportable, each ``--help`` works, each command that needs an extra says which pip
command installs it before it starts work, and ``simulate`` runs without a progress bar.

The commands run in one subprocess whose ``sys.modules`` maps each optional module to
None, so ``import tqdm`` raises ModuleNotFoundError and ``importlib.util.find_spec``
reports it missing, as on an install without the extras."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from sync_env.baselines.cli import SUBCOMMANDS

from sync_env import kernels

OPTIONAL = (
    "tqdm",
    "matplotlib",
    "stable_baselines3",
    "torch",
    "ray",
    "tensorboard",
    "rich",
    "moviepy",
    "networkx",
    "torchrl",
    "tensordict",
    "benchmarl",
    "hydra",
    "pinocchio",
)

# Runs each argv through the dispatcher; prints one JSON object per argv.
RUNNER = """
import contextlib, importlib.util, io, json, sys
for name in {optional!r}:
    sys.modules[name] = None
assert importlib.util.find_spec("tqdm") is None  # blocked as if not installed
from sync_env.baselines.cli import main
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's --help
            code = exc.code
    print(json.dumps({{"argv": argv, "code": code, "out": out.getvalue(), "err": err.getvalue()}}))
"""


def run_core_install(argvs: list[list[str]], cwd: Path) -> list[dict]:
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER.format(optional=OPTIONAL), json.dumps(argvs)],
        capture_output=True,
        text=True,
        cwd=cwd,
        # the numpy backend: these runs check the command line, not the kernels, and so
        # never wait for a compile
        env={**os.environ, kernels.DISABLE_ENV: "1"},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return [json.loads(line) for line in proc.stdout.splitlines()]


HELPS = [["--help"], *([name, "--help"] for name in SUBCOMMANDS), ["train", "--engine", "rllib", "--help"]]


def test_every_help_exits_0_without_any_extra(tmp_path: Path) -> None:
    results = run_core_install(HELPS, tmp_path)
    assert [r["argv"] for r in results] == HELPS
    for r in results:
        assert r["code"] == 0, r
        assert r["out"].startswith("usage: sync-env"), r
        assert r["err"] == "", r


# argv -> the one line it must fail with (exit 2); {out} is a folder that must stay absent
NEEDS_AN_EXTRA = [
    (
        ["train", "--out", "{out}"],
        "sync-env train: stable_baselines3 and torch are needed for training: "
        'pip install "lagrangian-sync-env[rl]"',
    ),
    (
        ["train", "--engine", "rllib", "--out", "{out}"],
        'sync-env train: ray and torch are needed for --engine rllib: pip install "lagrangian-sync-env[ray]"',
    ),
    (
        ["reproduce", "--out", "{out}"],
        "sync-env reproduce: matplotlib is needed for the figures: "
        'pip install "lagrangian-sync-env[plot]" (or pass --no-figures)',
    ),
    (
        ["reproduce", "--no-figures", "--animation", "--out", "{out}"],
        "sync-env reproduce: moviepy and matplotlib are needed for --animation: "
        'pip install "lagrangian-sync-env[video]"',
    ),
    (
        ["evaluate", "--policy", "pd", "--out", "{out}"],
        "sync-env evaluate: matplotlib is needed for errors.png: "
        'pip install "lagrangian-sync-env[plot]" (or pass --no-plot)',
    ),
    (
        ["evaluate", "--policy", "{model}", "--no-plot", "--out", "{out}"],
        "sync-env evaluate: stable_baselines3 and torch are needed for loading a learned policy: "
        'pip install "lagrangian-sync-env[rl]"',
    ),
    (
        ["benchmark", "--quick", "--out", "{out}"],
        "sync-env benchmark: matplotlib is needed for the degradation plots: "
        'pip install "lagrangian-sync-env[plot]" (or pass --no-plots)',
    ),
    (
        ["benchmark", "--quick", "--executor", "ray", "--out", "{out}"],
        "sync-env benchmark: ray is needed for --executor ray: "
        'pip install "lagrangian-sync-env[ray]" (or leave out --executor ray)',
    ),
]


def test_each_command_names_the_pip_command_of_its_missing_extra_before_it_starts(tmp_path: Path) -> None:
    model = tmp_path / "run"  # what evaluate takes for a trained model: a folder with model.zip
    model.mkdir()
    (model / "model.zip").write_bytes(b"")
    (model / "model.json").write_text(json.dumps({"train_config": {"algorithm": "PPO"}}))
    out = tmp_path / "out"
    argvs = [[a.format(out=out, model=model) for a in argv] for argv, _ in NEEDS_AN_EXTRA]
    for r, (_, line) in zip(run_core_install(argvs, tmp_path), NEEDS_AN_EXTRA, strict=True):
        assert r["code"] == 2, r
        assert r["err"] == line + "\n", r
        assert not out.exists(), r  # it stopped before any work


@pytest.mark.parametrize("command", ["simulate", "evaluate"])
def test_a_missing_tqdm_only_drops_the_progress_bar(command: str, tmp_path: Path) -> None:
    argv = {
        "simulate": ["simulate", "--scenario", "rl", "--horizon", "0.1"],
        "evaluate": ["evaluate", "--policy", "pd", "--no-plot", "--horizon", "0.1", "--seeds", "0"],
    }[command] + (["--out", str(tmp_path / "e")] if command == "evaluate" else [])
    (r,) = run_core_install([argv], tmp_path)
    assert r["code"] == 0, r
    note = f"sync-env {command}: no progress bar (tqdm is not installed: "
    assert r["err"].startswith(note) and 'pip install "lagrangian-sync-env[plot]"' in r["err"], r
    assert "return" in r["out"]  # the metrics table
