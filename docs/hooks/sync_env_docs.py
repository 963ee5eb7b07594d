"""MkDocs hook: the env pages' tables, generated from the code, and links into the repository.

Generated tables. A page line ``<!-- sync-env:KIND TARGET -->`` is replaced at build time
by a Markdown table built from the package itself, so a page cannot drift from the code:

- ``observation PRESET`` (or ``observation single-agent``): one row per observation field
  of that env, in layout order: indices, shape, meaning, min and max. Names, order,
  shapes and bounds come from the env (``env.layout``, its observation space); the
  meanings come from the one table in :mod:`sync_env.observation`'s docstring.
- ``facts PRESET`` / ``facts single-agent``: agents, spaces, timing, limits and start.
- ``reward PRESET``: the reward's shape, weights, scales and bounds.
- ``action PRESET`` / ``action single-agent``: one row per action entry with its bounds.
- ``laws all``: the scripted laws by registered name, with their descriptions.

A field of the layout without a row in that table, or whose documented shape disagrees
with the layout, is a warning (so ``mkdocs build --strict`` fails).

Links. The pages in docs/ link to source files (``../sync_env/reward.py``) and to result
folders (``models/``) so that they work when read in the repository. MkDocs cannot serve
those, so they are rewritten to the repository's web view (``repo_url``); a link to a
path that does not exist in the repository is a warning.

Optional pages. Pages that other work adds (``OPTIONAL_PAGES``) join the nav when their
file exists, so the nav never names a missing file.
"""

from __future__ import annotations

import logging
import posixpath
import re
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("mkdocs.hooks.sync_env_docs")

ROOT = Path(__file__).resolve().parents[2]
MARKER = re.compile(r"^<!-- sync-env:(\w[\w-]*) ([\w-]+) -->$", re.MULTILINE)
LINK = re.compile(r"(\]\()([^)\s]+)(\))")
SINGLE_AGENT = "single-agent"

OPTIONAL_PAGES: dict[str, list[tuple[str, str]]] = {
    "Theory": [
        ("Directed graphs", "theory/directed-graphs.md"),
        ("Noise-robust adaptation", "theory/filtered-composite.md"),
    ],
}
"""nav section -> (title, page under docs/) added when the page exists."""


# ----------------------------------------------------------------------------- the field table


def parse_simple_tables(text: str) -> dict[str, tuple[str, str]]:
    """{field name: (shape, meaning)} from the reStructuredText simple tables in ``text``.

    A table is a block of consecutive non-blank lines that starts with a rule of ``=``
    runs; the rule's runs give the columns (name, shape, meaning; the meaning runs to
    the end of the line). Rule lines and a header row (``name shape meaning``) are
    skipped. A row naming several fields (``feat_sin_q, feat_cos_q``) gives each its
    part of a meaning with as many comma-separated parts (``sin q_i, cos q_i``), or the
    whole meaning otherwise.
    """
    rows: dict[str, tuple[str, str]] = {}
    columns: list[int] | None = None
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped:
            columns = None  # a blank line ends a table
            continue
        if set(stripped) <= {"=", " "}:
            if columns is None:
                columns = [m.start() for m in re.finditer(r"=+", line)]
            continue
        if columns is None or len(columns) != 3:
            continue
        name = line[columns[0] : columns[1]].strip()
        shape = line[columns[1] : columns[2]].strip()
        meaning = line[columns[2] :].strip()
        if name == "name":
            continue
        names = [n.strip() for n in name.split(",")]
        parts = [p.strip() for p in meaning.split(",")]
        for k, field in enumerate(names):
            rows[field] = (shape, parts[k] if len(parts) == len(names) else meaning)
    return rows


def field_rows() -> dict[str, tuple[str, str]]:
    """The documented fields of :mod:`sync_env.observation`: {name: (shape, meaning)}."""
    import sync_env.observation

    return parse_simple_tables(sync_env.observation.__doc__ or "")


def _shape_of(text: str, n: int, K: int) -> tuple[int, ...]:
    """A documented shape such as ``(K, n)`` evaluated for n joints and K slots."""
    sizes = [s.strip() for s in text.strip("()").split(",") if s.strip()]
    return tuple({"n": n, "K": K}[s] if s in ("n", "K") else int(s) for s in sizes)


def _number(x: float) -> str:
    if x == 0:
        return "0"
    return f"{x:.6g}".replace("-", "−")


def _bound(values: np.ndarray) -> str:
    lo, hi = float(values.min()), float(values.max())
    return _number(lo) if lo == hi else f"{_number(lo)} … {_number(hi)}"


def observation_table(layout: Any, low: np.ndarray, high: np.ndarray, warn: Callable[[str], None]) -> str:
    """The Markdown table of ``layout``'s fields, with the observation box (low, high)."""
    documented = field_rows()
    n, K = layout.n_dof, layout.max_degree
    lines = [
        "| index | field | shape | meaning | min | max |",
        "|---|---|---|---|---|---|",
    ]
    for name in layout.names:
        sl, shape = layout.slice(name), layout.shape(name)
        if name not in documented:
            warn(f"observation field {name!r} has no row in sync_env/observation.py's table")
            shape_text, meaning = str(shape), ""
        else:
            shape_text, meaning = documented[name]
            try:
                if _shape_of(shape_text, n, K) != shape:
                    warn(f"field {name!r}: documented shape {shape_text} is {shape} in the layout")
            except (KeyError, ValueError):
                warn(f"field {name!r}: cannot read its documented shape {shape_text!r}")
        index = str(sl.start) if sl.stop - sl.start == 1 else f"{sl.start}–{sl.stop - 1}"
        shown = f"{shape_text} = {shape}" if shape_text != str(shape) else shape_text
        meaning = meaning.replace("|", "\\|")  # a cell's |N_i| must not end the cell
        lines.append(f"| {index} | `{name}` | {shown} | {meaning} | {_bound(low[sl])} | {_bound(high[sl])} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the envs


@cache
def _parallel_env(preset: str) -> Any:
    import sync_env

    return sync_env.parallel_env(preset)


@cache
def _single_agent_env() -> Any:
    from sync_env.agents.single_agent_env import single_agent_env

    return single_agent_env()


def _box(space: Any) -> str:
    low, high = np.asarray(space.low), np.asarray(space.high)
    bounds = (
        f"{_number(float(low.flat[0]))}, {_number(float(high.flat[0]))}"
        if low.min() == low.max() and high.min() == high.max()
        else "per entry"
    )
    return f"`Box({bounds}, {space.shape}, {np.dtype(space.dtype).name})`"


def _scenario_facts(scenario: Any, position_bound: float) -> list[tuple[str, str]]:
    graph = scenario.graph
    m = scenario.num_followers
    init = scenario.initial
    start = f"q(0) centred on {np.round(np.rad2deg(init.q), 3).tolist()} deg"
    start += f", spread ±{init.q_spread:g} rad" if init.q_spread else ", no spread"
    start += f"; q̇(0) spread ±{init.qd_spread:g} rad/s" if init.qd_spread else "; at rest"
    limit = scenario.torque_limit
    return [
        ("Followers (agents)", f"{m}: `follower_1` … `follower_{m}`"),
        ("Robot", f"{type(scenario.model).__name__}, {scenario.n_dof} joints"),
        ("Graph A", f"`{np.round(graph.adjacency, 6).tolist()}`"),
        ("Pinning gains b", f"`{np.round(graph.pinning, 6).tolist()}`"),
        ("Leader", type(scenario.leader).__name__),
        ("Control period dt", f"{scenario.dt:g} s ({scenario.substeps} RK4 substeps)"),
        ("Episode", f"{scenario.max_steps} steps = {scenario.horizon:g} s (then truncated)"),
        ("Torque limit τ_max", "none" if limit is None else f"{limit} N·m"),
        ("Speed bound v̄", f"{scenario.speed_bound:g} rad/s"),
        ("Position bound p̄", f"{_number(position_bound)} rad"),
        ("Start", start),
        ("Learning features", "on" if scenario.learning_features else "off"),
        ("Neighbour observation", f"`{scenario.neighbour_obs}`"),
    ]


def facts_table(target: str) -> str:
    """Key facts of an env (the top table of a Gymnasium env page)."""
    if target == SINGLE_AGENT:
        env = _single_agent_env()
        core = env.unwrapped.core
        rows = [
            ("Learned agent", f"`{env.unwrapped.agent}` (index {env.unwrapped.follower})"),
            ("Action space", _box(env.action_space)),
            ("Observation space", _box(env.observation_space)),
            *_scenario_facts(core.scenario, core.position_bound),
        ]
    else:
        env = _parallel_env(target)
        agent = env.possible_agents[0]
        rows = [
            ("Action space", _box(env.action_space(agent))),
            ("Observation space", _box(env.observation_space(agent))),
            ("State space", f"shape {env.state_space.shape}"),
            *_scenario_facts(env.scenario, env.core.position_bound),
        ]
    return "\n".join(["| | |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows)])


def reward_table(target: str) -> str:
    """The reward's configuration and bounds for an env's scenario."""
    scenario = _single_agent_env().unwrapped.scenario if target == SINGLE_AGENT else _make(target)
    r = scenario.reward
    worst = float(r.divergence_charge(np.array([scenario.max_steps]))[0])
    scales = np.atleast_1d(scenario.effort_scale)
    rows = [
        ("Shape", f"`{r.shape}`"),
        ("Weights (w_t, w_s, w_e)", f"({r.tracking:g}, {r.sync:g}, {r.effort:g})"),
        ("Error floor ε, ceiling E", f"{r.error_floor:g} rad, {r.error_ceiling:.6g} rad"),
        ("Effort scale τ_s", f"{_bound(scales)} N·m per joint"),
        ("Discount γ (divergence charge)", f"{r.discount:g}"),
    ]
    if r.shape == "log":
        rows += [
            ("Per-step reward without divergence", "in [−1, 0]"),
            ("Divergence term", f"in [{_number(worst)}, {_number(-(1 / (1 - r.discount)) - 1)}], once"),
        ]
    return "\n".join(["| | |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows)])


def _make(preset: str) -> Any:
    from sync_env.scenario import make_scenario

    return make_scenario(preset)


def observation_for(target: str, warn: Callable[[str], None]) -> str:
    if target == SINGLE_AGENT:
        env = _single_agent_env()
        layout, space = env.unwrapped.layout, env.observation_space
    else:
        env = _parallel_env(target)
        layout, space = env.layout, env.observation_space(env.possible_agents[0])
    return observation_table(layout, np.asarray(space.low), np.asarray(space.high), warn)


def action_table(target: str) -> str:
    """One row per action entry: the joint, its bounds and unit (N·m, or normalised)."""
    if target == SINGLE_AGENT:
        space, unit, what = _single_agent_env().action_space, "normalised", "action"
    else:
        env = _parallel_env(target)
        space, unit, what = env.action_space(env.possible_agents[0]), "N·m", "torque"
    rows = [
        f"| {k} | {what}, joint {k + 1} | {_number(float(lo))} | {_number(float(hi))} | {unit} |"
        for k, (lo, hi) in enumerate(zip(space.low, space.high, strict=True))
    ]
    return "\n".join(["| index | action | min | max | unit |", "|---|---|---|---|---|", *rows])


def laws_table(target: str) -> str:
    """The scripted laws by registered name (``sync_env.agents.registry.LAWS``)."""
    from sync_env.agents.registry import LAWS

    if target != "all":
        raise ValueError(f"laws tables list every law; write 'laws all', not 'laws {target}'")
    rows = [f"| `{name}` | {law.description.replace('|', chr(92) + '|')} |" for name, law in LAWS.items()]
    return "\n".join(["| law | what it is |", "|---|---|", *rows])


GENERATORS: dict[str, Callable[[str, Callable[[str], None]], str]] = {
    "observation": observation_for,
    "facts": lambda target, warn: facts_table(target),
    "reward": lambda target, warn: reward_table(target),
    "laws": lambda target, warn: laws_table(target),
    "action": lambda target, warn: action_table(target),
}


def expand_markers(markdown: str, warn: Callable[[str], None]) -> str:
    """``markdown`` with every ``<!-- sync-env:KIND TARGET -->`` line replaced by its table."""

    def replace(match: re.Match[str]) -> str:
        kind, target = match.groups()
        if kind not in GENERATORS:
            warn(f"unknown generated table {kind!r}; kinds are {sorted(GENERATORS)}")
            return match.group(0)
        return GENERATORS[kind](target, warn)

    return MARKER.sub(replace, markdown)


# ----------------------------------------------------------------------------- links


def repository_link(target: str, page_src: str, docs_dir: Path, repo_url: str) -> str | None:
    """The web-view URL for a relative link that MkDocs cannot serve, or None to keep it.

    Kept: absolute URLs, anchors, and links to files inside docs/. Rewritten: links that
    leave docs/ and links to folders. Raises FileNotFoundError for a path that is not in
    the repository."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
        return None
    path, _, anchor = target.partition("#")
    resolved = Path(posixpath.normpath(posixpath.join(posixpath.dirname(page_src), path)))
    full = (docs_dir / resolved).resolve()
    inside = full.is_relative_to(docs_dir.resolve())
    if inside and full.is_file():
        return None
    if not full.exists() or not full.is_relative_to(ROOT):
        raise FileNotFoundError(target)
    kind = "tree" if full.is_dir() else "blob"
    url = f"{repo_url.rstrip('/')}/{kind}/main/{full.relative_to(ROOT).as_posix()}"
    return url + (f"#{anchor}" if anchor else "")


def rewrite_links(
    markdown: str, page_src: str, docs_dir: Path, repo_url: str, warn: Callable[[str], None]
) -> str:
    def replace(match: re.Match[str]) -> str:
        try:
            url = repository_link(match.group(2), page_src, docs_dir, repo_url)
        except FileNotFoundError:
            warn(f"{page_src}: link {match.group(2)!r} points to nothing in the repository")
            return match.group(0)
        return match.group(0) if url is None else f"{match.group(1)}{url}{match.group(3)}"

    return LINK.sub(replace, markdown)


# ----------------------------------------------------------------------------- MkDocs events


def on_config(config: Any, **kwargs: Any) -> Any:
    docs_dir = Path(config["docs_dir"])
    for section in config["nav"] or []:
        if not isinstance(section, dict):
            continue
        for title, pages in section.items():
            for page_title, page in OPTIONAL_PAGES.get(title, []):
                listed = any(page in p.values() for p in pages if isinstance(p, dict))
                if (docs_dir / page).is_file() and not listed:
                    pages.append({page_title: page})
    return config


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any, **kwargs: Any) -> str:
    src = page.file.src_uri

    def warn(message: str) -> None:
        log.warning("%s: %s", src, message)

    markdown = expand_markers(markdown, warn)
    return rewrite_links(markdown, src, Path(config["docs_dir"]), config["repo_url"], warn)
