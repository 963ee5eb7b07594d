"""The suite: a TOML file read, checked and expanded into its runs.

Every key is checked (an unknown one is an error); sweeps expand into one condition per
value; every condition's scenario is built (:func:`sync_env.baselines.scenarios.build_scenario`)
before anything runs, and each run's record key hashes what its numbers depend on.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib
import inspect
import math
import os
import sys
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sync_env.agents.base import Controller
from sync_env.agents.rbf import RBFAdaptiveController
from sync_env.agents.rbf_network import LEADER_NETWORKS, NETWORKS, leader_region_network
from sync_env.agents.registry import class_paths
from sync_env.baselines.metrics import METRICS
from sync_env.baselines.output import json_text, jsonable
from sync_env.baselines.scenarios import build_scenario

from sync_env import graph as graphs
from sync_env.scenario import PRESETS, Scenario
from sync_env.spec import describe_agents

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

SUITES = Path(__file__).resolve().parent.parent / "suites"  # the packaged suite files
RECORD_VERSION = 2  # 2: records carry the predicted and measured convergence rates


def controller_targets() -> dict[str, str]:
    """The laws of the agents registry a suite can name by ``class``: those whose name
    fixes no option, name -> "module:Class" (a record's key hashes the target)."""
    return class_paths()


class SuiteError(ValueError):
    """A suite file, or an output folder, that cannot be used as it is."""


# ----------------------------------------------------------------------------- the suite


@dataclass(frozen=True)
class ControllerSpec:
    """A controller of the suite: ``target`` ("module:Class") built with ``options``.

    An RBF law's ``network`` may name a network placed on the run's scenario's leader
    (a key of :data:`sync_env.agents.rbf_network.LEADER_NETWORKS`, e.g. "leader-structured"),
    built when the run starts; the options keep the name, so the record key hashes it
    with the scenario it is placed on.
    """

    name: str
    target: str
    options: dict[str, Any]

    def build(self, scenario: Scenario) -> Controller:
        """The controller for ``scenario``'s followers: the gains the scenario names for
        this law (``Scenario.laws``, from :data:`sync_env.presets.LAWS`) under the suite's
        own options."""
        cls = resolve_class(f"[controllers.{self.name}]", self.target)
        alias = {target: name for name, target in class_paths().items()}.get(self.target)
        options = {**scenario.laws.get(alias or "", {}), **self.options}
        if _is_rbf(cls) and options.get("network") in LEADER_NETWORKS:
            options["network"] = leader_region_network(scenario, options["network"])
        return cls(describe_agents(scenario), **options)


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
    """A validated suite (the file's keys: see :mod:`sync_env.baselines.benchmark`)."""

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
    rate_groups: tuple[str, ...] = ()  # condition groups whose convergence rates the summary compares

    def normalised(self) -> dict[str, Any]:
        """Everything that defines the suite's runs, JSON-ready (hashes the folder)."""
        return jsonable(dataclasses.asdict(self))

    @property
    def digest(self) -> str:
        return _digest(self.normalised())

    def scenario_for(self, cond: Condition) -> Scenario:
        """The condition's scenario: the suite's preset, the overrides, the suite's horizon."""
        return build_scenario(self.scenario, cond.overrides, horizon=self.horizon)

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
    "rate_groups": list,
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
        packaged = SUITES / f"{source}.toml"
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
    head, limits = _suite_head(data, quick)
    settings = _settings(head)
    controllers = _parse_controllers(data.get("controllers", {}))
    conditions, sweeps = _parse_conditions(data, dict(head.get("overrides", {})), controllers, limits)
    suite = Suite(
        **settings,
        sync_tol=_positive("[suite] sync_tol", head.get("sync_tol", 0.05)),
        controllers=controllers,
        conditions=conditions,
        sweeps=sweeps,
        quick=quick,
        rate_groups=_rate_groups(head.get("rate_groups", []), conditions),
    )
    for cond in suite.conditions:  # every scenario must build before anything runs
        try:
            suite.digests[cond.name] = scenario_digest(suite.scenario_for(cond))
        except (ValueError, TypeError) as exc:
            raise SuiteError(f"condition {cond.name!r}: {exc}") from None
    _check_controllers_build(suite)
    return suite


def _check_controllers_build(suite: Suite) -> None:
    """Every controller builds, with its options, on the first condition it runs on: a
    gain such as ``k = 'fast'`` is an error here, not in every run."""
    for name, spec in suite.controllers.items():
        cond = next((c for c in suite.conditions if name in c.controllers), None)
        if cond is None:
            continue
        try:
            with warnings.catch_warnings():  # a run records its warnings; here only errors count
                warnings.simplefilter("ignore")
                spec.build(suite.scenario_for(cond))
        except (ValueError, TypeError) as exc:
            raise SuiteError(
                f"[controllers.{name}] does not build on condition {cond.name!r}: {exc}"
            ) from None


def _suite_head(data: Mapping[str, Any], quick: bool) -> tuple[dict[str, Any], tuple[int | None, int | None]]:
    """The [suite] table (with [quick] applied if asked) and the quick version's
    (max_values, max_followers) limits on sweeps."""
    head = dict(data.get("suite", {}))
    _check_keys("[suite]", head, SUITE_KEYS)
    for key in ("name", "seeds", "horizon"):
        if key not in head:
            raise SuiteError(f"[suite] needs '{key}'")
    if not quick:
        return head, (None, None)
    q = dict(data.get("quick", {}))
    _check_keys("[quick]", q, QUICK_KEYS)
    limits = q.pop("max_values", None), q.pop("max_followers", None)
    head.update(q)
    return head, limits


def _settings(head: Mapping[str, Any]) -> dict[str, Any]:
    """The checked [suite] settings, as Suite fields (all but sync_tol)."""
    horizon = _positive("[suite] horizon", head["horizon"])
    seeds = _seeds(head["seeds"])
    scenario = head.get("scenario", "paper")
    if scenario not in PRESETS:
        raise SuiteError(f"[suite] scenario must be a preset, one of {sorted(PRESETS)}, got {scenario!r}")
    stride = head.get("stride", 1)
    if stride < 1:
        raise SuiteError(f"[suite] stride must be >= 1, got {stride}")
    times, window, sync_after = _sample_times(head, horizon)
    tol = _positive("[suite] tol", head.get("tol", 1e-3))
    plot_metric = head.get("plot_metric", f"tracking_max_after_{sync_after:g}s")
    metric_keys = summary_keys(times, tol)
    if plot_metric not in metric_keys:
        raise SuiteError(f"[suite] plot_metric {plot_metric!r} is not one of the run's metrics {metric_keys}")
    return {
        "name": _plain_name(head["name"]),
        "description": head.get("description", ""),
        "scenario": scenario,
        "seeds": seeds,
        "horizon": horizon,
        "stride": int(stride),
        "times": times,
        "window": window,
        "tol": tol,
        "sync_after": sync_after,
        "plot_metric": plot_metric,
    }


def _plain_name(name: str) -> str:
    """[suite] name: the default output folder is results/benchmark/NAME, so a plain
    folder name (no path separators, not "." or "..", at most 200 bytes)."""
    if (
        not name
        or name in (".", "..")
        or any(c in name for c in "/\\\0")
        or name != name.strip()
        or len(name.encode("utf-8")) > 200
    ):
        raise SuiteError(
            f"[suite] name must be a plain folder name (no '/' or '\\', not '.' or '..', no surrounding "
            f"spaces, at most 200 bytes): it names the output folder results/benchmark/NAME; got {name!r}"
        )
    return name


def _rate_groups(raw: list[Any], conditions: Sequence[Condition]) -> tuple[str, ...]:
    """[suite] rate_groups: names of condition groups (each must exist)."""
    groups = {c.group for c in conditions}
    if not all(isinstance(g, str) for g in raw):
        raise SuiteError(f"[suite] rate_groups must be a list of condition group names, got {raw!r}")
    unknown = [g for g in raw if g not in groups]
    if unknown:
        raise SuiteError(
            f"[suite] rate_groups names unknown group(s) {unknown}; the groups are {sorted(groups)}"
        )
    return tuple(raw)


def _seeds(raw: list[Any]) -> tuple[int, ...]:
    seeds = tuple(raw)
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise SuiteError(f"[suite] seeds must be a non-empty list of integers >= 0, got {raw}")
    if len(set(seeds)) != len(seeds):
        raise SuiteError(f"[suite] seeds has repeats: {list(seeds)}")
    return seeds


def _sample_times(
    head: Mapping[str, Any], horizon: float
) -> tuple[tuple[float, ...], tuple[float, float], float]:
    """(times, window, sync_after), s, each within the horizon."""
    times = _numbers("[suite] times", head.get("times", [horizon / 2]))
    window = _numbers("[suite] window", head.get("window", [horizon / 2, horizon]))
    (sync_after,) = _numbers("[suite] sync_after", [head.get("sync_after", horizon / 2)])
    for label, values in (("times", times), ("window", window), ("sync_after", (sync_after,))):
        if not all(0 <= t <= horizon for t in values):
            raise SuiteError(f"[suite] {label} {list(values)} s must lie within the horizon [0, {horizon}] s")
    if len(window) != 2 or not window[0] < window[1]:
        raise SuiteError(f"[suite] window must be [start, end] s with start < end, got {list(window)}")
    return times, (window[0], window[1]), sync_after


def _parse_conditions(
    data: Mapping[str, Any],
    common: Mapping[str, Any],
    controllers: Mapping[str, ControllerSpec],
    limits: tuple[int | None, int | None],
) -> tuple[tuple[Condition, ...], tuple[Sweep, ...]]:
    """Every condition in file order (single ones, then each sweep's points; names
    unique) and the sweeps."""
    conditions = [
        _parse_condition(k, raw, common, controllers) for k, raw in enumerate(data.get("conditions", []))
    ]
    sweeps = [
        _parse_sweep(k, raw, common, controllers, *limits) for k, raw in enumerate(data.get("sweeps", []))
    ]
    for _, points in sweeps:
        conditions.extend(points)
    seen: set[str] = set()
    for cond in conditions:
        if cond.name in seen:
            raise SuiteError(f"two conditions are named {cond.name!r}: names must be unique")
        seen.add(cond.name)
    if not conditions:
        raise SuiteError("the suite has no [[conditions]] and no [[sweeps]]: nothing to run")
    return tuple(conditions), tuple(sweep for sweep, _ in sweeps)


def _parse_condition(
    k: int, raw: Any, common: Mapping[str, Any], controllers: Mapping[str, ControllerSpec]
) -> Condition:
    where = f"[[conditions]] #{k + 1}"
    if not isinstance(raw, dict):
        raise SuiteError(f"{where} must be a table")
    _check_keys(where, raw, CONDITION_KEYS)
    if "name" not in raw:
        raise SuiteError(f"{where} needs a 'name'")
    names = _controller_names(f"condition {raw['name']!r}", raw.get("controllers"), controllers)
    overrides = _merge(common, raw.get("overrides", {}))
    return Condition(raw["name"], raw.get("group", "conditions"), overrides, names)


def summary_keys(times: Sequence[float], tol: float) -> list[str]:
    """The keys :func:`sync_env.baselines.metrics.summarize` returns for these times and tolerance."""
    keys = [f"tracking_at_{t:g}s" for t in times] + [f"tracking_max_after_{t:g}s" for t in times]
    keys.append(f"settling_time_{tol:g}")
    keys += [k for k in METRICS if k not in ("tracking_at", "tracking_max_after", "settling_time")]
    return [*keys, "diverged"]


def _parse_controllers(raw: Mapping[str, Any]) -> dict[str, ControllerSpec]:
    if not raw:
        raise SuiteError("the suite names no controllers: add a [controllers.NAME] table with a 'class'")
    targets = controller_targets()
    out = {}
    for name, table in raw.items():
        if not isinstance(table, dict) or "class" not in table:
            raise SuiteError(f"[controllers.{name}] needs a 'class' ({', '.join(targets)} or 'module:Class')")
        options = {k: v for k, v in table.items() if k != "class"}
        target = targets.get(table["class"], table["class"])
        cls = resolve_class(f"[controllers.{name}]", target)
        try:
            inspect.signature(cls).bind(None, **options)
        except TypeError as exc:
            params = [p for p in inspect.signature(cls).parameters if p != "specs"]
            raise SuiteError(f"[controllers.{name}]: {exc}; {cls.__name__} takes {params}") from None
        if _is_rbf(cls) and "network" in options:
            _check_network(f"[controllers.{name}]", options["network"])
        out[name] = ControllerSpec(name, target, options)
    return out


def _is_rbf(cls: type) -> bool:
    return isinstance(cls, type) and issubclass(cls, RBFAdaptiveController)


def _check_network(where: str, network: Any) -> None:
    """An RBF law's ``network``: a preset of :data:`sync_env.agents.rbf_network.NETWORKS` or a network
    placed on the scenario's leader (:data:`sync_env.agents.rbf_network.LEADER_NETWORKS`)."""
    if not (isinstance(network, str) and (network in NETWORKS or network in LEADER_NETWORKS)):
        raise SuiteError(
            f"{where} network {network!r} is neither an RBF network preset {sorted(NETWORKS)} "
            f"nor a network placed on the scenario's leader {sorted(LEADER_NETWORKS)}"
        )


def resolve_class(where: str, target: str) -> type:
    module, _, attr = target.partition(":")
    if not attr:
        raise SuiteError(
            f"{where} class {target!r} must be one of {list(controller_targets())} or 'module:Class'"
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
        return jsonable(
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
        return content_key(self.content())


def content_key(content: Any) -> str:
    """A run's record key: the digest of its content (:meth:`RunSpec.content`)."""
    return _digest(content)[:20]


def record_digest(record: Mapping[str, Any]) -> str:
    """The digest a stored record carries: sha256 of all its other fields."""
    return _digest({k: v for k, v in record.items() if k != "digest"})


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


def _digest(obj: Any) -> str:
    """sha256 of ``obj``'s compact, key-sorted JSON (record keys and suite digests)."""
    return hashlib.sha256(json_text(obj, indent=None, sort_keys=True).encode()).hexdigest()
