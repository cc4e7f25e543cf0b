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
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from provenance import provenance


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
    return "| " + " | ".join(cells) + " |"


@contextmanager
def figure(
    path: Path, *, title: str, xlabel: str, ylabel: str, dpi: int, grid: bool = False
) -> Iterator:
    """A 6 x 4 in axes to draw a task's curves on, saved to ``path`` with its legend on exit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    try:
        yield ax
        ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
        ax.legend()
        if grid:
            ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=dpi)
    finally:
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
