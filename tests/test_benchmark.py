"""``sync-env benchmark``: suite validation, the runs it plans, resume, no silent
overwrite, and the quick default suite end to end."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_SUITE as TINY
from sync_env.baselines import benchmark
from sync_env.baselines.benchmark import ResultStore, SuiteError, load_suite, parse_suite, report, runner
from sync_env.baselines.benchmark import cli as benchmark_cli
from sync_env.baselines.benchmark.suite import record_digest
from sync_env.baselines.cli import main as cli_main

from sync_env.leader import SinusoidLeader
from sync_env.perturbations import ImpulseDisturbance, StepDisturbance


def write(tmp_path: Path, text: str, name: str = "suite.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def run_cli(*args: str) -> int:
    return benchmark.main([*args, "--no-progress", "--no-plots"])


# ----------------------------------------------------------------------------- planning


def test_suite_expands_sweeps_and_shares_identical_runs(tmp_path: Path) -> None:
    suite = load_suite(write(tmp_path, TINY))
    names = [c.name for c in suite.conditions]
    assert names == ["ideal", "delay = 0", "delay = 3"]
    runs = suite.runs()
    assert len(runs) == 3 * 2 * 2
    keys = {(r.condition.name, r.controller.name, r.seed): r.key for r in runs}
    # "delay = 0" is the ideal scenario: the same content, so one record serves both
    assert keys[("ideal", "bs", 0)] == keys[("delay = 0", "bs", 0)]
    assert keys[("ideal", "bs", 0)] != keys[("delay = 3", "bs", 0)]
    assert keys[("ideal", "bs", 0)] != keys[("ideal", "bs", 1)] != keys[("ideal", "pd", 1)]
    assert suite.scenario_for(suite.conditions[2]).delay.steps == 3


def test_scenario_tables_build_graphs_leaders_disturbances_topology_and_robots(tmp_path: Path) -> None:
    overrides = (
        '{ graph = { kind = "random", m = 6, seed = 3, average_degree = 3.0 }, '
        'leader = { kind = "sinusoid", amplitude = [0.2, 0.1], frequency = [1.0, 0.5] }, '
        'disturbances = [ { kind = "step", magnitude = [1.0, 2.0], start = 0.01 }, '
        '{ kind = "impulse", impulse = 0.1, time = 0.02 } ], '
        'topology = [ { t = 0.02, graph = { kind = "ring" } } ], robots = { m1 = 2.0 }, '
        "noise = { own_q = 0.001 }, friction = { coefficient = 0.2 } }"
    )
    text = TINY + f'\n[[conditions]]\nname = "everything"\noverrides = {overrides}\n'
    suite = load_suite(write(tmp_path, text))
    sc = suite.scenario_for(next(c for c in suite.conditions if c.name == "everything"))
    assert sc.num_followers == 6 and sc.horizon == 0.05
    assert isinstance(sc.leader, SinusoidLeader) and sc.leader.amplitude == (0.2, 0.1)
    assert isinstance(sc.disturbances[0], StepDisturbance) and isinstance(
        sc.disturbances[1], ImpulseDisturbance
    )
    assert sc.topology.switches[0][1].num_followers == 6  # the ring inherits m
    assert sc.plant_params[0, 0] == 2.0 and sc.noise.own_q == 0.001 and sc.friction.coefficient == (0.2,)
    np.testing.assert_array_equal(sc.initial.q, [0.0, 0.0])  # the suite-wide overrides apply too


def test_a_sweep_can_vary_a_leader_field_given_as_one_number(tmp_path: Path) -> None:
    text = TINY + (
        '\n[[sweeps]]\nname = "leader frequency"\npaths = ["leader.frequency"]\nvalues = [0.5, 2.0]\n'
        'base = { leader = { kind = "sinusoid", amplitude = [0.5, 0.2] } }\n'
    )
    suite = load_suite(write(tmp_path, text))
    leaders = [suite.scenario_for(c).leader for c in suite.conditions if c.sweep == "leader frequency"]
    assert [lead.frequency for lead in leaders] == [(0.5, 0.5), (2.0, 2.0)]


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("[suite]", "[suite]\ncolour = 'red'"), r"\[suite\] has unknown key\(s\) \['colour'\]"),
        (("seeds = [0, 1]", "seeds = []"), "seeds must be a non-empty list"),
        (("seeds = [0, 1]", "seeds = [1, 1]"), "seeds has repeats"),
        (("horizon = 0.05", "horizon = -1"), "horizon must be a positive number"),
        (("window = [0.02, 0.05]", "window = [0.02, 5.0]"), "window .* must lie within the horizon"),
        (('class = "backstepping"', 'class = "nosuch"'), "must be one of .*backstepping"),
        (('class = "backstepping"', 'class = "agents.nosuch:Law"'), "cannot be imported"),
        (("kp = 300.0", "kq = 300.0"), r"\[controllers.pd\]: .*kq.*PDController takes"),
        (("values = [0, 3]", "values = []"), "values is empty"),
        (
            ('paths = ["delay.steps"]', 'paths = ["delay.stepz"]'),
            r"unknown CommDelay option\(s\) \['stepz'\]",
        ),
        (('paths = ["delay.steps"]', 'paths = ["delay.steps"]\nfactors = [1, 2]'), "factors has 2 entries"),
        (('name = "ideal"', 'name = "ideal"\ncontrollers = ["rbf"]'), r"names controllers \['rbf'\]"),
        (('name = "ideal"', 'name = "delay = 3"'), "two conditions are named 'delay = 3'"),
        (("sync_tol = 0.5", 'sync_tol = 0.5\nplot_metric = "speed"'), "plot_metric 'speed' is not one of"),
        (
            ("[suite.overrides]", '[suite.overrides]\ngraph = { kind = "hexagon" }'),
            "unknown graph kind 'hexagon'",
        ),
        (
            ("[suite.overrides]", "[suite.overrides]\ntorque_limt = 5.0"),
            r"unknown Scenario option\(s\) \['torque_limt'\]",
        ),
        (("horizon = 0.05", 'horizon = "long"'), "key 'horizon' must be a number"),
        (("times = [0.02]", 'times = ["soon"]'), r"\[suite\] times must be a non-empty list of numbers"),
    ],
)
def test_bad_suites_raise_clear_errors(tmp_path: Path, edit: tuple[str, str], match: str) -> None:
    old, new = edit
    assert old in TINY
    with pytest.raises(SuiteError, match=match):
        load_suite(write(tmp_path, TINY.replace(old, new, 1)))


def test_bad_toml_and_missing_suites(tmp_path: Path) -> None:
    with pytest.raises(SuiteError, match="not valid TOML"):
        load_suite(write(tmp_path, "[suite\nname = 1"))
    with pytest.raises(SuiteError, match="no packaged suite of that name"):
        load_suite("no-such-suite")
    with pytest.raises(SuiteError, match=r"\[suite\] needs 'seeds'"):
        parse_suite({"suite": {"name": "x", "horizon": 1.0}})


# ----------------------------------------------------------------------------- running


@pytest.mark.slow
def test_runs_write_records_and_resume_without_redoing_them(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    suite_file, out = write(tmp_path, TINY), tmp_path / "out"
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0
    suite = load_suite(suite_file)
    unique = {r.key for r in suite.runs()}
    records = sorted((out / "runs").glob("*.json"))
    assert len(records) == len(unique) == 8  # 12 rows, 4 of them shared with "ideal"
    assert not list(out.rglob("*.tmp"))
    table = json.loads((out / "runs.json").read_text())["runs"]
    assert len(table) == len(suite.runs())
    assert (out / "runs.csv").read_text().count("\n") == len(table) + 1
    stamps = {p: p.stat().st_mtime_ns for p in records}
    capsys.readouterr()
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0
    assert "0 runs done now, 8 read back" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in records} == stamps
    records[0].unlink()  # a lost record is the only run redone
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0
    assert "1 runs done now, 7 read back" in capsys.readouterr().out


@pytest.mark.slow
def test_corrupt_records_are_redone_and_a_corrupt_suite_file_is_named(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """A truncated, empty, garbled, foreign or incomplete record is reported by path and
    its run done again; an unreadable suite.json stops with an error naming it."""
    suite_file, out = write(tmp_path, TINY), tmp_path / "out"
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0
    records = sorted((out / "runs").glob("*.json"))
    text = records[0].read_text()
    records[0].write_text(text[: len(text) // 2])  # truncated
    records[1].write_text("")  # empty
    records[2].write_bytes(b"\x00\xff garbage")
    records[3].write_text(records[4].read_text())  # another run's record
    incomplete = json.loads(records[5].read_text())
    del incomplete["metrics"]
    records[5].write_text(json.dumps(incomplete))
    capsys.readouterr()
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0
    captured = capsys.readouterr()
    assert "5 runs done now, 3 read back" in captured.out
    for path in records[:4] + records[5:6]:
        assert str(path) in captured.err
    assert all(json.loads(p.read_text())["key"] == p.stem for p in records)
    for broken in ("", "{not json", "[]"):
        (out / "suite.json").write_text(broken)
        assert run_cli("--suite", str(suite_file), "--out", str(out)) == 2
        assert f"{out / 'suite.json'} is unreadable" in capsys.readouterr().err
    assert run_cli("--suite", str(suite_file), "--out", str(out), "--fresh") == 0  # --fresh moves it aside
    assert len(list(tmp_path.glob("out.old-*"))) == 1


def test_an_interrupted_benchmark_keeps_finished_runs_and_resumes(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    suite_file, out = write(tmp_path, TINY), tmp_path / "out"
    real, calls = benchmark.execute, []

    def flaky(spec):  # type: ignore[no-untyped-def]
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(spec.key)
        return real(spec)

    monkeypatch.setattr(runner, "execute", flaky)
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 130
    assert sorted(p.stem for p in (out / "runs").glob("*.json")) == sorted(calls)
    monkeypatch.setattr(runner, "execute", real)
    done: list[str] = []
    monkeypatch.setattr(runner, "execute", lambda spec: done.append(spec.key) or real(spec))
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0
    assert len(done) == 5 and not set(done) & set(calls)


def test_ctrl_c_while_writing_the_report_exits_130_and_keeps_the_runs(
    tmp_path: Path, monkeypatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    suite_file, out = write(tmp_path, TINY), tmp_path / "out"

    def interrupted(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt

    monkeypatch.setattr(benchmark_cli, "aggregate", interrupted)
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 130
    assert "interrupted while writing the report" in capsys.readouterr().err
    assert len(list((out / "runs").glob("*.json"))) == 8
    monkeypatch.undo()
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0
    assert "0 runs done now, 8 read back" in capsys.readouterr().out


def test_a_second_process_on_the_same_output_folder_gets_a_clear_error(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """The output folder is locked while a benchmark writes to it (flock on a file
    beside it): a second run on it stops with an error and writes nothing."""
    suite_file, out = write(tmp_path, TINY), tmp_path / "out"
    holder = benchmark.ResultStore(out, load_suite(suite_file))  # another process, as far as flock sees
    before = sorted(p.name for p in out.rglob("*"))
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 2
    assert "another sync-env benchmark is writing to" in capsys.readouterr().err
    assert sorted(p.name for p in out.rglob("*")) == before
    holder._lock.close()  # the first one ends
    assert run_cli("--suite", str(suite_file), "--out", str(out)) == 0


def test_another_suite_never_overwrites_results_and_fresh_moves_them_aside(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "out"
    assert run_cli("--suite", str(write(tmp_path, TINY)), "--out", str(out)) == 0
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    other = write(tmp_path, TINY.replace("values = [0, 3]", "values = [0, 4]"), "other.toml")
    capsys.readouterr()
    assert run_cli("--suite", str(other), "--out", str(out)) == 2
    assert "holds the results of another suite" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert run_cli("--suite", str(other), "--out", str(out), "--fresh") == 0
    (aside,) = tmp_path.glob("out.old-*")
    assert {p.name: p.read_bytes() for p in aside.rglob("*") if p.is_file()} == before
    assert json.loads((out / "suite.json").read_text())["digest"] == load_suite(other).digest
    unrelated = tmp_path / "notes"
    unrelated.mkdir()
    (unrelated / "todo.txt").write_text("keep me")
    assert run_cli("--suite", str(other), "--out", str(unrelated)) == 2
    assert sorted(p.name for p in unrelated.iterdir()) == ["todo.txt"]


@pytest.mark.slow
def test_records_hold_metrics_graph_facts_and_captured_warnings(tmp_path: Path) -> None:
    text = TINY.replace(
        '[[conditions]]\nname = "ideal"',
        '[[conditions]]\nname = "ideal"\noverrides = { graph = { kind = "star", m = 40 } }',
    )
    suite = load_suite(write(tmp_path, text))
    store = ResultStore(tmp_path / "out", suite)
    spec = next(r for r in suite.runs() if r.controller.name == "bs" and r.condition.name == "ideal")
    record = benchmark.execute(spec)
    store.save(record)
    assert record["scenario"]["m"] == 40 and record["scenario"]["max_degree"] == 39
    lam = float(np.linalg.eigvalsh(suite.scenario_for(spec.condition).graph.h_matrix)[0])
    assert record["scenario"]["lambda_min_H"] == pytest.approx(lam)
    # the ξ–z loop's slow mode, λmin(H)·(k + p/k_z) at k = 40, p = 100, k_z = 20
    assert record["predicted_rate"] == pytest.approx(45.0 * lam)
    assert record["slow_time_constant"] == pytest.approx(1 / (45.0 * lam))
    assert record["sampling_ratio"] > 1  # the hub's degree is too high for 1 kHz
    assert any("too high for the control period" in w for w in record["warnings"])
    assert set(benchmark.summary_keys(suite.times, suite.tol)) <= set(record["metrics"])
    stored = store.load(spec.key)
    store.close()
    assert stored.pop("digest") == record_digest(stored)  # each record carries its digest
    assert stored == json.loads(json.dumps(record))


def test_loss_point_reads_the_sweep_in_order() -> None:
    def pt(x: float, synced: int) -> dict:
        return {"x": x, "synchronised": synced, "runs": 3, "condition": f"d = {x}"}

    assert report._loss_point([pt(1, 3), pt(2, 2), pt(5, 1), pt(10, 0)]) == "lost at 5 (kept at 2)"
    assert report._loss_point([pt(1, 3), pt(2, 3)]) == "kept up to 2"
    assert report._loss_point([pt(1, 0)]) == "lost at 1 (already at the first value)"


def test_stats_and_formatting() -> None:
    assert report._stats([1.0, 3.0, "nan"]) == (2.0, 1.0, 2)
    assert report._fmt(2.0, 1.0, 2, 3) == "2 ± 1 (2/3)"
    assert report._fmt(*report._stats(["inf", "inf"]), 2) == "never"
    assert report._fmt(*report._stats(["nan"]), 1) == "—"


# ----------------------------------------------------------------------------- default suite


def test_default_suite_is_packaged_and_valid() -> None:
    suite = load_suite("default")
    names = {c.name for c in suite.conditions}
    assert {"ideal", "delay = 10", "mass mismatch = 30", "ring = 1000", "line = 1000", "star = 100"} <= names
    assert {"backstepping", "rbf", "rbf_composite", "pd", "pid", "computed_torque"} == set(suite.controllers)
    sizes = {suite.scenario_for(c).num_followers for c in suite.conditions if c.group == "graph size"}
    assert sizes == {3, 10, 100, 1000}


@pytest.mark.slow
def test_quick_default_suite_end_to_end_through_the_cli(tmp_path: Path) -> None:
    out = tmp_path / "quick"
    assert cli_main(["benchmark", "--quick", "--out", str(out), "--no-progress"]) == 0
    suite = load_suite("default", quick=True)
    table = json.loads((out / "runs.json").read_text())["runs"]
    assert len(table) == len(suite.runs())
    assert {r["controller"] for r in table} == {
        "backstepping",
        "rbf",
        "rbf_composite",
        "pd",
        "pid",
        "computed_torque",
    }
    summary = (out / "summary.md").read_text()
    assert "| ideal | pid |" in summary and "| ideal | computed_torque |" in summary
    assert "## Convergence rate against the prediction" in summary
    assert (
        "## Where each law loses synchronisation" in summary
        and "| delay: communication delay (ms) |" in summary
    )
    assert "λmin(H)" in summary
    plots = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert plots == sorted(
        f"{report._slug(s.group)}.png" for s in {s.group: s for s in suite.sweeps}.values()
    )
    assert all((out / "plots" / p).stat().st_size > 1000 for p in plots)


@pytest.mark.slow
def test_parallel_workers_write_the_same_records_as_one_process(tmp_path: Path) -> None:
    suite_file = write(tmp_path, TINY)
    assert run_cli("--suite", str(suite_file), "--out", str(tmp_path / "one")) == 0
    assert run_cli("--suite", str(suite_file), "--out", str(tmp_path / "two"), "--jobs", "2") == 0
    one = {p.name: json.loads(p.read_text())["metrics"] for p in (tmp_path / "one" / "runs").glob("*.json")}
    two = {p.name: json.loads(p.read_text())["metrics"] for p in (tmp_path / "two" / "runs").glob("*.json")}
    assert one == two and len(one) == 8


def test_one_scenario_builder_serves_every_command() -> None:
    """sync_env.baselines.scenarios.build_scenario: the suite's tables, a mass mismatch (evaluate,
    train) and plain field values (simulate, reproduce) give the same Scenario as
    make_scenario with the built objects (compared field by field, arrays by bytes)."""
    from sync_env.baselines.benchmark import scenario_digest as same
    from sync_env.baselines.scenarios import build_scenario

    from sync_env import graph as graphs
    from sync_env.scenario import make_scenario

    assert same(build_scenario("rl")) == same(make_scenario("rl"))
    assert same(build_scenario("rl", mass_mismatch=0.3)) == same(make_scenario("rl", mismatch={"mass": 0.3}))
    tables = {"torque_limit": 100.0, "graph": {"kind": "ring", "m": 3}}
    built = make_scenario("paper", torque_limit=100.0, graph=graphs.ring(3), horizon=2.0)
    assert same(build_scenario("paper", tables, horizon=2.0)) == same(built)
    with pytest.raises(TypeError, match="multiple values"):  # a field given twice is an error
        build_scenario("paper", {"horizon": 1.0}, horizon=2.0)
