"""The ``sync-env`` command's conventions: bad input exits 2 with one line that says what to fix."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from sync_env.baselines import cli

BAD_ARGUMENTS = [
    (["simulate", "--horizon", "-1"], "argument --horizon: must be a number > 0, got -1"),
    (["simulate", "--horizon", "0"], "argument --horizon: must be a number > 0, got 0"),
    (["simulate", "--horizon", "abc"], "argument --horizon: expected a number > 0, got 'abc'"),
    (["simulate", "--num-envs", "0"], "argument --num-envs: must be an integer >= 1"),
    (["simulate", "--tol", "-1"], "argument --tol: must be a number > 0"),
    (["simulate", "--seed", "-1"], "argument --seed: must be an integer >= 0"),
    (["simulate", "--controller", "pd", "--option", "k=abc"], "(with --option k=abc)"),
    (["evaluate", "--policy", "pd", "--out", "{tmp}/e", "--seeds", "-1"], "argument --seeds: must be"),
    (["evaluate", "--policy", "pd", "--out", "{tmp}/e", "--horizon", "-2"], "argument --horizon: must be"),
    (
        ["evaluate", "--policy", "pd", "--out", "{tmp}/e", "--window", "5", "1"],
        "--window START END needs START < END",
    ),
    (["train", "--out", "{tmp}/t", "--learned", "7"], "learned followers (7,) out of range"),
    (["train", "--out", "{tmp}/t", "--total-timesteps", "0"], "argument --total-timesteps: must be"),
    (["reproduce", "--out", "{tmp}/r", "--cases", "nope"], "unknown case(s) ['nope']"),
    (["reproduce", "--out", "{tmp}/r", "--horizon", "-1"], "argument --horizon: must be a number > 0"),
    (["benchmark", "--jobs", "0"], "argument --jobs: must be an integer >= 1"),
    (["bench", "--repeats", "0"], "argument --repeats: must be an integer >= 1"),
    (["no-such-command"], "unknown command 'no-such-command'"),
]


def test_every_bad_argument_exits_2_with_one_line_naming_what_to_fix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for argv, message in BAD_ARGUMENTS:
        argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
        try:
            code = cli.main(argv)
        except SystemExit as exc:  # argparse's own exit
            code = exc.code
        err = capsys.readouterr().err.strip()
        assert code == 2, (argv, code, err)
        assert message in err, (argv, err)
        lines = err.splitlines()
        if argv[0] != "no-such-command":  # that one follows its line with the command list
            assert len(lines) == 1, (argv, err)
            assert lines[0].startswith(f"sync-env {argv[0]}: "), (argv, err)
        assert "Traceback" not in err
    assert not any(tmp_path.iterdir())  # nothing was written by a refused command


def test_bare_sync_env_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    assert "usage: sync-env <command>" in capsys.readouterr().err


def test_debug_shows_the_traceback_instead(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="out of range"):
        cli.main(["--debug", "train", "--out", str(tmp_path / "t"), "--learned", "7"])


@pytest.mark.slow
def test_every_command_takes_no_progress() -> None:
    for name in cli.SUBCOMMANDS:
        out = subprocess.run(
            [sys.executable, "-m", "sync_env.baselines.cli", name, "--help"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert "--no-progress" in out, name
        assert "--progress " not in out, name


def test_an_import_no_check_foresaw_still_names_its_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The commands check their extras first (tests/test_cli_core_install.py); a
    ModuleNotFoundError that escapes anyway is one line naming the extra."""
    from sync_env.baselines import simulate

    def needs_moviepy(argv: object) -> int:
        raise ModuleNotFoundError("No module named 'moviepy'", name="moviepy")

    monkeypatch.setattr(simulate, "main", needs_moviepy)
    assert cli.main(["simulate"]) == 2
    err = capsys.readouterr().err
    assert (
        err
        == """sync-env simulate: needs the package 'moviepy': pip install "lagrangian-sync-env[video]"\n"""
    )
