"""``sync-env benchmark``: controllers × conditions × seeds, from a declarative sweep file.

A suite file (TOML) names the base scenario, the controllers, single conditions and
sweeps (one option, or several tied together, over a list of values). Every run is
one controller on one condition with one seed, rolled out by the shared runner
(:func:`baselines.runner.run`) and scored by the shared metrics
(:func:`baselines.metrics.summarize`). The default suite ships with the package
(``baselines/suites/default.toml``); ``--quick`` runs a seconds-long smoke version.

The output folder holds::

    suite.json     the normalised suite this folder belongs to (written first)
    runs/KEY.json  one record per run, written atomically as it finishes; KEY hashes the
                   run's full content (scenario options, controller, seed, settings)
    runs.csv       every run, one row each (derived from the records)
    runs.json      the same, as JSON
    summary.md     mean ± std over seeds per condition and controller, and where each
                   law loses synchronisation along each sweep
    plots/*.png    degradation curves: the plotted metric against each sweep's value

Re-running the same command resumes: finished runs are read back, not redone. A
folder that holds another suite's results is never overwritten: the command stops
and names the options (a new ``--out``, or ``--fresh`` to move the old folder aside).

Suite file reference (every key is checked; an unknown one is an error)::

    [suite]        name, description, scenario (preset), seeds, horizon (s), stride,
                   times (s), window ([s, s]), tol (rad), sync_after (s), sync_tol (rad),
                   plot_metric (a key of baselines.metrics.summarize)
    [suite.overrides]  Scenario overrides applied to every condition
    [controllers.NAME] class ("backstepping", "rbf", "pd" or "module:Class") and the
                   class's keyword arguments
    [[conditions]] name, group, overrides, controllers (names; default all)
    [[sweeps]]     name, group, label (x axis, with unit), paths (option paths such as
                   "delay.steps" or "graph.m"), values, factors (per path, default 1),
                   x_factor (plotted x = value × x_factor), x_log, base (overrides),
                   controllers
    [quick]        horizon, seeds, times, window, sync_after, plot_metric, max_values,
                   max_followers

Scenario overrides are any :class:`sync_env.scenario.Scenario` field; nested options
(``noise``, ``delay``, ``loss``, ``friction``, ``mismatch``, ``initial``, ``reward``,
``broadcast``) are tables of their fields, and these are built from tables:
``graph = {kind, m, pinned, weight, gain, seed, average_degree}`` (kinds: paper,
ring, line, star, complete, random), ``leader = {kind = "sinusoid" | "point_to_point" |
"paper", …}``, ``disturbances = [{kind = "step" | "impulse" | "sinusoid" | "noise", …}]``,
``topology = [{t, graph}]``, ``robots`` / ``nominal_robots`` = [{m1, m2, l1, l2, g0}].
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import hashlib
import importlib
import inspect
import io
import json
import math
import os
import signal
import sys
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from baselines.metrics import METRICS, metric_unit, summarize
from baselines.runner import run as run_rollout
from sync_env import graph as graphs
from sync_env.files import write_atomic
from sync_env.leader import PaperLeader, PointToPointLeader, SinusoidLeader
from sync_env.perturbations import DISTURBANCES
from sync_env.robot import TwoLinkParams
from sync_env.scenario import PRESETS, Scenario, make_scenario
from sync_env.spec import describe_agents
from sync_env.topology import TopologySchedule, all_graphs

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

CONTROLLER_ALIASES = {
    "backstepping": "agents.backstepping:BacksteppingController",
    "rbf": "agents.rbf:RBFAdaptiveController",
    "pd": "agents.pd:PDController",
}
RECORD_VERSION = 1


class SuiteError(ValueError):
    """A suite file, or an output folder, that cannot be used as it is."""


# ----------------------------------------------------------------------------- the suite


@dataclass(frozen=True)
class ControllerSpec:
    """A controller of the suite: ``target`` ("module:Class") built with ``options``."""

    name: str
    target: str
    options: dict[str, Any]


@dataclass(frozen=True)
class Condition:
    """One scenario variant: the base scenario plus ``overrides``.

    ``sweep``/``value``/``x`` are set for sweep points (x = value × x_factor, plotted).
    """

    name: str
    group: str
    overrides: dict[str, Any]
    controllers: tuple[str, ...]
    sweep: str | None = None
    value: Any = None
    x: float | None = None


@dataclass(frozen=True)
class Sweep:
    """A degradation curve: the conditions of one swept option, in order of severity."""

    name: str
    group: str
    label: str
    x_log: bool
    conditions: tuple[str, ...]


@dataclass(frozen=True)
class Suite:
    """A validated suite (see the module docstring for the file's keys)."""

    name: str
    description: str
    scenario: str
    seeds: tuple[int, ...]
    horizon: float
    stride: int
    times: tuple[float, ...]
    window: tuple[float, float]
    tol: float
    sync_after: float
    sync_tol: float
    plot_metric: str
    controllers: dict[str, ControllerSpec]
    conditions: tuple[Condition, ...]
    sweeps: tuple[Sweep, ...]
    quick: bool = False
    digests: dict[str, str] = dataclasses.field(default_factory=dict)  # condition -> scenario digest

    def normalised(self) -> dict[str, Any]:
        """Everything that defines the suite's runs, JSON-ready (hashes the folder)."""
        return _jsonable(dataclasses.asdict(self))

    @property
    def digest(self) -> str:
        return _digest(self.normalised())

    def runs(self) -> list[RunSpec]:
        """Every (condition, controller, seed) of the suite, in file order."""
        return [
            RunSpec(self, cond, self.controllers[c], seed)
            for cond in self.conditions
            for c in cond.controllers
            for seed in self.seeds
        ]


SUITE_KEYS = {
    "name": str,
    "description": str,
    "scenario": str,
    "seeds": list,
    "horizon": (int, float),
    "stride": int,
    "times": list,
    "window": list,
    "tol": (int, float),
    "sync_after": (int, float),
    "sync_tol": (int, float),
    "plot_metric": str,
    "overrides": dict,
}
QUICK_KEYS = {
    "horizon": (int, float),
    "seeds": list,
    "times": list,
    "window": list,
    "sync_after": (int, float),
    "plot_metric": str,
    "max_values": int,
    "max_followers": int,
}
CONDITION_KEYS = {"name": str, "group": str, "overrides": dict, "controllers": list}
SWEEP_KEYS = {
    "name": str,
    "group": str,
    "label": str,
    "paths": list,
    "values": list,
    "factors": list,
    "x_factor": (int, float),
    "x_log": bool,
    "base": dict,
    "controllers": list,
}


def load_suite(source: str | os.PathLike[str], quick: bool = False) -> Suite:
    """Read and validate a suite: a path to a TOML file, or the name of a packaged
    suite ("default"). ``quick`` applies the file's ``[quick]`` section."""
    path = _suite_path(source)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SuiteError(f"{path}: not valid TOML: {exc}") from exc
    try:
        return parse_suite(data, quick=quick)
    except SuiteError as exc:
        raise SuiteError(f"{path}: {exc}") from None


def _suite_path(source: str | os.PathLike[str]) -> Path:
    path = Path(source)
    if path.suffix != ".toml" and not path.exists():
        packaged = Path(__file__).with_name("suites") / f"{source}.toml"
        if packaged.exists():
            return packaged
        names = sorted(p.stem for p in packaged.parent.glob("*.toml"))
        raise SuiteError(
            f"no suite file {str(source)!r}, and no packaged suite of that name (packaged: {names})"
        )
    if not path.is_file():
        raise SuiteError(f"suite file {path} does not exist")
    return path


def parse_suite(data: Mapping[str, Any], quick: bool = False) -> Suite:
    """Validate the parsed TOML ``data`` and expand its sweeps into conditions."""
    _check_keys(
        "the file",
        data,
        {"suite": dict, "controllers": dict, "conditions": list, "sweeps": list, "quick": dict},
    )
    head = dict(data.get("suite", {}))
    _check_keys("[suite]", head, SUITE_KEYS)
    for key in ("name", "seeds", "horizon"):
        if key not in head:
            raise SuiteError(f"[suite] needs '{key}'")
    if quick:
        q = dict(data.get("quick", {}))
        _check_keys("[quick]", q, QUICK_KEYS)
        max_values, max_followers = q.pop("max_values", None), q.pop("max_followers", None)
        head.update(q)
    else:
        max_values = max_followers = None
    horizon = _positive("[suite] horizon", head["horizon"])
    seeds = tuple(head["seeds"])
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise SuiteError(f"[suite] seeds must be a non-empty list of integers >= 0, got {head['seeds']}")
    if len(set(seeds)) != len(seeds):
        raise SuiteError(f"[suite] seeds has repeats: {list(seeds)}")
    scenario = head.get("scenario", "paper")
    if scenario not in PRESETS:
        raise SuiteError(f"[suite] scenario must be a preset, one of {sorted(PRESETS)}, got {scenario!r}")
    stride = head.get("stride", 1)
    if stride < 1:
        raise SuiteError(f"[suite] stride must be >= 1, got {stride}")
    times = _numbers("[suite] times", head.get("times", [horizon / 2]))
    window = _numbers("[suite] window", head.get("window", [horizon / 2, horizon]))
    (sync_after,) = _numbers("[suite] sync_after", [head.get("sync_after", horizon / 2)])
    for label, values in (("times", times), ("window", window), ("sync_after", (sync_after,))):
        if not all(0 <= t <= horizon for t in values):
            raise SuiteError(f"[suite] {label} {list(values)} s must lie within the horizon [0, {horizon}] s")
    if len(window) != 2 or not window[0] < window[1]:
        raise SuiteError(f"[suite] window must be [start, end] s with start < end, got {list(window)}")
    tol = _positive("[suite] tol", head.get("tol", 1e-3))
    plot_metric = head.get("plot_metric", f"tracking_max_after_{sync_after:g}s")
    metric_keys = summary_keys(times, tol)
    if plot_metric not in metric_keys:
        raise SuiteError(f"[suite] plot_metric {plot_metric!r} is not one of the run's metrics {metric_keys}")
    controllers = _parse_controllers(data.get("controllers", {}))
    common = dict(head.get("overrides", {}))
    conditions: list[Condition] = []
    for k, raw in enumerate(data.get("conditions", [])):
        where = f"[[conditions]] #{k + 1}"
        if not isinstance(raw, dict):
            raise SuiteError(f"{where} must be a table")
        _check_keys(where, raw, CONDITION_KEYS)
        if "name" not in raw:
            raise SuiteError(f"{where} needs a 'name'")
        names = _controller_names(f"condition {raw['name']!r}", raw.get("controllers"), controllers)
        overrides = _merge(common, raw.get("overrides", {}))
        conditions.append(Condition(raw["name"], raw.get("group", "conditions"), overrides, names))
    sweeps: list[Sweep] = []
    for k, raw in enumerate(data.get("sweeps", [])):
        sweep, points = _parse_sweep(k, raw, common, controllers, max_values, max_followers)
        sweeps.append(sweep)
        conditions.extend(points)
    seen: set[str] = set()
    for cond in conditions:
        if cond.name in seen:
            raise SuiteError(f"two conditions are named {cond.name!r}: names must be unique")
        seen.add(cond.name)
    if not conditions:
        raise SuiteError("the suite has no [[conditions]] and no [[sweeps]]: nothing to run")
    suite = Suite(
        name=head["name"],
        description=head.get("description", ""),
        scenario=scenario,
        seeds=seeds,
        horizon=horizon,
        stride=int(stride),
        times=times,
        window=(window[0], window[1]),
        tol=tol,
        sync_after=sync_after,
        sync_tol=_positive("[suite] sync_tol", head.get("sync_tol", 0.05)),
        plot_metric=plot_metric,
        controllers=controllers,
        conditions=tuple(conditions),
        sweeps=tuple(sweeps),
        quick=quick,
    )
    for cond in suite.conditions:  # every scenario must build before anything runs
        try:
            suite.digests[cond.name] = scenario_digest(build_scenario(suite, cond))
        except (ValueError, TypeError) as exc:
            raise SuiteError(f"condition {cond.name!r}: {exc}") from None
    return suite


def summary_keys(times: Sequence[float], tol: float) -> list[str]:
    """The keys :func:`baselines.metrics.summarize` returns for these times and tolerance."""
    keys = [f"tracking_at_{t:g}s" for t in times] + [f"tracking_max_after_{t:g}s" for t in times]
    keys.append(f"settling_time_{tol:g}")
    keys += [k for k in METRICS if k not in ("tracking_at", "tracking_max_after", "settling_time")]
    return [*keys, "diverged"]


def _parse_controllers(raw: Mapping[str, Any]) -> dict[str, ControllerSpec]:
    if not raw:
        raise SuiteError("the suite names no controllers: add a [controllers.NAME] table with a 'class'")
    out = {}
    for name, table in raw.items():
        if not isinstance(table, dict) or "class" not in table:
            raise SuiteError(
                f"[controllers.{name}] needs a 'class' ({', '.join(CONTROLLER_ALIASES)} or 'module:Class')"
            )
        options = {k: v for k, v in table.items() if k != "class"}
        target = CONTROLLER_ALIASES.get(table["class"], table["class"])
        cls = _resolve_class(f"[controllers.{name}]", target)
        try:
            inspect.signature(cls).bind(None, **options)
        except TypeError as exc:
            params = [p for p in inspect.signature(cls).parameters if p != "specs"]
            raise SuiteError(f"[controllers.{name}]: {exc}; {cls.__name__} takes {params}") from None
        out[name] = ControllerSpec(name, target, options)
    return out


def _resolve_class(where: str, target: str) -> type:
    module, _, attr = target.partition(":")
    if not attr:
        raise SuiteError(
            f"{where} class {target!r} must be one of {list(CONTROLLER_ALIASES)} or 'module:Class'"
        )
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise SuiteError(f"{where} class {target!r} cannot be imported: {exc}") from None


def _controller_names(where: str, names: Any, controllers: Mapping[str, ControllerSpec]) -> tuple[str, ...]:
    if names is None:
        return tuple(controllers)
    unknown = [n for n in names if n not in controllers]
    if unknown or not names:
        raise SuiteError(f"{where} names controllers {unknown or names}; the suite's are {list(controllers)}")
    return tuple(names)


def _parse_sweep(
    k: int,
    raw: Any,
    common: Mapping[str, Any],
    controllers: Mapping[str, ControllerSpec],
    max_values: int | None,
    max_followers: int | None,
) -> tuple[Sweep, list[Condition]]:
    where = f"[[sweeps]] #{k + 1}"
    if not isinstance(raw, dict):
        raise SuiteError(f"{where} must be a table")
    _check_keys(where, raw, SWEEP_KEYS)
    for key in ("name", "paths", "values"):
        if key not in raw:
            raise SuiteError(f"{where} needs '{key}'")
    name, paths, values = raw["name"], raw["paths"], list(raw["values"])
    where = f"sweep {name!r}"
    if not paths or not all(isinstance(p, str) and p for p in paths):
        raise SuiteError(f"{where}: paths must be a non-empty list of option paths such as 'delay.steps'")
    factors = raw.get("factors", [1.0] * len(paths))
    if len(factors) != len(paths):
        raise SuiteError(f"{where}: factors has {len(factors)} entries but paths has {len(paths)}")
    if not values:
        raise SuiteError(f"{where}: values is empty")
    if max_followers is not None and "graph.m" in paths:
        values = [v for v in values if v <= max_followers]
    if max_values is not None and len(values) > max_values:
        values = values[: max_values - 1] + values[-1:]
    names = _controller_names(where, raw.get("controllers"), controllers)
    base = _merge(common, raw.get("base", {}))
    x_factor = raw.get("x_factor", 1.0)
    points = []
    for value in values:
        overrides = copy.deepcopy(base)
        for path, factor in zip(paths, factors, strict=True):
            scaled = value if factor == 1 else value * factor
            if isinstance(value, int) and isinstance(scaled, float) and scaled.is_integer():
                scaled = int(scaled)
            _set_path(overrides, path, scaled)
        x = float(value) * x_factor if isinstance(value, (int, float)) else None
        label = f"{name} = {x:g}" if x is not None else f"{name} = {value}"
        points.append(Condition(label, raw.get("group", name), overrides, names, name, value, x))
    sweep = Sweep(
        name,
        raw.get("group", name),
        raw.get("label", name),
        raw.get("x_log", False),
        tuple(p.name for p in points),
    )
    return sweep, points


def _check_keys(where: str, table: Mapping[str, Any], allowed: Mapping[str, Any]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SuiteError(f"{where} has unknown key(s) {unknown}; allowed keys are {sorted(allowed)}")
    for key, kind in allowed.items():
        if key not in table:
            continue
        value = table[key]
        ok = (
            isinstance(value, bool)
            if kind is bool
            else isinstance(value, kind) and not isinstance(value, bool)
        )
        if not ok:
            raise SuiteError(f"{where} key '{key}' must be {_kind_name(kind)}, got {value!r}")


def _kind_name(kind: Any) -> str:
    names = {str: "a string", list: "a list", dict: "a table", int: "an integer", bool: "true or false"}
    return "a number" if isinstance(kind, tuple) else names.get(kind, str(kind))


def _numbers(where: str, values: list[Any]) -> tuple[float, ...]:
    if not values or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise SuiteError(f"{where} must be a non-empty list of numbers (s), got {values!r}")
    return tuple(float(v) for v in values)


def _positive(where: str, value: Any) -> float:
    if (
        not isinstance(value, (int, float))
        or isinstance(value, bool)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise SuiteError(f"{where} must be a positive number, got {value!r}")
    return float(value)


def _merge(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of override tables (``extra`` wins; nested tables merge)."""
    out = copy.deepcopy(dict(base))
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _set_path(table: dict[str, Any], path: str, value: Any) -> None:
    *heads, last = path.split(".")
    for head in heads:
        table = table.setdefault(head, {})
        if not isinstance(table, dict):
            raise SuiteError(f"option path {path!r}: {head!r} is not a table of options")
    table[last] = value


# ----------------------------------------------------------------------------- scenarios


GRAPH_KINDS = ("paper", "ring", "line", "star", "complete", "random")


def build_scenario(suite: Suite, cond: Condition) -> Scenario:
    """The condition's scenario: the suite's preset, the overrides, the suite's horizon."""
    overrides = copy.deepcopy(cond.overrides)
    base = make_scenario(suite.scenario)
    built: dict[str, Any] = {"horizon": suite.horizon}
    if "graph" in overrides:
        built["graph"] = build_graph(overrides.pop("graph"), base.num_followers)
    m = built.get("graph", base.graph).num_followers
    if "topology" in overrides:
        built["topology"] = build_topology(overrides.pop("topology"), m)
    if "leader" in overrides:
        built["leader"] = build_leader(overrides.pop("leader"), base.n_dof)
    if "disturbances" in overrides:
        built["disturbances"] = build_disturbances(overrides.pop("disturbances"))
    for key in ("robots", "nominal_robots"):
        if key in overrides:
            built[key] = build_robots(key, overrides.pop(key))
    return make_scenario(base, **overrides, **built)


def build_graph(spec: Any, default_m: int) -> graphs.Graph:
    """A Graph from ``{kind, m, pinned, weight, gain, seed, average_degree}``."""
    if not isinstance(spec, Mapping) or "kind" not in spec:
        raise ValueError(f"graph must be a table with a 'kind' (one of {list(GRAPH_KINDS)}), got {spec!r}")
    opts = dict(spec)
    kind = opts.pop("kind")
    if kind == "paper":
        if opts:
            raise ValueError(f"graph kind 'paper' takes no options, got {sorted(opts)}")
        return graphs.paper_graph()
    allowed = {"m", "pinned", "weight", "gain"} | ({"seed", "average_degree"} if kind == "random" else set())
    if kind == "random":
        allowed.discard("weight")
    unknown = sorted(set(opts) - allowed)
    if kind not in GRAPH_KINDS or unknown:
        what = f"unknown graph kind {kind!r}" if kind not in GRAPH_KINDS else f"unknown option(s) {unknown}"
        raise ValueError(f"{what}; graph kinds are {list(GRAPH_KINDS)}, {kind!r} takes {sorted(allowed)}")
    m = opts.pop("m", default_m)
    if not isinstance(m, int) or isinstance(m, bool) or m < 1:
        raise ValueError(f"graph m must be a positive integer, got {m!r}")
    if kind == "random":
        return graphs.random_connected(m, seed=opts.pop("seed", 0), **opts)
    return {"ring": graphs.ring, "line": graphs.line, "star": graphs.star, "complete": graphs.complete}[kind](
        m, **opts
    )


def build_topology(spec: Any, m: int) -> TopologySchedule:
    if not isinstance(spec, list) or not all(
        isinstance(s, Mapping) and set(s) == {"t", "graph"} for s in spec
    ):
        raise ValueError(f"topology must be a list of {{t = s, graph = {{…}}}} tables, got {spec!r}")
    return TopologySchedule(tuple((s["t"], build_graph(s["graph"], m)) for s in spec))


LEADER_VECTORS = {"amplitude", "frequency", "phase", "offset", "start", "goal"}


def build_leader(spec: Any, n_dof: int) -> Any:
    """A leader from ``{kind, …}``; a per-joint field given as one number (as a sweep
    sets it) applies to every joint."""
    kinds = {"paper": PaperLeader, "sinusoid": SinusoidLeader, "point_to_point": PointToPointLeader}
    if not isinstance(spec, Mapping) or spec.get("kind") not in kinds:
        raise ValueError(f"leader must be a table with kind one of {list(kinds)}, got {spec!r}")
    opts = {}
    for k, v in spec.items():
        if k == "kind":
            continue
        if isinstance(v, list):
            v = tuple(v)
        elif k in LEADER_VECTORS and isinstance(v, (int, float)):
            v = (float(v),) * n_dof
        opts[k] = v
    return kinds[spec["kind"]](**opts)


def build_disturbances(spec: Any) -> tuple[Any, ...]:
    if not isinstance(spec, list):
        raise ValueError(f"disturbances must be a list of tables with a 'kind', got {spec!r}")
    out = []
    for d in spec:
        if not isinstance(d, Mapping) or d.get("kind") not in DISTURBANCES:
            raise ValueError(f"each disturbance needs a kind, one of {list(DISTURBANCES)}, got {d!r}")
        opts = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k != "kind"}
        out.append(DISTURBANCES[d["kind"]](**opts))
    return tuple(out)


def build_robots(key: str, spec: Any) -> tuple[TwoLinkParams, ...]:
    items = [spec] if isinstance(spec, Mapping) else spec
    if not isinstance(items, list) or not all(isinstance(r, Mapping) for r in items):
        raise ValueError(f"{key} must be a table or a list of tables of TwoLinkParams fields, got {spec!r}")
    return tuple(TwoLinkParams(**r) for r in items)


# ----------------------------------------------------------------------------- one run


@dataclass(frozen=True)
class RunSpec:
    """One run: a controller on a condition with a seed."""

    suite: Suite
    condition: Condition
    controller: ControllerSpec
    seed: int

    def content(self) -> dict[str, Any]:
        """Everything the run's numbers depend on (its record key hashes this)."""
        s = self.suite
        return _jsonable(
            {
                "scenario": s.digests[self.condition.name],  # the built scenario, not its spelling
                "controller": {"target": self.controller.target, "options": self.controller.options},
                "seed": self.seed,
                "horizon": s.horizon,
                "stride": s.stride,
                "metrics": {"times": s.times, "window": s.window, "tol": s.tol},
                "record_version": RECORD_VERSION,
            }
        )

    @property
    def key(self) -> str:
        return _digest(self.content())[:20]


def scenario_digest(scenario: Scenario) -> str:
    """A hash of every field of the built scenario (arrays by their bytes), so runs of
    equal scenarios share a record however the suite spells them ("delay = 0" is "ideal")."""
    return _digest(_describe(scenario))


def _describe(obj: Any) -> Any:
    if isinstance(obj, graphs.Graph):  # by its dense A and b, as before Graph stored links (record keys)
        return {"type": "Graph", "adjacency": _describe(obj.adjacency), "pinning": _describe(obj.pinning)}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = (f.name for f in dataclasses.fields(obj) if not f.name.startswith("_"))
        return {"type": type(obj).__name__, **{name: _describe(getattr(obj, name)) for name in fields}}
    if isinstance(obj, np.ndarray):
        data = hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest()
        return {"array": data, "shape": list(obj.shape), "dtype": str(obj.dtype)}
    if isinstance(obj, (list, tuple)):
        return [_describe(v) for v in obj]
    if obj is None or isinstance(obj, (bool, int, float, str, np.number)):
        return obj
    return repr(obj)  # e.g. the robot model, TwoLinkArm()


def graph_facts(scenario: Scenario) -> dict[str, Any]:
    """λmin(H) (the smallest over a switching schedule), size and degree of the graph."""
    lam = min(float(np.linalg.eigvalsh(g.h_matrix)[0]) for g in all_graphs(scenario))
    g = scenario.graph
    return {
        "m": g.num_followers,
        "max_degree": max(x.max_degree for x in all_graphs(scenario)),
        "pinned": len(g.pinned),
        "lambda_min_H": lam,
    }


def execute(spec: RunSpec) -> dict[str, Any]:
    """Run one (condition, controller, seed) and return its record (JSON-ready)."""
    suite, cond = spec.suite, spec.condition
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # recorded into the result, never raised
        scenario = build_scenario(suite, cond)
        cls = _resolve_class(f"[controllers.{spec.controller.name}]", spec.controller.target)
        controller = cls(describe_agents(scenario), **spec.controller.options)
        rollout = run_rollout(controller, scenario, num_envs=1, seed=spec.seed, stride=suite.stride)
        metrics = {
            k: float(v[0]) for k, v in summarize(rollout, suite.times, suite.window, suite.tol).items()
        }
    facts = graph_facts(scenario)
    k = getattr(controller, "k", None)
    slow = 1.0 / (float(np.min(k)) * facts["lambda_min_H"]) if k is not None else None
    ratio = _sampling_ratio(controller)
    worst = metrics.get(f"tracking_max_after_{suite.sync_after:g}s")
    if worst is None:
        worst = _worst_after(rollout, suite.sync_after)
    diverged_at = float(rollout.diverged_at[0])
    synchronised = bool(np.isnan(diverged_at) and worst is not None and worst <= suite.sync_tol)
    return _jsonable(
        {
            "key": spec.key,
            "content": spec.content(),
            "condition": cond.name,
            "controller": spec.controller.name,
            "seed": spec.seed,
            "controller_config": rollout.config,
            "scenario": {**facts, "dt": scenario.dt, "horizon": scenario.horizon},
            "metrics": metrics,
            "worst_tracking_after_sync_s": worst,
            "synchronised": synchronised,
            "diverged_at": diverged_at,
            "slow_time_constant": slow,
            "sampling_ratio": ratio,
            "warnings": sorted({_short(str(w.message)) for w in caught}),
            "wall_time_s": time.perf_counter() - start,
        }
    )


def _worst_after(rollout: Any, t: float) -> float:
    from baselines.metrics import max_after, network, tracking_error

    return float(max_after(rollout.t, network(tracking_error(rollout)), t)[0])


def _sampling_ratio(controller: Any) -> float | None:
    """max_i dt·(k_z,i/λmin(M_i) + k_i·d_i) for laws with k and k_z (agents.backstepping)."""
    if not (hasattr(controller, "k") and hasattr(controller, "k_z")):
        return None
    from agents.backstepping import sampling_ratio

    return float(np.max(sampling_ratio(controller.specs, controller.k, controller.k_z)))


def _short(message: str, limit: int = 240) -> str:
    return message if len(message) <= limit else message[: limit - 1] + "…"


# ----------------------------------------------------------------------------- the store


RECORD_KEYS = ("key", "content", "condition", "controller", "seed", "metrics", "synchronised", "diverged_at")
"""Keys every run record has (written by :func:`execute`)."""


class RecordError(ValueError):
    """A stored run record is truncated, garbled or not the run's."""


def _lock_folder(out: Path) -> Any:
    """An exclusive lock on output folder ``out`` (the file ``.OUT.lock`` beside it),
    held while the returned file stays open; SuiteError if another process holds it."""
    try:
        import fcntl
    except ImportError:  # no flock on this platform: run unlocked
        return None
    out.parent.mkdir(parents=True, exist_ok=True)
    handle = open(out.parent / f".{out.name}.lock", "a")  # kept open: it is the lock
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BaseException as exc:  # a busy lock, or an interrupt right here: do not leak the file
        handle.close()
        if not isinstance(exc, BlockingIOError):
            raise
        raise SuiteError(
            f"another sync-env benchmark is writing to {out} (it holds {handle.name}); wait for it to "
            "finish or choose another --out"
        ) from None
    return handle


class ResultStore:
    """The output folder: one atomic JSON record per run, and the suite it belongs to.

    Args:
        out: the folder.
        suite: the suite being run.
        fresh: if the folder holds another suite's results, move it aside to
            ``OUT.old-YYYYmmdd-HHMMSS`` instead of stopping.
    """

    def __init__(self, out: Path, suite: Suite, fresh: bool = False) -> None:
        self.out = Path(out)
        self._lock = _lock_folder(self.out)  # held until close() or the process ends
        try:
            self._open(suite, fresh)
        except BaseException:
            self.close()
            raise

    def _open(self, suite: Suite, fresh: bool) -> None:
        manifest = self.out / "suite.json"
        if self.out.exists() and not manifest.exists() and any(self.out.iterdir()):
            raise SuiteError(
                f"{self.out} exists and is not a benchmark folder (no suite.json); nothing was "
                "written: choose another --out"
            )
        if manifest.exists():
            try:
                stored = json.loads(manifest.read_text(encoding="utf-8"))
                if not isinstance(stored, dict) or "digest" not in stored:
                    raise ValueError("no suite digest in it")
            except (OSError, ValueError) as exc:
                if not fresh:
                    raise SuiteError(
                        f"{manifest} is unreadable ({type(exc).__name__}: {exc}), so {self.out} cannot be "
                        "resumed; nothing was written: use --fresh to move the folder aside, or another --out"
                    ) from None
                stored = {}  # moved aside below, as another suite's results are
            if stored.get("digest") != suite.digest:
                if not fresh:
                    raise SuiteError(
                        f"{self.out} holds the results of another suite ({stored.get('name')!r}, digest "
                        f"{str(stored.get('digest'))[:12]}); nothing was overwritten. Use a new --out "
                        f"folder, or --fresh to move the old one aside"
                    )
                aside = self.out.with_name(f"{self.out.name}.old-{datetime.now():%Y%m%d-%H%M%S}")
                os.replace(self.out, aside)
                print(f"moved the previous results to {aside}", file=sys.stderr)
        (self.out / "runs").mkdir(parents=True, exist_ok=True)
        if not manifest.exists():
            write_atomic(
                manifest, _dumps({"name": suite.name, "digest": suite.digest, "suite": suite.normalised()})
            )

    def close(self) -> None:
        """Release the folder's lock (also released when the process ends)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def path(self, key: str) -> Path:
        return self.out / "runs" / f"{key}.json"

    def has(self, key: str) -> bool:
        """A complete record of run ``key`` is stored. A truncated, empty, garbled or
        foreign file is reported and counts as missing, so the run is redone (its new
        record replaces the file atomically)."""
        path = self.path(key)
        if not path.exists():
            return False
        try:
            self.load(key)
        except RecordError as exc:
            print(f"sync-env benchmark: {exc}; running it again", file=sys.stderr)
            return False
        return True

    def load(self, key: str) -> dict[str, Any]:
        """The record of run ``key``; RecordError (naming the file) if it is not one."""
        path = self.path(key)
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise RecordError(f"{path} is not a readable run record ({type(exc).__name__}: {exc})") from None
        missing = [k for k in RECORD_KEYS if not isinstance(record, dict) or k not in record]
        if missing or record.get("key") != key:
            what = f"lacks {missing}" if missing else f"holds run {record.get('key')!r}"
            raise RecordError(f"{path} is not the record of run {key} (it {what})")
        return record

    def save(self, record: dict[str, Any]) -> None:
        write_atomic(self.path(record["key"]), _dumps(record))


# ----------------------------------------------------------------------------- running


def run_suite(
    suite: Suite, store: ResultStore, jobs: int = 1, progress: bool = True
) -> tuple[dict[str, dict[str, Any]], int]:
    """Run every run of ``suite`` not yet in ``store``; return ({key: record}, runs done now).

    Runs that share their content (e.g. "delay = 0" and "ideal") are run once.
    """
    unique: dict[str, RunSpec] = {}
    for spec in suite.runs():
        unique.setdefault(spec.key, spec)
    todo = [s for k, s in unique.items() if not store.has(k)]
    bar = _bar(len(unique), len(unique) - len(todo), progress)
    try:
        if jobs <= 1 or len(todo) <= 1:
            for spec in todo:
                bar.set_postfix_str(
                    f"{spec.controller.name} · {spec.condition.name} · seed {spec.seed}", refresh=False
                )
                store.save(execute(spec))
                bar.update(1)
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = [pool.submit(execute, spec) for spec in todo]
                for fut in as_completed(futures):
                    store.save(fut.result())
                    bar.update(1)
    finally:
        bar.close()
    return {k: store.load(k) for k in unique}, len(todo)


def _bar(total: int, done: int, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(
        total=total, initial=done, unit="run", desc="benchmark", disable=not enabled, dynamic_ncols=True
    )


# ----------------------------------------------------------------------------- reports

BASELINE = "ideal"  # a condition of this name is the reference row of the loss table
SUMMARY_COLUMNS = ("worst_after", "rms_tracking", "rms_sync", "settling", "peak_torque")


def rows(suite: Suite, records: Mapping[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One flat row per (condition, controller, seed), in suite order."""
    out = []
    for spec in suite.runs():
        rec = records[spec.key]
        cond = spec.condition
        row: dict[str, Any] = {
            "condition": cond.name,
            "group": cond.group,
            "sweep": cond.sweep or "",
            "x": cond.x if cond.x is not None else "",
            "controller": spec.controller.name,
            "seed": spec.seed,
            "key": spec.key,
            **{k: rec["scenario"][k] for k in ("m", "max_degree", "pinned", "lambda_min_H", "dt")},
            "slow_time_constant_s": rec["slow_time_constant"],
            "sampling_ratio": rec["sampling_ratio"],
            "synchronised": rec["synchronised"],
            "diverged_at_s": rec["diverged_at"],
            f"worst_tracking_after_{suite.sync_after:g}s": rec["worst_tracking_after_sync_s"],
            **rec["metrics"],
            "wall_time_s": rec["wall_time_s"],
            "warnings": " | ".join(rec["warnings"]),
        }
        out.append(row)
    return out


def write_tables(suite: Suite, table: list[dict[str, Any]], out: Path) -> None:
    """runs.csv and runs.json (every run)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(table[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(table)
    write_atomic(out / "runs.csv", buf.getvalue())
    write_atomic(out / "runs.json", _dumps({"suite": suite.name, "digest": suite.digest, "runs": table}))


def _stats(values: Iterable[Any]) -> tuple[float, float, int]:
    """(mean, std, count) of the finite values."""
    arr = np.array([_num(v) for v in values], dtype=float)
    arr = arr[~np.isnan(arr)]
    if len(arr) and np.all(np.isinf(arr)):
        return math.inf, 0.0, len(arr)
    arr = arr[np.isfinite(arr)]
    if not len(arr):
        return math.nan, math.nan, 0
    return float(arr.mean()), float(arr.std()), len(arr)


def _num(v: Any) -> float:
    if v is None or v == "":
        return math.nan
    return float(v)


def _fmt(mean: float, std: float, count: int, total: int) -> str:
    if count == 0:  # no value: every run diverged
        return "—"
    if math.isinf(mean):  # a settling time: not settled within the run
        return "never"
    text = f"{_g(mean)} ± {_g(std)}" if total > 1 else _g(mean)
    return text if count == total else f"{text} ({count}/{total})"


def _g(x: float) -> str:
    if math.isinf(x):
        return "∞"
    return f"{x:.2g}" if abs(x) < 1e-2 or abs(x) >= 1e4 else f"{x:.3g}"


def aggregate(suite: Suite, table: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (condition, controller): mean ± std over seeds of the summary columns."""
    worst_key = f"worst_tracking_after_{suite.sync_after:g}s"
    settle_key = f"settling_time_{suite.tol:g}"
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in table:
        groups.setdefault((row["condition"], row["controller"]), []).append(row)
    out = []
    for (cond, ctrl), runs in groups.items():
        first = runs[0]
        n = len(runs)
        diverged = [r for r in runs if not math.isnan(_num(r["diverged_at_s"]))]
        entry = {
            "condition": cond,
            "group": first["group"],
            "sweep": first["sweep"],
            "x": first["x"],
            "controller": ctrl,
            "m": first["m"],
            "lambda_min_H": first["lambda_min_H"],
            "slow_time_constant_s": first["slow_time_constant_s"],
            "sampling_ratio": first["sampling_ratio"],
            "runs": n,
            "synchronised": sum(bool(r["synchronised"]) for r in runs),
            "diverged": len(diverged),
            "diverged_at_s": _stats(r["diverged_at_s"] for r in diverged)[0] if diverged else None,
            "warnings": sorted({w for r in runs for w in r["warnings"].split(" | ") if w}),
        }
        for column, key in zip(
            SUMMARY_COLUMNS, (worst_key, "rms_tracking", "rms_sync", settle_key, "peak_torque"), strict=True
        ):
            entry[column] = _stats(r[key] for r in runs)
        entry["plot"] = _stats(r.get(suite.plot_metric) for r in runs)
        out.append(entry)
    return out


def _note(suite: Suite, e: dict[str, Any]) -> str:
    """Why a row did not synchronise, as far as the records tell."""
    notes = []
    if e["diverged"]:
        notes.append(f"diverged at {_g(e['diverged_at_s'])} s ({e['diverged']}/{e['runs']})")
    ratio = e["sampling_ratio"]
    if ratio is not None and ratio >= 1:
        notes.append(f"dt·(k_z/λmin(M) + k·d_i) = {_g(ratio)} ≥ 1: too fast for the 1/dt sampled loop")
    slow = e["slow_time_constant_s"]
    if slow is not None and e["synchronised"] < e["runs"] and slow > 0.2 * suite.horizon:
        notes.append(f"slowest mode 1/(k·λmin(H)) = {_g(slow)} s vs a {suite.horizon:g} s run")
    return "; ".join(notes)


def summary_markdown(
    suite: Suite,
    agg: list[dict[str, Any]],
    command: str,
    records: Mapping[str, dict[str, Any]],
    total_runs: int,
    plots: Sequence[Path] = (),
) -> str:
    """summary.md: the loss-of-synchronisation table, then one table per group."""
    unique_runs = len(records)
    compute = sum(float(r["wall_time_s"]) for r in records.values())
    lines = [
        f"# Controller benchmark: {suite.name}{' (quick)' if suite.quick else ''}",
        "",
        suite.description,
        "",
        f"{total_runs} runs: up to {len(suite.controllers)} controllers × {len(suite.conditions)} "
        f"conditions × {len(suite.seeds)} seeds (seeds {list(suite.seeds)}; a condition may name a "
        f"subset of the controllers). Each run is {suite.horizon:g} s on the `{suite.scenario}` preset "
        "with the suite's overrides. Entries are mean ± std over seeds; (k/n) marks an entry where "
        "only k of n runs give a value (the others diverged).",
        "",
        f"A run *keeps synchronisation* when it never diverges and max_i ‖q_i − q0‖∞ stays ≤ "
        f"{suite.sync_tol:g} rad from t = {suite.sync_after:g} s to the end.",
        "",
        f"Reproduce: `{command}`. The {total_runs} rows come from {unique_runs} distinct runs (equal "
        f"scenarios share one) that took {_g(compute)} s of wall-clock in total, summed over runs.",
        "",
    ]
    by_name = {(e["condition"], e["controller"]): e for e in agg}
    if suite.sweeps:
        ctrls = list(suite.controllers)
        lines += [
            "## Where each law loses synchronisation",
            "",
            "Along each sweep, in the listed order: the first value at which most seeds lose "
            "synchronisation. The first row is the reference condition without imperfections.",
            "",
        ]
        lines += ["| sweep | " + " | ".join(ctrls) + " |", "|---" * (len(ctrls) + 1) + "|"]
        if BASELINE in {c.name for c in suite.conditions}:
            cells = [by_name.get((BASELINE, c)) for c in ctrls]
            text = [f"in sync {e['synchronised']}/{e['runs']}" if e else "—" for e in cells]
            lines.append(f"| {BASELINE} (reference) | " + " | ".join(text) + " |")
        for sw in suite.sweeps:
            cells = []
            for c in ctrls:
                pts = [by_name.get((name, c)) for name in sw.conditions]
                pts = [p for p in pts if p is not None]
                cells.append(_loss_point(pts) if pts else "—")
            lines.append(f"| {sw.name}: {sw.label} | " + " | ".join(cells) + " |")
        lines.append("")
    headers = [
        "condition",
        "controller",
        "m",
        "λmin(H)",
        f"max err after {suite.sync_after:g} s (rad)",
        f"RMS err {suite.window[0]:g}–{suite.window[1]:g} s (rad)",
        "RMS sync (rad)",
        f"settle to {suite.tol:g} rad (s)",
        "peak |τ| (N·m)",
        "in sync",
        "why not",
    ]
    seen_groups: list[str] = []
    for e in agg:
        if e["group"] not in seen_groups:
            seen_groups.append(e["group"])
    for group in seen_groups:
        lines += [f"## {group}", "", "| " + " | ".join(headers) + " |", "|---" * len(headers) + "|"]
        for e in (e for e in agg if e["group"] == group):
            cells = [
                e["condition"],
                e["controller"],
                str(e["m"]),
                _g(e["lambda_min_H"]),
                *(_fmt(*e[c], e["runs"]) for c in SUMMARY_COLUMNS),
                f"{e['synchronised']}/{e['runs']}",
                _note(suite, e),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if plots:
        lines += ["## Degradation curves", ""]
        lines += [f"![{p.stem}]({p.as_posix()})" for p in plots]
        lines.append("")
    return "\n".join(lines)


def _loss_point(points: list[dict[str, Any]]) -> str:
    """'kept throughout' or 'lost at x = X (kept up to Y)' along a sweep's order."""
    for k, p in enumerate(points):
        if p["synchronised"] * 2 < p["runs"]:  # most seeds lost it
            kept = f" (kept at {_xlabel(points[k - 1])})" if k else " (already at the first value)"
            return f"lost at {_xlabel(p)}{kept}"
    return f"kept up to {_xlabel(points[-1])}"


def _xlabel(p: dict[str, Any]) -> str:
    return _g(float(p["x"])) if p["x"] != "" and p["x"] is not None else p["condition"]


def plot_sweeps(suite: Suite, agg: list[dict[str, Any]], out: Path) -> list[Path]:
    """One PNG per sweep group: the plot metric (mean ± std over seeds) against x."""
    if not suite.sweeps:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_name = {(e["condition"], e["controller"]): e for e in agg}
    groups: dict[str, list[Sweep]] = {}
    for sw in suite.sweeps:
        groups.setdefault(sw.group, []).append(sw)
    unit = metric_unit(suite.plot_metric)
    paths = []
    for group, sweeps in groups.items():
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        colours = iter(plt.get_cmap("tab10").colors)
        finite_max = 0.0
        diverged_pts: list[tuple[float, Any]] = []
        for sw in sweeps:
            for ctrl in suite.controllers:
                pts = [by_name.get((name, ctrl)) for name in sw.conditions]
                pts = [p for p in pts if p is not None and p["x"] != ""]
                if not pts:
                    continue
                colour = next(colours)
                x = np.array([float(p["x"]) for p in pts])
                mean = np.array([p["plot"][0] for p in pts])
                std = np.array([p["plot"][1] for p in pts])
                label = ctrl if len(sweeps) == 1 else f"{sw.name} · {ctrl}"
                ax.errorbar(x, mean, yerr=std, marker="o", capsize=3, color=colour, label=label)
                if np.isfinite(mean).any():
                    finite_max = max(finite_max, float(np.nanmax(mean)))
                diverged_pts += [(float(p["x"]), colour) for p in pts if p["diverged"] * 2 >= p["runs"]]
        top = finite_max * 3 if finite_max > 0 else 1.0
        for k, (xd, colour) in enumerate(diverged_pts):
            ax.plot(
                [xd],
                [top],
                marker="x",
                markersize=9,
                color=colour,
                linestyle="none",
                label="diverged (most seeds)" if k == 0 else None,
            )
        if suite.plot_metric.startswith("tracking_max_after"):
            ax.axhline(
                suite.sync_tol,
                color="grey",
                linestyle="--",
                linewidth=1,
                label=f"sync threshold {suite.sync_tol:g} rad",
            )
        ax.set_yscale("log")
        if sweeps[0].x_log:
            xs = _sweep_x(sweeps, by_name)
            if min(xs) > 0:
                ax.set_xscale("log")
            else:  # a zero on a log axis: linear near 0, logarithmic beyond
                ax.set_xscale("symlog", linthresh=min((x for x in xs if x > 0), default=1.0))
                ax.set_xlim(left=0.0)
        ax.set_xlabel(sweeps[0].label)
        ax.set_ylabel(_metric_label(suite.plot_metric, unit))
        ax.set_title(f"{group}: mean ± std over {len(suite.seeds)} seeds")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / "plots" / f"{_slug(group)}.png"
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=120)
        plt.close(fig)
        write_atomic(path, buf.getvalue())
        paths.append(path)
    return paths


def _sweep_x(sweeps: Sequence[Sweep], by_name: Mapping[tuple[str, str], Any]) -> list[float]:
    names = {name for s in sweeps for name in s.conditions}
    return [float(e["x"]) for (name, _), e in by_name.items() if name in names and e["x"] != ""] or [1.0]


def _metric_label(key: str, unit: str) -> str:
    """An axis label for a summarize() key, e.g. "max_i ‖q_i − q0‖∞ after 3 s (rad)"."""
    for prefix, text in (
        ("tracking_max_after_", "max_i ‖q_i − q0‖∞ after {} s"),
        ("tracking_at_", "max_i ‖q_i − q0‖∞ at {} s"),
    ):
        if key.startswith(prefix):
            label = text.format(key[len(prefix) : -1])
            break
    else:
        label = METRICS[key][1] if key in METRICS else key
    return f"{label} ({unit})" if unit else label


# ----------------------------------------------------------------------------- helpers


def _jsonable(obj: Any) -> Any:
    """Plain JSON types; non-finite floats become the strings "inf", "-inf", "nan"."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else str(float(obj))
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if obj is None or isinstance(obj, str):
        return obj
    return repr(obj)


def _dumps(obj: Any) -> str:
    return json.dumps(_jsonable(obj), indent=1, ensure_ascii=False, sort_keys=False) + "\n"


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(_jsonable(obj), sort_keys=True).encode()).hexdigest()


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-") or "plot"


# ----------------------------------------------------------------------------- CLI


def _missing_optional(progress: bool, plots: bool) -> str | None:
    """Say what to install before any run starts, rather than fail at the end."""
    import importlib.util

    needs = [("tqdm", "the progress bar", "--no-progress")] if progress else []
    needs += [("matplotlib", "the degradation plots", "--no-plots")] if plots else []
    for module, what, flag in needs:
        if importlib.util.find_spec(module) is None:
            return f"{what} need {module}: pip install 'sync-env[plot]' (or pass {flag})"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """``sync-env benchmark``; an interrupt anywhere exits with 130 and one line (every
    file is written atomically, so finished runs are kept)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("\nsync-env benchmark: interrupted; finished runs are kept", file=sys.stderr)
        return 130


def _main(argv: Sequence[str] | None) -> int:
    parser = argparse.ArgumentParser(
        prog="sync-env benchmark",
        description="Benchmark controllers across imperfect conditions (see baselines/benchmark.py).",
    )
    parser.add_argument(
        "--suite", default="default", help="suite TOML file, or a packaged suite name (default)"
    )
    parser.add_argument("--out", type=Path, help="output folder (default results/benchmark/<suite>[-quick])")
    parser.add_argument("--quick", action="store_true", help="the suite's seconds-long [quick] version")
    parser.add_argument("--fresh", action="store_true", help="move another suite's results in --out aside")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-plots", action="store_true", help="skip the degradation-curve plots")
    parser.add_argument("--list", action="store_true", help="list the suite's conditions and exit")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    missing = _missing_optional(progress=not args.no_progress, plots=not args.no_plots and not args.list)
    if missing:
        print(f"sync-env benchmark: {missing}", file=sys.stderr)
        return 2
    try:
        suite = load_suite(args.suite, quick=args.quick)
    except SuiteError as exc:
        print(f"sync-env benchmark: {exc}", file=sys.stderr)
        return 2
    if args.list:
        for cond in suite.conditions:
            print(f"{cond.group:>14} | {cond.name} | {', '.join(cond.controllers)}")
        print(f"{len(suite.runs())} runs")
        return 0
    out = args.out or Path("results") / "benchmark" / (suite.name + ("-quick" if suite.quick else ""))
    try:
        store = ResultStore(out, suite, fresh=args.fresh)
    except SuiteError as exc:
        print(f"sync-env benchmark: {exc}", file=sys.stderr)
        return 2
    # a kill (SIGTERM) stops like Ctrl-C: every file is written atomically, so stopping
    # anywhere keeps each finished record whole
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        return _run_and_report(suite, store, args, argv, out)
    finally:
        signal.signal(signal.SIGTERM, previous)
        store.close()


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _run_and_report(
    suite: Suite, store: ResultStore, args: argparse.Namespace, argv: Sequence[str] | None, out: Path
) -> int:
    """Run what ``store`` lacks, then write the tables, plots and summary (exit code)."""
    start = time.perf_counter()
    try:
        records, done = run_suite(suite, store, jobs=args.jobs, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: finished runs are kept in {out}/runs; run the same command to resume",
            file=sys.stderr,
        )
        return 130
    wall = time.perf_counter() - start
    try:
        table = rows(suite, records)
        write_tables(suite, table, out)
        agg = aggregate(suite, table)
        command = " ".join(["sync-env benchmark", *(argv if argv is not None else sys.argv[1:])])
        plots = [] if args.no_plots else plot_sweeps(suite, agg, out)
        summary = summary_markdown(
            suite, agg, command, records, len(table), [p.relative_to(out) for p in plots]
        )
        write_atomic(out / "summary.md", summary)
    except KeyboardInterrupt:  # every file is written atomically: each is old or new, never half
        print(
            f"\ninterrupted while writing the report: all {len(records)} runs are kept in {out}/runs; "
            "run the same command to write it",
            file=sys.stderr,
        )
        return 130
    print(f"{done} runs done now, {len(records) - done} read back; {len(table)} rows in {wall:.1f} s")
    print(f"wrote {out / 'summary.md'}, runs.csv, runs.json" + (f" and {len(plots)} plots" if plots else ""))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
