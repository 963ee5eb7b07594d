"""The documentation site builds with warnings as errors, and its generated parts follow the code.

``mkdocs build --strict`` (mkdocs.yml) fails on any warning: a broken link or anchor, a
docstring Griffe cannot read, a nav entry without its file, or an env page whose
observation table no longer matches the code (docs/hooks/sync_env_docs.py).
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
HOOK = ROOT / "docs" / "hooks" / "sync_env_docs.py"
REPO_URL = "https://github.com/sync-env/sync-env"


def _load_hook() -> ModuleType:
    spec = importlib.util.spec_from_file_location("sync_env_docs_hook", HOOK)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


hook = _load_hook()


def _build_env() -> dict[str, str]:
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")  # Material's banner about MkDocs 2.0
    try:  # mkdocs-jupyter's templates: the data files of the environment nbconvert is in
        import nbconvert

        data = Path(nbconvert.__file__).resolve().parents[4] / "share" / "jupyter"
        if data.is_dir():
            env["JUPYTER_PATH"] = os.pathsep.join(p for p in (str(data), env.get("JUPYTER_PATH")) if p)
    except ImportError:
        pass
    return env


@pytest.mark.slow
def test_the_site_builds_with_warnings_as_errors(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    site = tmp_path / "site"
    command = [sys.executable, "-m", "mkdocs", "build", "--strict"]
    command += ["--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(site)]
    done = subprocess.run(
        command,
        cwd=ROOT,
        env=_build_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    log = done.stdout + done.stderr
    warnings = [line for line in log.splitlines() if re.match(r"(WARNING|ERROR)\b", line)]
    assert done.returncode == 0 and not warnings, log[-6000:]
    # the generated tables are in the pages, with the code's numbers
    rl_page = (site / "envs" / "rl" / "index.html").read_text(encoding="utf-8")
    assert "feat_xi_rate_log" in rl_page and "501.5" in rl_page and "sync-env:" not in rl_page
    assert (site / "api" / "agents" / "index.html").is_file()
    assert (site / "tutorial" / "index.html").is_file()
    assert not (site / "hooks").exists()  # the build's own code is not published


@pytest.mark.parametrize("preset", ["paper", "rl"])
def test_the_observation_table_has_every_field_in_order_with_its_slice_and_bounds(preset: str) -> None:
    import sync_env

    env = sync_env.parallel_env(preset)
    space = env.observation_space(env.possible_agents[0])
    problems: list[str] = []
    table = hook.observation_table(env.layout, space.low, space.high, problems.append)
    assert problems == []
    rows = [line.split(" | ") for line in table.splitlines()[2:]]
    assert [row[1].strip("`") for row in rows] == list(env.layout.names)
    for row, name in zip(rows, env.layout.names, strict=True):
        sl = env.layout.slice(name)
        first, _, last = row[0].strip("| ").partition("–")
        assert (int(first), int(last or first)) == (sl.start, sl.stop - 1)
        low, high = space.low[sl], space.high[sl]
        assert row[4] == hook._bound(low) and row[5].rstrip(" |") == hook._bound(high)
    assert rows[-1][0].strip("| ").endswith(str(space.shape[0] - 1))


def test_a_field_the_docstring_table_does_not_document_is_a_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    import sync_env

    env = sync_env.parallel_env("rl")
    documented = hook.field_rows()
    del documented["feat_xi"]
    documented["nbr_q"] = ("(n,)", "wrong shape")
    monkeypatch.setattr(hook, "field_rows", lambda: documented)
    problems: list[str] = []
    space = env.observation_space("follower_1")
    hook.observation_table(env.layout, space.low, space.high, problems.append)
    assert any("'feat_xi' has no row" in p for p in problems)
    assert any("'nbr_q'" in p and "(K, n)" not in p and "(2, 2)" in p for p in problems)


def test_the_docstring_table_parser_reads_rows_headers_and_shared_rows() -> None:
    text = """Fields:

======  =====  ==========
name    shape  meaning
======  =====  ==========
a_q     (n,)   angles, rad
b, c    (K,)   first, second
======  =====  ==========

Prose after the table, (not a row) here.

======  =====  ==========
d       (1,)   one | two
======  =====  ==========
"""
    rows = hook.parse_simple_tables(text)
    assert rows == {
        "a_q": ("(n,)", "angles, rad"),
        "b": ("(K,)", "first"),
        "c": ("(K,)", "second"),
        "d": ("(1,)", "one | two"),
    }


def test_every_registered_id_has_an_env_page() -> None:
    import gymnasium as gym

    import sync_env

    pages = "\n".join(p.read_text(encoding="utf-8") for p in (ROOT / "docs" / "envs").glob("*.md"))
    ids = [name for name in gym.registry if name.startswith("sync-env/")]
    try:
        from pettingzoo import parallel_registry

        ids += [name for name in parallel_registry if name.startswith("sync-env/")]
    except ImportError:  # PettingZoo without registries
        pass
    assert sync_env.GYMNASIUM_ID in ids
    missing = [name for name in ids if f"`{name}`" not in pages]
    assert missing == [], f"registered ids without an env page in docs/envs/: {missing}"


def test_links_that_leave_docs_point_to_the_repository() -> None:
    docs = ROOT / "docs"

    def link(target: str, page: str) -> str | None:
        return hook.repository_link(target, page, docs, REPO_URL)

    assert link("../sync_env/reward.py", "usage.md") == f"{REPO_URL}/blob/main/sync_env/reward.py"
    assert link("models/", "RL.md") == f"{REPO_URL}/tree/main/docs/models"
    assert link("../../README.md#citing", "envs/rl.md") == f"{REPO_URL}/blob/main/README.md#citing"
    assert link("errata.md", "usage.md") is None  # a page MkDocs serves
    assert link("https://example.org/x", "usage.md") is None
    with pytest.raises(FileNotFoundError):
        link("../sync_env/no_such_file.py", "usage.md")
    problems: list[str] = []
    markdown = "[a](../pyproject.toml) [b](../nothing.md)"
    text = hook.rewrite_links(markdown, "usage.md", docs, REPO_URL, problems.append)
    assert text.startswith(f"[a]({REPO_URL}/blob/main/pyproject.toml)") and "[b](../nothing.md)" in text
    assert len(problems) == 1 and "nothing.md" in problems[0]


def test_optional_pages_join_the_nav_only_when_their_file_exists(tmp_path: Path) -> None:
    (tmp_path / "theory").mkdir()
    (tmp_path / "theory" / "directed-graphs.md").write_text("# Directed graphs\n")

    def nav() -> list[Any]:
        return [{"Home": "index.md"}, {"Theory": ["theory/index.md"]}]

    config = hook.on_config({"docs_dir": str(tmp_path), "nav": nav()})
    assert config["nav"][1]["Theory"] == ["theory/index.md", {"Directed graphs": "theory/directed-graphs.md"}]
    assert hook.on_config({"docs_dir": str(tmp_path / "theory"), "nav": nav()})["nav"] == nav()


def test_the_getting_started_snippets_run_in_order() -> None:
    """The blocks marked ``<!-- run -->`` in docs/getting-started.md, in one namespace."""
    page = ROOT / "docs" / "getting-started.md"
    snippets = re.findall(r"<!-- run -->\n```python\n(.*?)```", page.read_text(encoding="utf-8"), re.S)
    assert len(snippets) == 3
    namespace: dict[str, Any] = {}
    for code in snippets:
        exec(compile(code, str(page), "exec"), namespace)
    assert -1.0 <= namespace["infos"]["follower_3"]["reward_tracking"] <= 0.0


def test_no_file_points_to_a_design_document_outside_the_repository() -> None:
    name = "DESIGN" + ".md"  # spelled apart so that this file does not match itself
    suffixes = {".py", ".md", ".toml", ".json", ".yml", ".yaml", ".cff", ".ipynb", ".txt", ".csv"}
    tracked = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    if tracked.returncode != 0:
        pytest.skip("not a git checkout: the list of the repository's files is unknown")
    hits = [
        path
        for path in tracked.stdout.splitlines()
        if Path(path).suffix in suffixes
        and (ROOT / path).is_file()
        and name in (ROOT / path).read_text(encoding="utf-8", errors="replace")
    ]
    assert hits == [], f"files that cite {name}: {hits}; point to docs/theory/index.md instead"


def test_generated_numbers_come_from_the_scenario() -> None:
    import sync_env

    env = sync_env.parallel_env("rl", torque_limit=20.0, speed_bound=30.0)
    facts = dict(row for row in hook._scenario_facts(env.scenario, env.core.position_bound))
    assert facts["Torque limit τ_max"] == "20.0 N·m" and facts["Speed bound v̄"] == "30 rad/s"
    expected = 0.5 + 30.0 * env.scenario.horizon + 1.0  # max|q(0)| + spread + v̄·horizon + 1
    assert facts["Position bound p̄"] == f"{hook._number(expected)} rad"
    assert np.isclose(env.core.position_bound, expected)
