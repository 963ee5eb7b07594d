"""``sync-env reproduce`` end to end in its short test mode."""

from __future__ import annotations

import json

import pytest
from sync_env.baselines import cli, reproduce
from sync_env.baselines.arguments import UsageError


@pytest.mark.slow
def test_reproduce_quick_writes_figures_and_tables(tmp_path, capsys):
    out = tmp_path / "rep"
    assert cli.main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| case1-default |" in printed and "theory reference" in printed
    names = {p.name for p in out.iterdir()}
    for fig in (5, 6, 7, 8, 9, 10, 11, 12):
        assert any(n.startswith(f"fig{fig:02d}_") and n.endswith(".png") for n in names), fig
    expected = {
        "lyapunov_case1.png",
        "weight_norm_case2.png",
        "torque_share_case2.png",
        "zoh_effect_case1.png",
    }
    assert expected | {"table.md", "table.csv", "table.json", "controllers_compared.png"} <= names
    assert not any(n.endswith(".tmp.png") or n.startswith(".") for n in names)
    for n in names:
        if n.endswith(".png"):
            assert (out / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads((out / "table.json").read_text())
    rows = {r["key"]: r for r in data["rows"]}
    assert set(rows) == {c.key for c in reproduce.CASES} - set(reproduce.QUICK_SKIP)
    assert data["horizon_s"] == 2.0
    # the 2 s run already shows the corrected law's behaviour at 1 s and its peak torque
    m = rows["case1-default"]["metrics"]
    assert 5e-4 < m["tracking_at_1s"] < 1e-3
    assert m["peak_torque"] == pytest.approx(737, abs=1)
    assert rows["case2-paper"]["controller"]["preset"] == "paper"
    csv_lines = (out / "table.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(rows)


def test_reproduce_never_overwrites_silently(tmp_path, capsys):
    out = tmp_path / "rep"
    args = [
        "--horizon",
        "0.05",
        "--cases",
        "case1-default",
        "--no-figures",
        "--no-progress",
        "--out",
        str(out),
    ]
    assert reproduce.main(args) == 0
    first = (out / "table.json").read_text()
    assert reproduce.main(args) == 0
    assert "went to a new folder" in capsys.readouterr().out
    siblings = sorted(p.name for p in tmp_path.iterdir())
    assert len(siblings) == 2 and siblings[0] == "rep" and siblings[1].startswith("rep-")
    assert (out / "table.json").read_text() == first  # untouched
    assert reproduce.main([*args, "--overwrite", "--cases", "pd"]) == 0
    assert json.loads((out / "table.json").read_text())["rows"][0]["key"] == "pd"
    assert sorted(p.name for p in tmp_path.iterdir()) == siblings  # no leftover temp folders
    with pytest.raises(UsageError, match="unknown case"):
        reproduce.main([*args, "--cases", "case9"])


def test_overwrite_replaces_only_an_earlier_reproduce_output(tmp_path):
    """--overwrite on a folder that holds anything else (a thesis) changes nothing."""
    args = ["--horizon", "0.05", "--cases", "pd", "--no-figures", "--no-progress", "--overwrite"]
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "chapter1.tex").write_text("years of work")
    with pytest.raises(UsageError, match=r"only replaces an earlier output.*chapter1.tex"):
        reproduce.main([*args, "--out", str(thesis)])
    assert (thesis / "chapter1.tex").read_text() == "years of work"
    assert sorted(p.name for p in thesis.iterdir()) == ["chapter1.tex"]
    # an earlier output with a stray file of the user's in it is refused too
    out = tmp_path / "rep"
    assert reproduce.main([*args, "--out", str(out)]) == 0
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match=r"notes.txt"):
        reproduce.main([*args, "--out", str(out)])
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("law", ["backstepping", "rbf", "pd"])
def test_simulate_picks_a_laws_preset_as_evaluate_does(law: str, capsys) -> None:
    """`simulate --scenario rl` runs the same configured law as `evaluate --scenario rl`."""
    from sync_env.agents.residual import make_law

    from sync_env import describe_agents, make_scenario

    assert cli.main(["simulate", "--scenario", "rl", "--controller", law, "--horizon", "0.05", "--json"]) == 0
    config = json.loads(capsys.readouterr().out)["controller"]
    expected = make_law(law, describe_agents(make_scenario("rl")), scenario="rl").config()
    assert json.loads(json.dumps(expected)) == config


def test_simulate_prints_metrics_and_explains_bad_options(capsys):
    assert cli.main(["simulate", "--horizon", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["controller"]["controller"] == "BacksteppingController"
    assert 5e-4 < data["metrics"]["tracking_at_1s"][0] < 1e-3
    assert cli.main(["simulate", "--scenario", "rl", "--horizon", "0.5", "--num-envs", "2"]) == 0
    assert "worst" in capsys.readouterr().out
    assert cli.main(["simulate", "--controller", "backstepping-paper", "--horizon", "0.1"]) == 2
    assert "--broadcast-position all" in capsys.readouterr().err
    assert cli.main(["simulate", "--controller", "pd", "--option", "kq=3", "--horizon", "0.1"]) == 2
