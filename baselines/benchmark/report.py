"""The report of a benchmark folder: every run as runs.csv and runs.json, the mean ±
std over seeds per condition and controller (summary.md, with where each law loses
synchronisation along each sweep and, for the suite's ``rate_groups``, the measured
convergence rate against the law's predicted one), and the degradation curves
(plots/*.png)."""

from __future__ import annotations

import csv
import io
import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sync_env.baselines.benchmark.store import write_record
from sync_env.baselines.benchmark.suite import Suite, Sweep
from sync_env.baselines.metrics import METRICS, RATE_FLOOR, metric_unit
from sync_env.baselines.output import save_figure, write_atomic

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
            "predicted_rate_per_s": rec["predicted_rate"],
            "lyapunov_rate_per_s": rec.get("lyapunov_rate"),  # absent in records before digraphs
            "measured_rate_per_s": rec["measured_rate"],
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
    write_record(out / "runs.json", {"suite": suite.name, "digest": suite.digest, "runs": table})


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
            "predicted_rate": first["predicted_rate_per_s"],
            "lyapunov_rate": first["lyapunov_rate_per_s"],
            "measured_rate": _stats(r["measured_rate_per_s"] for r in runs),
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
        measured = e["measured_rate"]
        text = f" (measured rate {_g(measured[0])} 1/s)" if measured[2] else ""
        notes.append(f"slowest predicted mode 1/rate = {_g(slow)} s vs a {suite.horizon:g} s run{text}")
    return "; ".join(notes)


RATE_TEXT = (
    "The measured rate is −d ln(max_i ‖q_i − q0‖∞)/dt, a least-squares fit over the second "
    "half of the decaying part of each run (from the error's peak to where it first falls "
    "to {floor:g} rad, or the run's end; `sync_env.baselines.metrics.decay_rate`), mean ± std over "
    "seeds. The predicted rate is the law's slowest mode (`sync_env.baselines.benchmark.runner."
    "predicted_rate`): for backstepping and the RBF law the smaller of the graph's slow mode "
    "min Re λ(GH), G = diag(k + p/k_z) (λmin(G^½ H G^½) on an undirected graph, "
    "k·λmin(H)·(1 + p/(k·k_z)) for common gains, H = L + B), and the z-loop's k_z/λmax(M); "
    "for the computed-torque law the exact-model closed loop's slowest eigenvalue. On a "
    "digraph λmin(H) stands for min Re λ(H). The Lyapunov bound replaces the slow mode by "
    "the rate the weighted Lyapunov function proves, λmin(½(PH + HᵀP))·min_i G_i/P_i with "
    "Qu's weights P (`sync_env.agents.lyapunov.lyapunov_rate`): a lower bound, the slow mode "
    "itself on an undirected graph with common gains. A rate, unlike the error at the end of a "
    "{horizon:g} s run, is measurable when the slowest mode outlasts the run, so the "
    "horizon is not scaled with the mode: 3/rate (a fall by e³) reaches {longest}, and a "
    "1 kHz run that long on the largest graphs is beyond a benchmark's budget."
)


def _rate_note(suite: Suite, e: dict[str, Any]) -> str:
    """Why a measured rate may not be the predicted slowest mode, as far as the
    records tell."""
    notes = []
    predicted = float(e["predicted_rate"])
    if predicted <= 0:  # e.g. computed torque on a long directed ring (complex eigenvalues of H)
        notes.append(f"predicted unstable: a mode grows at {_g(-predicted)} 1/s")
    elif 1.0 / predicted > suite.horizon:
        notes.append("the slowest mode outlasts the run: the fit still sees faster modes")
    ratio = e["sampling_ratio"]
    if ratio is not None and ratio >= 1:
        notes.append(f"sampled loop too fast (ratio {_g(ratio)} ≥ 1)")
    return "; ".join(notes)


def rate_markdown(suite: Suite, agg: list[dict[str, Any]]) -> list[str]:
    """The rate section: measured against predicted convergence rate for the conditions
    of the suite's ``rate_groups``, rows with a prediction only."""
    picked = [e for e in agg if e["group"] in suite.rate_groups and e["predicted_rate"]]
    if not picked:
        return []
    stable = [e for e in picked if e["predicted_rate"] > 0] or picked
    longest = max(stable, key=lambda e: 1.0 / e["predicted_rate"])
    longest_text = f"{_g(3.0 / longest['predicted_rate'])} s ({longest['condition']})"
    headers = [
        "condition",
        "controller",
        "m",
        "λmin(H)",
        "predicted rate (1/s)",
        "measured rate (1/s)",
        "measured / predicted",
        "Lyapunov bound (1/s)",
        "3/predicted (s)",
        "why they differ",
    ]
    lines = [
        "## Convergence rate against the prediction",
        "",
        RATE_TEXT.format(floor=RATE_FLOOR, horizon=suite.horizon, longest=longest_text),
        "",
        "| " + " | ".join(headers) + " |",
        "|---" * len(headers) + "|",
    ]
    for e in picked:
        pred = float(e["predicted_rate"])
        mean, std, count = e["measured_rate"]
        ratio = _g(mean / pred) if count else "—"
        cells = [
            e["condition"],
            e["controller"],
            str(e["m"]),
            _g(e["lambda_min_H"]),
            _g(pred),
            _fmt(mean, std, count, e["runs"]),
            ratio,
            "—" if e.get("lyapunov_rate") is None else _g(float(e["lyapunov_rate"])),
            _g(3.0 / pred) if pred > 0 else "—",
            _rate_note(suite, e),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return lines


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
    lines += rate_markdown(suite, agg)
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
        colours = itertools.cycle(plt.get_cmap("tab10").colors)  # a group may have > 10 lines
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
        path = save_figure(fig, out / "plots" / f"{_slug(group)}.png", dpi=120)
        plt.close(fig)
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


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-") or "plot"
