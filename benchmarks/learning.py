"""Learning comparisons of the paper's Results section: presets x tasks x seeds.

    # run the sweep (Hydra multirun, joblib launcher, two jobs side by side, one thread each)
    python benchmarks/learning.py run --tasks halfcheetah hopper --seeds 0 1 2 --scale cpu
    # the elite-fraction ablation (demorl, p in 1..100 %)
    python benchmarks/learning.py run --tasks halfcheetah --presets demorl --seeds 0 \\
        --scale cpu --root runs/ablation \\
        --run-dir 'runs/ablation/${task.name}/p${preset.planner.utility.elite_fraction}/seed${seed}' \\
        -- preset.planner.utility.elite_fraction=0.01,0.05,0.1,0.2,0.5,1.0
    # the frozen demorl / mbpo / sac comparison (COMPARISON below), both tasks, resumable
    python benchmarks/learning.py compare --root runs/compare
    # tables, CSV and pictures from whatever runs exist
    python benchmarks/learning.py report --root runs/learning --out benchmarks/results/learning_cpu

``run`` builds one ``recipes/demorl.py --multirun`` command (printed first, so
that it can be rerun or sent elsewhere) with ``resume=auto``: a sweep stopped
half-way continues each run from its last checkpoint and skips finished ones.
On a cluster, swap the launcher for Hydra's submitit or Ray plugin and keep
the rest: ``--launcher submitit_slurm -- hydra.launcher.partition=...``
(``pip install hydra-submitit-launcher``; ``submitit_local`` runs the same
jobs through submitit on this machine) or ``--launcher ray``
(``hydra-ray-launcher``); see README.

``report`` reads every ``<root>/<task>/<variant>/seed<k>/eval.csv`` (the
recipe's deterministic evaluation, one row per eval point) and writes:

- ``evals.csv``: every eval point (task, variant, seed, env_steps, return);
- ``<task>.png``: mean and min-max spread over seeds per variant;
- ``table.md``: per task and variant the mean +- std return at fixed budgets
  and of each run's mean over its evals (the area under its learning curve),
  the env steps to reach the task's threshold (first eval at or above it, the
  paper's "epochs to reach"; median over seeds, "-" when a seed never does),
  the env steps to reach ``mbpo``'s mean return at the budget (only where
  that return is above the untrained policy's first eval: otherwise the
  first eval "reaches" it and the figure says nothing), and the ratio of
  ``demorl``'s steps to those of ``mbpo`` and ``sac``. Runs stopped before
  the task's budget (the longest run) are listed and left out.

Where ``demorl`` and ``mbpo`` (or ``sac``) share seeds, it adds their paired comparison:
the return difference at each budget and over the curve, and the ratio of median env steps
to the threshold and to ``mbpo``'s return, each with a paired bootstrap 95% interval over
seeds (``benchmarks/stats.py``); and the planner's logged true gains per variant.

Prints the table's figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import shlex
import statistics
import subprocess
import sys
from collections import defaultdict
from functools import partial
from pathlib import Path

import report
from report import fmt_number as _fmt
from report import interval
from stats import paired_bootstrap, paired_bootstrap_median_ratio

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "demorl.py"
PRESETS = ("demorl", "mopac", "mbpo", "sac")
# Fixed thresholds ("env steps to reach"), chosen before the runs from what the budget can
# reach: Pendulum's swing-up and InvertedPendulum's balance (as in the recipe's tests); for
# the cpu budget of the 1,000-step tasks, a return a random policy never gets. Hopper was 400
# for the 13 Dec sweep (benchmarks/results/learning_cpu, 2,500 steps: no run reached it); 300
# for the comparison below (4,000 steps), set before its runs.
THRESHOLDS = {
    "pendulum": -200.0,
    "inverted_pendulum": 1000.0,
    "halfcheetah": 200.0,
    "hopper": 300.0,
    "walker2d": 300.0,
    "leg2r": 500.0,
}

# The learning comparison (demorl vs faithful mbpo vs sac), every setting fixed here on
# 15 Dec 2026 before its runs; the planner settings were frozen earlier on the planner-gain
# and mechanism diagnostics (recipes/config/preset/demorl.yaml). Sized to ~1.5 h on 2 cores:
# two runs side by side, one thread each. Cuts from each preset's own settings, the same for
# every preset: 5 SAC updates per real step (MBPO: 10 on InvertedPendulum, 20 on Hopper;
# the slowest stage on CPU) and, for Hopper, scale=cpu's 1,000 random steps, model period
# 250, 500 start states per planner round, and 4,000 env steps in all.
#   python benchmarks/learning.py compare --root runs/compare          # runs both sweeps
#   python benchmarks/learning.py report --root runs/compare --out benchmarks/results/compare_cpu
COMPARISON = {
    "presets": ["demorl", "mbpo", "sac"],
    "seeds": [0, 1, 2, 3, 4],
    "tasks": {
        # the task's own settings (3,000 steps, 500 random, epoch 250), eval every 250 steps
        "inverted_pendulum": {
            "scale": "full",
            "overrides": ["preset.utd_ratio=5", "task.eval_episodes=10"],
            "budgets": [1000, 2000, 3000],
        },
        "hopper": {
            "scale": "cpu",
            "overrides": ["task.total_steps=4000", "task.eval_episodes=10"],
            "budgets": [2000, 3000, 4000],
        },
    },
    "bootstrap_resamples": 10000,  # over seeds, paired (same seed indices for every preset)
}


def sweep_command(args: argparse.Namespace) -> list[str]:
    """The Hydra multirun command of a sweep; seeds vary slowest so early results are spread."""
    run_dir = "run_dir=" + (
        args.run_dir or f"{args.root}/${{task.name}}/${{preset.name}}/seed${{seed}}"
    )
    return [
        sys.executable,
        str(RECIPE),
        "--multirun",
        f"hydra/launcher={args.launcher}",
        *([f"hydra.launcher.n_jobs={args.jobs}"] if args.launcher == "joblib" else []),
        f"hydra.sweep.dir={args.root}/.hydra",
        f"seed={','.join(map(str, args.seeds))}",
        f"task={','.join(args.tasks)}",
        f"preset={','.join(args.presets)}",
        f"scale={args.scale}",
        f"threads={args.threads}",
        "resume=auto",
        "logger.backend=csv",
        "true_gain=true",  # planner/true_gain each round (measurement only; where supported)
        run_dir,
        *args.overrides,
    ]


def run(args: argparse.Namespace) -> None:
    cmd = sweep_command(args)
    print(shlex.join(cmd), flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "WANDB_MODE": "offline"}
    subprocess.run(cmd, check=True, cwd=ROOT, env=env)


def compare(args: argparse.Namespace) -> None:
    """Run the frozen comparison (``COMPARISON``): one sweep per task, each resumable."""
    for task, spec in COMPARISON["tasks"].items():
        sweep = argparse.Namespace(
            tasks=[task],
            presets=COMPARISON["presets"],
            seeds=COMPARISON["seeds"],
            scale=spec["scale"],
            launcher="joblib",
            jobs=args.jobs,
            threads=args.threads,
            root=args.root,
            run_dir=None,
            overrides=spec["overrides"],
        )
        run(sweep)


# --- report -------------------------------------------------------------------------------


def read_runs(root: Path) -> list[dict]:
    """Every eval point under ``root/<task>/<variant>/seed<k>/eval.csv``."""
    rows = []
    for path in sorted(root.glob("*/*/seed*/eval.csv")):
        task, variant, seed = path.parts[-4], path.parts[-3], int(path.parts[-2][4:])
        with path.open() as f:
            for rec in csv.DictReader(f):
                rows.append(
                    {
                        "task": task,
                        "variant": variant,
                        "seed": seed,
                        "env_steps": int(rec["env_steps"]),
                        "return": float(rec["eval_return"]),
                    }
                )
    return rows


TRUE_GAIN_LOGS = ("true_gain", "true_data_gain")  # logged each round with true_gain=true


def planner_true_gains(root: Path) -> dict[str, dict[str, dict]]:
    """Per task and variant: each run's mean over rounds of the logged true gains, over seeds.

    ``planner/true_gain`` is the plans' real-simulator gain over the policy's rollouts and
    ``planner/true_data_gain`` that of the data kept for ``D_MPC`` (the never-worse rule);
    both from ``true_gain_states`` start states a round (``recipes/demorl.py true_gain=true``).
    Every run under ``root`` counts, finished or not (each round's gain stands on its own).
    """
    runs: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for name in TRUE_GAIN_LOGS:
        for path in sorted(root.glob(f"*/*/seed*/logs/*/scalars/planner/{name}.csv")):
            task, variant = path.relative_to(root).parts[:2]
            with path.open() as f:
                values = [float(row[1]) for row in csv.reader(f) if row]
            values = [v for v in values if not math.isnan(v)]
            if values:
                runs[task][variant][name].append(statistics.mean(values))
    return {
        task: {
            variant: {name: paired_bootstrap(v) for name, v in logs.items()}
            for variant, logs in variants.items()
        }
        for task, variants in runs.items()
    }


def steps_to_reach(curve: list[tuple[int, float]], threshold: float) -> int | None:
    """Env steps of the first eval at or above ``threshold`` (None if never)."""
    return next((step for step, ret in curve if ret >= threshold), None)


def return_at(curve: list[tuple[int, float]], budget: int) -> float | None:
    """Return of the last eval at or before ``budget`` env steps (None if none)."""
    before = [ret for step, ret in curve if step <= budget]
    return before[-1] if before else None


def median_steps(values: list[int | None]) -> float | None:
    """Median over seeds, a seed that never reaches counting as infinitely slow."""
    ordered = sorted(math.inf if v is None else v for v in values)
    med = statistics.median(ordered)
    return None if math.isinf(med) else med


def paired_comparison(
    ours: dict[int, list], theirs: dict[int, list], budgets, threshold, mbpo_target
) -> dict:
    """``ours`` against ``theirs`` on their common seeds, with paired bootstrap 95% intervals.

    Returns, each over the same seeds: the mean difference of the return at every budget and
    of each run's mean over its evals (``paired_bootstrap``), and the ratio of median env
    steps to the threshold and to ``mbpo``'s mean final return (``paired_bootstrap_median_ratio``;
    a seed that never gets there counts as infinitely slow).
    """
    # a budget before a seed's first eval leaves that seed out (return_at: None)
    figures = {f"return@{b}": partial(return_at, budget=b) for b in budgets}
    figures["curve_mean"] = lambda curve: statistics.mean(r for _, r in curve)
    out = report.paired_differences(ours, theirs, figures)
    seeds = out["seeds"]
    for name, target in (("threshold", threshold), ("mbpo_final", mbpo_target)):
        if target is not None:
            out[f"steps_to_{name}_ratio"] = paired_bootstrap_median_ratio(
                [steps_to_reach(ours[k], target) for k in seeds],
                [steps_to_reach(theirs[k], target) for k in seeds],
            )
    return out


def summarise(rows: list[dict], thresholds: dict[str, float], budgets: dict[str, list[int]]):
    """Per task and variant: returns at budgets, steps to threshold and to mbpo's return."""
    summary = {}
    for task, variants in task_curves(rows).items():
        # The budget is the longest run's; a run stopped before it is partial and left out.
        full_budget = max(c[-1][0] for seeds in variants.values() for c in seeds.values())
        partial = sorted(
            f"{variant}/seed{seed} ({curve[-1][0]} steps)"
            for variant, seeds in variants.items()
            for seed, curve in seeds.items()
            if curve[-1][0] < full_budget
        )
        variants = {
            variant: kept
            for variant, seeds in variants.items()
            if (kept := {k: c for k, c in seeds.items() if c[-1][0] >= full_budget})
        }
        task_budgets = sorted({*budgets.get(task, []), full_budget})
        mbpo_final = None
        if "mbpo" in variants:
            finals = [return_at(c, full_budget) for c in variants["mbpo"].values()]
            mbpo_final = statistics.mean(f for f in finals if f is not None)
        # Reaching a return the untrained policy already has says nothing about learning speed.
        untrained = max(c[0][1] for seeds in variants.values() for c in seeds.values())
        mbpo_target = mbpo_final if mbpo_final is not None and mbpo_final > untrained else None
        threshold = thresholds.get(task)
        task_summary = {
            "budget": full_budget,
            "threshold": threshold,
            "mbpo_final": mbpo_final,
            "untrained_return": untrained,
            "partial_runs": partial,
        }
        for variant, seeds in sorted(variants.items()):
            entry = {"seeds": sorted(seeds)}
            for budget in task_budgets:
                values = [v for c in seeds.values() if (v := return_at(c, budget)) is not None]
                entry[f"return@{budget}"] = (
                    statistics.mean(values),
                    statistics.stdev(values) if len(values) > 1 else 0.0,
                )
            areas = [statistics.mean(r for _, r in c) for c in seeds.values()]
            entry["curve_mean"] = (
                statistics.mean(areas),
                statistics.stdev(areas) if len(areas) > 1 else 0.0,
            )
            if threshold is not None:
                per_seed = [steps_to_reach(c, threshold) for c in seeds.values()]
                entry["steps_to_threshold"] = median_steps(per_seed)
                entry["steps_to_threshold_per_seed"] = per_seed
            if mbpo_target is not None:
                per_seed = [steps_to_reach(c, mbpo_target) for c in seeds.values()]
                entry["steps_to_mbpo_final"] = median_steps(per_seed)
                entry["steps_to_mbpo_final_per_seed"] = per_seed
            task_summary[variant] = entry
        for other in ("mbpo", "sac"):
            if "demorl" in variants and other in variants:
                task_summary[f"paired_demorl_vs_{other}"] = paired_comparison(
                    variants["demorl"], variants[other], task_budgets, threshold, mbpo_target
                )
        for metric in ("steps_to_threshold", "steps_to_mbpo_final"):
            demorl = task_summary.get("demorl", {}).get(metric)
            for other in ("mbpo", "sac"):
                theirs = task_summary.get(other, {}).get(metric)
                key = f"ratio_{metric}_demorl_to_{other}"
                task_summary[key] = demorl / theirs if demorl and theirs else None
        summary[task] = task_summary
    return summary


def task_curves(rows: list[dict]) -> dict:
    """``{task: {variant: {seed: [(env_steps, return), ...]}}}``, sorted by env steps."""
    return report.curves(
        (r["task"], r["variant"], r["seed"], r["env_steps"], r["return"]) for r in rows
    )


def table_markdown(summary: dict) -> str:
    lines = []
    for task, ts in summary.items():
        variants = [
            v for v in ts if isinstance(ts[v], dict) and not v.startswith(("paired_", "planner_"))
        ]
        partial_runs = ts.get("partial_runs")
        budgets = sorted(
            {int(k.split("@")[1]) for v in variants for k in ts[v] if k.startswith("return@")}
        )
        lines.append(
            f"### {task} (budget {ts['budget']} env steps; threshold {_fmt(ts['threshold'])}; "
            f"mbpo's mean return at the budget {_fmt(ts['mbpo_final'], 1)}; "
            f"best first eval (untrained policy) {_fmt(ts['untrained_return'], 1)})\n"
        )
        head = ["variant", "seeds", *[f"return @ {b}" for b in budgets], "mean over evals"]
        head += ["steps to threshold (per seed)", "steps to mbpo's return (per seed)"]
        rows = []
        for v in variants:
            e = ts[v]
            cells = [v, ",".join(map(str, e["seeds"]))]
            cells += [_fmt(e.get(f"return@{b}")) for b in budgets]
            cells.append(_fmt(e.get("curve_mean")))
            for metric in ("steps_to_threshold", "steps_to_mbpo_final"):
                per_seed = e.get(f"{metric}_per_seed")
                detail = "/".join(_fmt(s) for s in per_seed) if per_seed else ""
                cells.append(f"{_fmt(e.get(metric))} ({detail})" if per_seed else "-")
            rows.append(cells)
        lines += report.markdown_table(head, rows)
        ratios = [
            f"{k.removeprefix('ratio_')}: {_fmt(v, 2)}"
            for k, v in ts.items()
            if k.startswith("ratio")
        ]
        lines.append("\nRatios of median env steps: " + "; ".join(ratios) + "\n")
        for key in [k for k in ts if k.startswith("paired_")]:
            lines.append(paired_markdown(key.removeprefix("paired_"), ts[key]))
        for variant, logs in ts.get("planner_true_gains", {}).items():
            cells = [f"{name} {report.fmt_interval(st, 3)}" for name, st in logs.items()]
            seeds = max(st["n"] for st in logs.values())
            lines.append(
                f"Planner's true gain per round, {variant} (mean over rounds, then over "
                f"{seeds} seeds, 95% interval): " + "; ".join(cells) + "\n"
            )
        if partial_runs:
            lines.append("Stopped before the budget, left out: " + ", ".join(partial_runs) + "\n")
    return "\n".join(lines)


def paired_markdown(name: str, paired: dict) -> str:
    """One table of paired differences and step ratios with their 95% intervals."""
    seeds = ",".join(map(str, paired["seeds"]))
    rows = []
    for key, stat in paired.items():
        if key.startswith("return@") or key == "curve_mean":
            at = f"@ {key.split('@')[1]}" if "@" in key else "(mean over evals)"
            rows.append([f"return difference {at}", f"{stat['mean']:+.0f}", interval(stat, 0)])
        elif key.endswith("_ratio"):
            what = key.removeprefix("steps_to_").removesuffix("_ratio").replace("_", " ")
            undefined = (
                f" ({stat['undefined']:.0%} of resamples undefined)" if stat["undefined"] else ""
            )
            rows.append(
                [
                    f"ratio of median env steps to {what}",
                    f"{stat['ratio']:.2f}",
                    interval(stat, 2, sign=False) + undefined,
                ]
            )
    lines = [f"Paired over seeds {seeds}, {name.replace('_', ' ')} (bootstrap 95% interval):\n"]
    lines += report.markdown_table(["figure", "estimate", "95% interval"], rows)
    return "\n".join(lines) + "\n"


def make_report(args: argparse.Namespace) -> None:
    rows = read_runs(Path(args.root))
    if not rows:
        raise FileNotFoundError(f"no <task>/<variant>/seed<k>/eval.csv under {args.root}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report.write_csv(out / "evals.csv", rows)
    thresholds = {**THRESHOLDS, **dict(args.threshold or [])}
    budgets = defaultdict(list)
    for task, budget in args.budget or []:
        budgets[task].append(int(budget))
    summary = summarise(rows, thresholds, budgets)
    for task, variants in planner_true_gains(Path(args.root)).items():
        if task in summary:
            summary[task]["planner_true_gains"] = variants
    for task, variants in task_curves(rows).items():
        report.plot_curves(out / f"{task}.png", variants, title=task, xlabel="env steps")
    figures = [f"{task}.png" for task in task_curves(rows)]
    report.publish(out, "learning", table_markdown(summary), summary=summary, figures=figures)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="run a sweep through Hydra multirun")
    p_run.add_argument("--tasks", nargs="+", default=["halfcheetah", "hopper"])
    p_run.add_argument("--presets", nargs="+", default=list(PRESETS))
    p_run.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p_run.add_argument("--scale", default="cpu", help="recipe scale group (cpu, full, tiny)")
    p_run.add_argument(
        "--launcher",
        default="joblib",
        help="Hydra launcher: joblib (this machine), submitit_local, submitit_slurm, ray, ...",
    )
    p_run.add_argument("--jobs", type=int, default=2, help="runs side by side (joblib)")
    p_run.add_argument("--threads", type=int, default=1, help="torch threads per run")
    p_run.add_argument("--root", default="runs/learning", help="where the runs live")
    p_run.add_argument(
        "--run-dir",
        help="run_dir template (default <root>/${task.name}/${preset.name}/seed${seed})",
    )
    p_run.add_argument("overrides", nargs="*", help="extra recipe overrides (after --)")
    p_cmp = sub.add_parser("compare", help="run the frozen comparison (COMPARISON), resumable")
    p_cmp.add_argument("--root", default="runs/compare")
    p_cmp.add_argument("--jobs", type=int, default=2)
    p_cmp.add_argument("--threads", type=int, default=1)
    p_rep = sub.add_parser("report", help="CSV, table and pictures of the runs under --root")
    p_rep.add_argument("--root", default="runs/learning")
    p_rep.add_argument("--out", default="benchmarks/results/learning_cpu")
    p_rep.add_argument(
        "--threshold", nargs=2, action="append", metavar=("TASK", "RETURN"), type=str
    )
    p_rep.add_argument("--budget", nargs=2, action="append", metavar=("TASK", "STEPS"))
    args = parser.parse_args()
    if args.command == "report" and args.threshold:
        args.threshold = [(t, float(v)) for t, v in args.threshold]
    {"run": run, "compare": compare, "report": make_report}[args.command](args)


if __name__ == "__main__":
    main()
