"""``sync-env benchmark``: controllers × conditions × seeds, from a declarative sweep file.

A suite file (TOML) names the base scenario, the controllers, single conditions and
sweeps (one option, or several tied together, over a list of values). Every run is
one controller on one condition with one seed, rolled out by the shared runner
(:func:`sync_env.baselines.runner.run`) and scored by the shared metrics
(:func:`sync_env.baselines.metrics.summarize`). The default suite ships with the package
(``baselines/suites/default.toml``); ``--quick`` runs a seconds-long smoke version.

The package, by concern: :mod:`~sync_env.baselines.benchmark.suite` reads the file and expands
it into runs, :mod:`~sync_env.baselines.benchmark.store` keeps their records on disk,
:mod:`~sync_env.baselines.benchmark.runner` runs them, :mod:`~sync_env.baselines.benchmark.report` writes
the tables, summary and plots, and :mod:`~sync_env.baselines.benchmark.cli` is the command.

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
                   plot_metric (a key of sync_env.baselines.metrics.summarize), rate_groups
                   (condition groups whose measured convergence rates the summary
                   sets against the laws' predicted ones)
    [suite.overrides]  Scenario overrides applied to every condition
    [controllers.NAME] class (a law of agents.CONTROLLERS: "backstepping", "rbf", "pd",
                   "pid", "computed-torque";
                   or "module:Class") and the class's keyword arguments; an RBF
                   law's network is a preset name ("working") or a network placed
                   on each run's leader ("leader", "leader-structured":
                   sync_env.agents.rbf_network.leader_region_network)
    [[conditions]] name, group, overrides, controllers (names; default all)
    [[sweeps]]     name, group, label (x axis, with unit), paths (option paths such as
                   "delay.steps" or "graph.m"), values, factors (per path, default 1),
                   x_factor (plotted x = value × x_factor), x_log, base (overrides),
                   controllers
    [quick]        horizon, seeds, times, window, sync_after, plot_metric, max_values,
                   max_followers

A suite is code: ``class = "module:Class"`` imports that module. Its ``name`` must be a
plain folder name, and every controller must build with its options when it loads.

Scenario overrides are any :class:`sync_env.scenario.Scenario` field, in the table
language of :mod:`sync_env.baselines.scenarios` (graphs, leaders, disturbances, switching
topologies and robots built from tables).
"""

from __future__ import annotations

from sync_env.baselines.benchmark.cli import main
from sync_env.baselines.benchmark.report import aggregate, plot_sweeps, rows, summary_markdown, write_tables
from sync_env.baselines.benchmark.runner import execute, graph_facts, run_suite
from sync_env.baselines.benchmark.store import RecordError, ResultStore
from sync_env.baselines.benchmark.suite import (
    Condition,
    ControllerSpec,
    RunSpec,
    Suite,
    SuiteError,
    Sweep,
    controller_targets,
    load_suite,
    parse_suite,
    scenario_digest,
    summary_keys,
)

__all__ = [
    "Condition",
    "ControllerSpec",
    "RecordError",
    "ResultStore",
    "RunSpec",
    "Suite",
    "SuiteError",
    "Sweep",
    "aggregate",
    "controller_targets",
    "execute",
    "graph_facts",
    "load_suite",
    "main",
    "parse_suite",
    "plot_sweeps",
    "rows",
    "run_suite",
    "scenario_digest",
    "summary_keys",
    "summary_markdown",
    "write_tables",
]
