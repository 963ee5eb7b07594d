"""``sync-env simulate``: run one scenario with one controller and print its error metrics.

    sync-env simulate                                   # paper case, backstepping
    sync-env simulate --controller rbf --horizon 10
    sync-env simulate --scenario rl --num-envs 16 --controller backstepping
    sync-env simulate --controller backstepping-paper --broadcast-position all
    sync-env simulate --controller pd --option kp=300 --option kd=30 --json

Rollouts go through the shared runner and the numbers through the shared metrics
module. With several envs the table shows the mean and the worst env. ``--json``
writes NaN and infinities as the strings "nan", "inf", "-inf" (:mod:`sync_env.baselines.output`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from sync_env.agents import CONTROLLERS, make_controller
from sync_env.agents.registry import law
from sync_env.agents.residual import preset_options
from sync_env.baselines import metrics, progress
from sync_env.baselines.arguments import CommandParser, nonneg_int, positive_float, positive_int
from sync_env.baselines.output import json_text
from sync_env.baselines.runner import run
from sync_env.baselines.scenarios import build_scenario

from sync_env import presets
from sync_env.scenario import PRESETS
from sync_env.spec import describe_agents


def _option(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--option must look like name=value, got {text!r}")
    key, raw = text.split("=", 1)
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # a bare word, e.g. gains=rl
    return key.strip(), value


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = CommandParser(
        prog="sync-env simulate", description="Run one scenario with a controller and print error metrics."
    )
    ap.add_argument("--scenario", default="paper", choices=sorted(PRESETS), help="scenario preset")
    ap.add_argument("--controller", default="backstepping", choices=sorted(CONTROLLERS))
    ap.add_argument(
        "--option",
        action="append",
        type=_option,
        default=[],
        metavar="NAME=VALUE",
        help="controller keyword argument (JSON value or bare word), e.g. gains=rl, k=[10,10,10]",
    )
    ap.add_argument(
        "--horizon", type=positive_float, default=None, help="seconds to simulate (default: scenario's)"
    )
    ap.add_argument(
        "--num-envs", type=positive_int, default=1, help="envs run together (seeded random starts differ)"
    )
    ap.add_argument("--seed", type=nonneg_int, default=0)
    ap.add_argument("--dt", type=positive_float, default=None, help="override the control period, s")
    ap.add_argument(
        "--torque-limit", type=positive_float, default=None, help="override the torque limit, N·m"
    )
    ap.add_argument(
        "--broadcast-position",
        choices=("pinned", "all", "none"),
        default=None,
        help="who receives q0 (the paper variants need 'all')",
    )
    ap.add_argument("--tol", type=positive_float, default=1e-3, help="settling tolerance, rad")
    ap.add_argument("--json", action="store_true", help="print the metrics as JSON")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap.parse_args(argv)


def _limit_text(limit: float | tuple[float, ...]) -> str:
    """The scenario's torque limit as given: one number, or one per joint."""
    return f"{limit:g}" if isinstance(limit, float) else "(" + ", ".join(f"{v:g}" for v in limit) + ")"


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    overrides: dict[str, Any] = {}
    if args.dt is not None:
        overrides["dt"] = args.dt
    if args.torque_limit is not None:
        overrides["torque_limit"] = args.torque_limit
    if args.broadcast_position is not None:
        overrides["broadcast"] = {"position": args.broadcast_position}
    try:
        sc = build_scenario(args.scenario, overrides)
        # the scenario's gain preset, as evaluate and train pick it; --option overrides it
        options = {**preset_options(args.controller, args.scenario), **dict(args.option)}
    except (TypeError, ValueError) as exc:
        print(f"sync-env simulate: {exc}", file=sys.stderr)
        return 2
    try:
        controller = make_controller(args.controller, describe_agents(sc), **options)
    except (TypeError, ValueError) as exc:
        hint = " (here: --broadcast-position all)" if "'position': 'all'" in str(exc) else ""
        given = " ".join(f"--option {k}={v}" for k, v in args.option)
        where = f" (with {given})" if given else ""
        print(f"sync-env simulate: {args.controller}{where}: {exc}{hint}", file=sys.stderr)
        return 2
    _say_where_the_gains_come_from(args.controller, args.scenario, bool(args.option))
    horizon = sc.horizon if args.horizon is None else args.horizon
    bar = progress.wanted("sync-env simulate", not args.no_progress)
    r = run(controller, sc, num_envs=args.num_envs, horizon=horizon, seed=args.seed, progress=bar)
    times = tuple(t for t in (1.0, 2.0, 5.0) if t <= r.t[-1] + 1e-9)
    summary = metrics.summarize(r, times=times, tol=args.tol)
    if args.json:
        out = {
            "scenario": sc.name,
            "controller": controller.config(),
            "num_envs": r.num_envs,
            "horizon_s": float(r.t[-1]),
            "metrics": summary,
        }
        print(json_text(out))
        return 0
    print(
        f"{args.controller} on {sc.name!r}: {r.num_envs} env(s), {r.t[-1]:g} s at dt = {sc.dt:g} s"
        f"{'' if sc.torque_limits is None else f', |τ| ≤ {_limit_text(sc.torque_limit)} N·m'}"
    )
    width = max(len(k) for k in summary)
    header = f"{'metric':<{width}}  {'unit':<9}  {'mean':>10}  {'worst':>10}"
    print(header)
    print("-" * len(header))
    for key, values in summary.items():
        unit = metrics.metric_unit(key)
        worst = np.nanmax(values)  # every metric is "larger is worse"
        print(f"{key:<{width}}  {unit:<9}  {_fmt(np.nanmean(values)):>10}  {_fmt(worst):>10}")
    if r.diverged.any():
        print(f"{int(r.diverged.sum())} env(s) diverged")
    return 0


def _say_where_the_gains_come_from(name: str, scenario: str, given: bool) -> None:
    """One line on stderr when the law has no stable gains on this preset, or runs its
    default gains because the preset names none (nothing when it names them)."""
    if given:
        return
    entry = law(name)
    reason = entry.unstable_reason(scenario)
    if reason is not None:
        print(
            f"sync-env simulate: note: {name} has no stable gains on {scenario!r}: {reason}", file=sys.stderr
        )
    elif scenario in presets.LAWS and not entry.scenario_options(scenario) and not entry.options:
        print(
            f"sync-env simulate: note: the {scenario!r} preset names no gains for {name}: "
            "it runs the law's defaults (the paper case's); pass --option to set them",
            file=sys.stderr,
        )


def _fmt(v: float) -> str:
    return "never" if math.isinf(v) else f"{v:.3g}"


if __name__ == "__main__":
    raise SystemExit(main())
