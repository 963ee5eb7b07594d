"""``sync-env benchmark``: the command line (see :mod:`sync_env.baselines.benchmark`)."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sync_env.baselines import progress
from sync_env.baselines.arguments import CommandParser, folder_path, positive_int
from sync_env.baselines.benchmark.report import aggregate, plot_sweeps, rows, summary_markdown, write_tables
from sync_env.baselines.benchmark.runner import run_suite
from sync_env.baselines.benchmark.store import ResultStore
from sync_env.baselines.benchmark.suite import Suite, SuiteError, load_suite
from sync_env.baselines.output import write_atomic

from sync_env.extras import require


def _require_extras(args: argparse.Namespace) -> bool:
    """Check the extras this run needs before any run starts, rather than fail at the end;
    returns whether to show the progress bar (a missing tqdm only drops the bar)."""
    if args.executor == "ray":
        require("ray", ["ray"], "--executor ray", "leave out --executor ray")
    if not args.no_plots and not args.list:
        require("plot", ["matplotlib"], "the degradation plots", "pass --no-plots")
    return progress.wanted("sync-env benchmark", not args.no_progress and not args.list)


def main(argv: Sequence[str] | None = None) -> int:
    """``sync-env benchmark``; an interrupt anywhere exits with 130 and one line (every
    file is written atomically, so finished runs are kept)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("\nsync-env benchmark: interrupted; finished runs are kept", file=sys.stderr)
        return 130


def _main(argv: Sequence[str] | None) -> int:
    parser = CommandParser(
        prog="sync-env benchmark",
        description="Benchmark controllers across imperfect conditions (see baselines/benchmark/).",
    )
    parser.add_argument(
        "--suite", default="default", help="suite TOML file, or a packaged suite name (default)"
    )
    parser.add_argument(
        "--out", type=folder_path, help="output folder (default results/benchmark/<suite>[-quick])"
    )
    parser.add_argument("--quick", action="store_true", help="the suite's seconds-long [quick] version")
    parser.add_argument("--fresh", action="store_true", help="move another suite's results in --out aside")
    parser.add_argument("--jobs", type=positive_int, default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--executor",
        choices=("process", "ray"),
        default="process",
        help="run records in local processes (--jobs) or as Ray tasks (extra 'ray')",
    )
    parser.add_argument(
        "--address", default=None, help="with --executor ray: an existing Ray cluster (default: start one)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-plots", action="store_true", help="skip the degradation-curve plots")
    parser.add_argument("--list", action="store_true", help="list the suite's conditions and exit")
    args = parser.parse_args(argv)
    if args.address is not None and args.executor != "ray":
        parser.error("--address is the Ray cluster of --executor ray; add --executor ray")
    args.no_progress = not _require_extras(args)  # the bar as it will be shown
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
        records, done = run_suite(
            suite,
            store,
            jobs=args.jobs,
            progress=not args.no_progress,
            executor=args.executor,
            address=args.address,
        )
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: finished runs are kept in {out}/runs; run the same command to resume",
            file=sys.stderr,
        )
        return 130
    except SuiteError as exc:  # e.g. a Ray address where nothing answers
        print(f"sync-env benchmark: {exc}", file=sys.stderr)
        return 2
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
