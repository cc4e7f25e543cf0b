"""The report parts shared by the benchmarks' experiments (``mechanism.py``, ``learning.py``).

Each experiment keeps only what it measures (its summary of the runs); how a figure is
written is here: intervals and numbers, markdown tables, one picture per task, the runs'
command history, and :func:`publish`, which writes ``table.md`` (and ``README.md``), prints
the table and ends with the report as one JSON line.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from provenance import provenance
from stats import paired_bootstrap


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
    readme: str | None = None,
    **fields,
) -> dict:
    """Write ``table.md`` (and ``README.md``), print the table, then the report as JSON, last.

    Returns the report: ``benchmark``, ``fields``, ``figures``, ``summary`` and the
    :func:`~provenance.provenance` of this report.
    """
    (out / "table.md").write_text(table)
    if readme is not None:
        (out / "README.md").write_text(readme)
    print(table, flush=True)
    print("figures:", ", ".join(figures), flush=True)
    result = {"benchmark": benchmark, **fields, "figures": list(figures), "summary": summary}
    result.update(provenance())
    print(json.dumps(result), flush=True)
    return result
