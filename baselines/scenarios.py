"""The one scenario builder of the experiment commands: a preset plus overrides.

``simulate``, ``reproduce``, ``evaluate``, ``train`` and ``benchmark`` all build their
scenario with :func:`build_scenario`. Overrides are any
:class:`sync_env.scenario.Scenario` field; nested options (``noise``, ``delay``,
``loss``, ``friction``, ``mismatch``, ``initial``, ``reward``, ``broadcast``) are tables
(dicts) of their fields, and these are built from tables, as a benchmark suite file
writes them:

- ``graph = {kind, m, pinned, weight, gain, seed, average_degree, branching}`` (kinds:
  paper, ring, line, star, complete, random; directed: directed_ring, directed_tree
  (``branching``), random_digraph (``seed``, ``average_degree`` = mean in-degree));
- ``leader = {kind = "sinusoid" | "point_to_point" | "paper", …}`` (a per-joint field
  given as one number applies to every joint);
- ``disturbances = [{kind = "step" | "impulse" | "sinusoid" | "noise", …}]``;
- ``topology = [{t, graph}]`` (a switching schedule);
- ``robots`` / ``nominal_robots`` = a table or a list of tables of the preset model's
  parameter fields (``model.params_type``: TwoLinkParams, PlanarArmParams, URDFParams).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from sync_env import graph as graphs
from sync_env.leader import PaperLeader, PointToPointLeader, SinusoidLeader
from sync_env.perturbations import DISTURBANCES
from sync_env.robot import TwoLinkParams
from sync_env.scenario import Scenario, make_scenario
from sync_env.topology import TopologySchedule


def build_scenario(
    preset: str | Scenario = "paper",
    overrides: Mapping[str, Any] | None = None,
    mass_mismatch: float = 0.0,
    **fields: Any,
) -> Scenario:
    """``preset`` with ``overrides`` (tables, see the module docstring) and ``fields``
    (values used as they are, e.g. ``horizon``); ``mass_mismatch``: plant masses =
    nominal × (1 + this), 0 leaves the preset's plant alone."""
    tables = copy.deepcopy(dict(overrides or {}))
    if mass_mismatch != 0:
        tables["mismatch"] = {**tables.get("mismatch", {}), "mass": mass_mismatch}
    base = make_scenario(preset)
    built = dict(fields)
    if "graph" in tables:
        built["graph"] = build_graph(tables.pop("graph"), base.num_followers)
    m = built.get("graph", base.graph).num_followers
    if "topology" in tables:
        built["topology"] = build_topology(tables.pop("topology"), m)
    if "leader" in tables:
        built["leader"] = build_leader(tables.pop("leader"), base.n_dof)
    if "disturbances" in tables:
        built["disturbances"] = build_disturbances(tables.pop("disturbances"))
    for key in ("robots", "nominal_robots"):
        if key in tables:
            built[key] = build_robots(key, tables.pop(key), base.model.params_type)
    return make_scenario(base, **tables, **built)


GRAPH_KINDS = (
    "paper",
    "ring",
    "line",
    "star",
    "complete",
    "random",
    "directed_ring",
    "directed_tree",
    "random_digraph",
)
_RANDOM_KINDS = {"random": graphs.random_connected, "random_digraph": graphs.random_digraph}
_REGULAR_KINDS = {
    "ring": graphs.ring,
    "line": graphs.line,
    "star": graphs.star,
    "complete": graphs.complete,
    "directed_ring": graphs.directed_ring,
    "directed_tree": graphs.directed_tree,
}


def build_graph(spec: Any, default_m: int) -> graphs.Graph:
    """A Graph from ``{kind, m, pinned, weight, gain, seed, average_degree, branching}``."""
    if not isinstance(spec, Mapping) or "kind" not in spec:
        raise ValueError(f"graph must be a table with a 'kind' (one of {list(GRAPH_KINDS)}), got {spec!r}")
    opts = dict(spec)
    kind = opts.pop("kind")
    if kind == "paper":
        if opts:
            raise ValueError(f"graph kind 'paper' takes no options, got {sorted(opts)}")
        return graphs.paper_graph()
    allowed = {"m", "pinned", "weight", "gain"}
    if kind in _RANDOM_KINDS:
        allowed = (allowed - {"weight"}) | {"seed", "average_degree"}
    if kind == "directed_tree":
        allowed.add("branching")
    unknown = sorted(set(opts) - allowed)
    if kind not in GRAPH_KINDS or unknown:
        what = f"unknown graph kind {kind!r}" if kind not in GRAPH_KINDS else f"unknown option(s) {unknown}"
        raise ValueError(f"{what}; graph kinds are {list(GRAPH_KINDS)}, {kind!r} takes {sorted(allowed)}")
    m = opts.pop("m", default_m)
    if not isinstance(m, int) or isinstance(m, bool) or m < 1:
        raise ValueError(f"graph m must be a positive integer, got {m!r}")
    if kind in _RANDOM_KINDS:
        return _RANDOM_KINDS[kind](m, seed=opts.pop("seed", 0), **opts)
    return _REGULAR_KINDS[kind](m, **opts)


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


def build_robots(key: str, spec: Any, params_type: type = TwoLinkParams) -> tuple[Any, ...]:
    """Robot parameters of type ``params_type`` (the model's) from a table or a list of
    tables of its fields (lists, per-link values, become tuples)."""
    items = [spec] if isinstance(spec, Mapping) else spec
    name = params_type.__name__
    if not isinstance(items, list) or not all(isinstance(r, Mapping) for r in items):
        raise ValueError(f"{key} must be a table or a list of tables of {name} fields, got {spec!r}")
    return tuple(
        params_type(**{k: tuple(v) if isinstance(v, list) else v for k, v in r.items()}) for r in items
    )
