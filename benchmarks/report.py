"""The report parts shared by the benchmarks (``mechanism.py``, ``learning.py``).

An experiment runs; how its runs become a report is here, so that two reports differ only
in what their experiments measure:

- numbers and intervals (:func:`fmt_number`, :func:`interval`, :func:`fmt_interval`) and
  markdown tables (:func:`markdown_table`);
- learning curves per task, variant and seed (:func:`curves`) and paired-seed differences
  with bootstrap 95% intervals (:func:`paired_differences`, over ``stats.py``);
- arms compared at fixed eval points (:func:`read_runs`, :func:`summarise_arms`,
  :func:`arms_table`, :func:`plot_arms`), with the model rounds' planner gains
  (:func:`round_figures`) and a decision rule's verdict (:func:`verdict_markdown`);
- one picture per task (:func:`plot_curves`), the runs' command history and a README
  (:func:`record_command`, :func:`readme`, :func:`common_settings`, :func:`runs_footer`);
- :func:`publish`: ``table.md`` (and ``README.md``), the table printed, and the report as
  one JSON line, last.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from functools import partial
from pathlib import Path

import numpy as np
from provenance import provenance
from stats import excludes_zero_above, paired_bootstrap


def interval(stat: dict, digits: int = 1, *, sign: bool = True) -> str:
    """``[low, high]`` of a bootstrap interval (``stats.paired_bootstrap`` and the like).

    Examples:
        >>> interval({"low": -1.234, "high": 5.0})
        '[-1.2, +5.0]'
        >>> interval({"low": 0.5, "high": 0.75}, 2, sign=False)
        '[0.50, 0.75]'
    """
    spec = f"{'+' if sign else ''}.{digits}f"
    return f"[{stat['low']:{spec}}, {stat['high']:{spec}}]"


def fmt_interval(stat: dict, digits: int = 1) -> str:
    """``mean [low, high]``, signed; ``n/a`` for an empty one.

    Examples:
        >>> fmt_interval({"mean": 2.0, "low": 0.5, "high": 3.25, "n": 5})
        '+2.0 [+0.5, +3.2]'
        >>> fmt_interval({"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0})
        'n/a'
    """
    if stat["n"] == 0 or math.isnan(stat["mean"]):
        return "n/a"
    return f"{stat['mean']:+.{digits}f} {interval(stat, digits)}"


def fmt_number(value, digits: int = 0) -> str:
    """A number, ``mean +- std`` for a pair, ``-`` for ``None``.

    Examples:
        >>> fmt_number(None), fmt_number((12.34, 1.5), 1), fmt_number(0.123, 2), fmt_number(7)
        ('-', '12.3 +- 1.5', '0.12', '7')
    """
    if value is None:
        return "-"
    if isinstance(value, tuple):
        return f"{value[0]:.{digits}f} +- {value[1]:.{digits}f}"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def curves(points: Iterable[tuple]) -> dict:
    """``(task, variant, seed, x, y)`` points -> ``{task: {variant: {seed: [(x, y), ...]}}}``, sorted."""
    out: dict = defaultdict(lambda: defaultdict(dict))
    for task, variant, seed, x, y in points:
        out[task][variant].setdefault(seed, []).append((x, y))
    for variants in out.values():
        for seeds in variants.values():
            for curve in seeds.values():
                curve.sort()
    return out


def paired_differences(ours: dict, theirs: dict, figures: dict[str, Callable]) -> dict:
    """Paired bootstrap 95% intervals of ``figure(ours[seed]) - figure(theirs[seed])``.

    Over the seeds the two have in common; a seed where either figure is ``None`` is left
    out of that figure.

    Examples:
        >>> ours, theirs = {0: [3.0], 1: [5.0], 2: [4.0]}, {0: [1.0], 1: [2.0]}
        >>> d = paired_differences(ours, theirs, {"last": lambda c: c[-1]})
        >>> d["seeds"], d["last"]["mean"], d["last"]["n"]
        ([0, 1], 2.5, 2)
    """
    seeds = sorted(set(ours) & set(theirs))
    out: dict = {"seeds": seeds}
    for label, figure in figures.items():
        pairs = [(figure(ours[k]), figure(theirs[k])) for k in seeds]
        out[label] = paired_bootstrap([a - b for a, b in pairs if a is not None and b is not None])
    return out


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """The lines of a markdown table.

    Examples:
        >>> print("\\n".join(markdown_table(["arm", "return"], [["mbpo", "1.0"]])))
        | arm | return |
        |---|---|
        | mbpo | 1.0 |
    """
    return [_row(header), "|" + "---|" * len(header), *map(_row, rows)]


def _row(cells: Sequence[str]) -> str:
    return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"


# -- arms compared at fixed eval points (mechanism.py) ------------------------------------
def read_runs(runs_dir: Path, arms: Iterable[str] | None = None) -> list[dict]:
    """The run JSON files under ``runs_dir`` (of ``arms`` only, if given), sorted by name.

    Args:
        runs_dir: the folder of the runs' JSON files (one per run).
        arms: the arms kept (``None``: every run).
    """
    runs = [json.loads(p.read_text()) for p in sorted(runs_dir.glob("*.json"))]
    runs = [r for r in runs if arms is None or r["arm"] in arms]
    if not runs:
        raise SystemExit(f"no runs under {runs_dir}")
    return runs


def run_curves(runs: list[dict]) -> dict:
    """:func:`curves` of runs' ``evals``: ``{task: {arm: {seed: [(updates, mean), ...]}}}``."""
    return curves(
        (r["task"], r["arm"], r["seed"], e["updates"], e["mean"]) for r in runs for e in r["evals"]
    )


def summarise_arms(runs: list[dict], *, arms: Sequence[str], comparisons, target: str) -> dict:
    """Arms compared at fixed eval points over paired seeds (``mechanism.py``'s runs).

    Args:
        runs: one dict per run: ``task``, ``env_id``, ``arm``, ``seed``, ``evals`` (``updates``,
            ``mean``) and ``rounds`` (the model rounds' ``last_stats``).

    Keyword Args:
        arms: the arms, in the tables' order.
        comparisons: ``(a, b)`` pairs: ``a - b`` per seed, with its bootstrap 95% interval,
            at each eval point and for the mean over the eval points after 0.
        target: the comparison ``"a-b"`` whose interval above zero at the last eval point is
            the target (``target_met``).

    Returns per task the mean (std) return per arm and eval point, the differences, and the
    model rounds' figures per arm (:func:`round_figures`).
    """
    curves_of = run_curves(runs)
    rounds = {(r["task"], r["arm"], r["seed"]): r["rounds"] for r in runs}
    env_ids = {r["task"]: r["env_id"] for r in runs}
    summary = {}
    for name in sorted(curves_of):
        # Only seeds that every arm of the task has finished: every figure is over the
        # same paired seeds (a stopped sweep leaves its last seed out, listed as partial).
        seed_sets = [set(seeds) for seeds in curves_of[name].values()]
        complete = set.intersection(*seed_sets)
        by_arm = {
            arm: {s: c for s, c in curves_of[name][arm].items() if s in complete}
            for arm in arms
            if arm in curves_of[name] and complete
        }
        points = sorted({x for seeds in by_arm.values() for c in seeds.values() for x, _ in c})
        figures = {str(p): partial(_value_at, x=p) for p in points} | {"mean": _mean_after_0}
        per_arm = {}
        for arm, seeds in by_arm.items():
            scores = {k: [figure(c) for c in seeds.values()] for k, figure in figures.items()}
            at_points = {k: v for k, v in scores.items() if k != "mean"}
            per_arm[arm] = {
                "seeds": sorted(seeds),
                "mean_return": {k: float(np.nanmean(v)) for k, v in at_points.items()},
                "std_return": {k: float(np.nanstd(v)) for k, v in at_points.items()},
                "mean_over_points": float(np.nanmean(scores["mean"])),
            }
            per_arm[arm].update(round_figures([rounds[name, arm, s] for s in seeds]))
        differences = {
            f"{a}-{b}": paired_differences(by_arm[a], by_arm[b], figures)
            for a, b in comparisons
            if a in by_arm and b in by_arm
        }
        summary[name] = {
            "env_id": env_ids[name],
            "seeds": sorted(complete),
            "partial_seeds_left_out": sorted(set.union(*seed_sets) - complete),
            "eval_points": points,
            "arms": per_arm,
            "differences": differences,
        }
        if target in differences and points:
            last = differences[target][str(points[-1])]
            summary[name]["target_met"] = excludes_zero_above(last)
    return summary


def _value_at(curve: list[tuple], x: int) -> float:
    return dict(curve).get(x, math.nan)


def _mean_after_0(curve: list[tuple]) -> float:
    """The mean over the eval points after 0 (at 0 every arm has the same weights)."""
    values = [v for u, v in curve if u > 0]
    return float(np.mean(values)) if values else math.nan


def round_figures(rounds: list[list[dict]]) -> dict:
    """An arm's model-round figures over its runs' ``rounds`` (``ModelRolloutCollector`` stats).

    The planner's true gain (each run's mean over rounds, bootstrap 95% interval over runs;
    and per round), the true gain of the data kept, the predicted gain and the fraction of
    plans kept; the imagined transitions per round.
    """
    out = {}
    gains = [[g["true_gain"] for g in r if "true_gain" in g] for r in rounds]
    if any(gains):
        per_run = lambda key: [float(np.mean([g[key] for g in r])) for r in rounds if r]  # noqa: E731
        out["true_gain"] = paired_bootstrap([float(np.mean(g)) for g in gains if g])
        out["true_gain_by_round"] = [
            float(np.mean([g[i] for g in gains if g]))
            for i in range(min(map(len, filter(None, gains))))
        ]
        out["true_data_gain"] = float(np.mean(per_run("true_data_gain")))
        out["plan_used_fraction"] = float(np.mean(per_run("plan_used_fraction")))
        out["predicted_gain"] = float(np.mean([g["predicted_gain"] for r in rounds for g in r]))
    if transitions := [g["transitions"] for r in rounds for g in r]:
        out["imagined_per_round"] = float(np.mean(transitions))
    for key in ("label_reward_bias", "imagined_draws_per_transition", "terminal_share"):
        if values := [g[key] for r in rounds for g in r if key in g and np.isfinite(g[key])]:
            out[key] = float(np.mean(values))
    return out


GAIN_HEADER = (
    "arm", "true {horizon}-step gain of the plan over the policy [95%]", "by round",
    "true gain of the data kept", "predicted gain", "plans kept", "imagined transitions per round",
    "stored reward bias per step (vs simulator)", "draws per imagined transition", "terminal share",
)  # fmt: skip


def arms_table(summary: dict, *, horizon: int, target: str) -> str:
    """:func:`summarise_arms` as markdown: per task the returns and differences per eval point,
    then the model rounds' figures per arm (true gains over ``horizon`` steps) and whether the
    ``target`` comparison was met."""
    lines = []
    for s in summary.values():
        arms, rows = s["arms"], []
        for p in map(str, s["eval_points"]):
            cells = [
                p,
                *(f"{a['mean_return'][p]:.1f} ({a['std_return'][p]:.1f})" for a in arms.values()),
            ]
            rows.append(cells + [fmt_interval(d[p]) for d in s["differences"].values()])
        means = [f"{a['mean_over_points']:.1f}" for a in arms.values()]
        rows.append(
            [
                "mean (after 0)",
                *means,
                *(fmt_interval(d["mean"]) for d in s["differences"].values()),
            ]
        )
        left_out = s["partial_seeds_left_out"]
        lines += [f"### {s['env_id']}", ""]
        lines += markdown_table(["updates", *arms, *s["differences"]], rows)
        lines += [
            "",
            f"Seeds {s['seeds']}. Return: mean (std) over seeds of the mean over the eval "
            "episodes. Differences: paired mean [bootstrap 95% interval] over seeds."
            + (f" Seeds {left_out} are left out (not finished in every arm)." if left_out else ""),
            "",
        ]
        if gains := [_gain_row(arm, a) for arm, a in arms.items() if "imagined_per_round" in a]:
            header = [h.format(horizon=horizon) for h in GAIN_HEADER]
            lines += [*markdown_table(header, gains), ""]
        if "target_met" in s:
            a, b = target.split("-")
            lines += [f"Target ({a} - {b} > 0 at the last eval point): **{s['target_met']}**", ""]
    return "\n".join(lines)


def _gain_row(arm: str, a: dict) -> list[str]:
    data = [
        f"{a['label_reward_bias']:+.4f}" if "label_reward_bias" in a else "",
        f"{a['imagined_draws_per_transition']:.1f}" if "imagined_draws_per_transition" in a else "",
        f"{a['terminal_share']:.2%}" if "terminal_share" in a else "",
    ]
    if "true_gain" not in a:
        return [arm, "(policy rollouts)", "", "", "", "", f"{a['imagined_per_round']:.0f}", *data]
    by_round = ", ".join(f"{g:+.2f}" for g in a["true_gain_by_round"])
    return [
        arm, fmt_interval(a["true_gain"], 3), by_round, f"{a['true_data_gain']:+.3f}",
        f"{a['predicted_gain']:+.3f}", f"{a['plan_used_fraction']:.0%}", f"{a['imagined_per_round']:.0f}",
        *data,
    ]  # fmt: skip


def verdict_markdown(verdict: dict) -> str:
    """A decision rule's verdict as markdown: the rule, per arm whether it wins, the winner.

    Args:
        verdict: ``{"rule": str, "arms": {arm: {"tasks": ..., "wins": bool}}, "winner": arm}``.
    """
    arms = [f"- {arm}: {v['tasks']} -> wins: **{v['wins']}**" for arm, v in verdict["arms"].items()]
    return "\n".join(
        [f"Decision rule: {verdict['rule']}.", "", *arms, "", f"Winner: **{verdict['winner']}**"]
    )


def plot_arms(out: Path, summary: dict, runs: list[dict], *, title: str, xlabel: str) -> list[str]:
    """:func:`plot_curves` per task of :func:`summarise_arms`, on its table's seeds.

    Args:
        out: the folder of the pictures (``<task>.png``).
        summary: :func:`summarise_arms` of ``runs``.
        runs: the runs (their ``evals``).

    Keyword Args:
        title: the figures' title, formatted with the task's ``env_id``.
        xlabel: what the eval points count.

    Returns the pictures' file names.
    """
    curves_of = run_curves(runs)
    for name, s in summary.items():
        kept = {a: {k: curves_of[name][a][k] for k in arm["seeds"]} for a, arm in s["arms"].items()}
        plot_curves(
            out / f"{name}.png", kept, title=title.format(env_id=s["env_id"]), xlabel=xlabel
        )
    return [f"{name}.png" for name in summary]


def plot_curves(path: Path, curves: dict, *, title: str, xlabel: str) -> None:
    """One task's eval returns per variant: the mean over seeds and the min-max band.

    Args:
        path: the PNG to write.
        curves: ``{variant: {seed: [(x, return), ...]}}``.

    Keyword Args:
        title: the figure's title.
        xlabel: what ``x`` counts (env steps, SAC updates).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for variant, seeds in sorted(curves.items()):
        points = defaultdict(list)
        for curve in seeds.values():
            for x, y in curve:
                points[x].append(y)
        xs = sorted(points)
        ax.plot(
            xs, [statistics.mean(points[x]) for x in xs], label=f"{variant} ({len(seeds)} seeds)"
        )
        low, high = [min(points[x]) for x in xs], [max(points[x]) for x in xs]
        ax.fill_between(xs, low, high, alpha=0.2)
    ax.set(xlabel=xlabel, ylabel="eval return", title=title)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_csv(path: Path, rows: Sequence[dict]) -> None:
    """Rows of dicts as a CSV with their keys as header."""
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def record_command(out: Path, command: str) -> None:
    """Append ``date, commit: command`` to ``out/commands.txt`` (the runs' history)."""
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance()
    with open(out / "commands.txt", "a") as history:
        history.write(f"{prov['date']}, {prov['commit']}: {command}\n")


def command_history(out: Path) -> str:
    """The recorded commands, indented as a markdown code block."""
    history = out / "commands.txt"
    commands = history.read_text().strip().splitlines() if history.exists() else []
    return "\n".join(f"    {c}" for c in commands) or "    (not recorded)"


def readme(title: str, *paragraphs: str) -> str:
    """A README: the title, then the paragraphs separated by blank lines."""
    return f"# {title}\n\n" + "\n\n".join(paragraphs) + "\n"


def common_settings(runs: list[dict], keys: Iterable[str]) -> dict:
    """Each key's value over the runs: the value where they all agree, else the sorted values.

    Args:
        runs: one dict per run.
        keys: the settings read from each run.
    """
    values = {k: sorted({r[k] for r in runs}) for k in keys}
    return {k: v[0] if len(v) == 1 else v for k, v in values.items()}


def runs_footer(runs: list[dict]) -> str:
    """How many runs, their process time and this report's provenance, as two lines.

    Args:
        runs: one dict per run, each with its ``seconds["total"]``.
    """
    seconds = [r["seconds"]["total"] for r in runs]
    prov = provenance()
    return (
        f"{len(runs)} runs, {sum(seconds) / 60:.0f} process-minutes ({min(seconds):.0f}-"
        f"{max(seconds):.0f} s per run).\nCommit {prov['commit']}, {prov['machine']}, one thread "
        f"per run, torch {prov['torch']}, {prov['date']}."
    )


def runs_paragraph(out: Path) -> str:
    """How the runs under ``out`` were made: :func:`command_history`, introduced."""
    return (
        "The runs (UTC date, commit, command; from the repository root, with\n"
        "`PYTHONPATH=.:benchmarks OMP_NUM_THREADS=1`):\n\n" + command_history(out)
    )


def publish(
    out: Path,
    benchmark: str,
    table: str,
    *,
    summary: dict,
    figures: Sequence[str],
    readme_text: str | None = None,
    **fields,
) -> dict:
    """Write ``table.md`` (and ``README.md``), print the table, then the report as JSON, last.

    Returns the report: ``benchmark``, ``fields``, ``figures``, ``summary`` and the
    :func:`~provenance.provenance` of this report.
    """
    (out / "table.md").write_text(table)
    if readme_text is not None:
        (out / "README.md").write_text(readme_text)
    print(table, flush=True)
    print("figures:", ", ".join(figures), flush=True)
    result = {"benchmark": benchmark, **fields, "figures": list(figures), "summary": summary}
    result.update(provenance())
    print(json.dumps(result), flush=True)
    return result
