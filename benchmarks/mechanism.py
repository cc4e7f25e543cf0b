"""The mechanism experiment at fair volume: what SAC learns from each kind of imagined data.

    python benchmarks/mechanism.py --tasks hopper --arms none mbpo demorl --seeds 0 1 2 3 4 5 6
    python benchmarks/mechanism.py --workers 2                    # every arm, two runs side by side
    python benchmarks/mechanism.py --report-only                  # tables, figures, JSON from the runs

The claim of the paper, isolated from exploration and budgets (``benchmarks/experiment.py``):
every arm has the same real data (one fixed buffer of 10,000 HalfCheetah-v5 / Hopper-v5 steps
from ONE short SAC recipe run) and the same world model (fitted on it once for
:data:`MODEL_EPOCHS` epochs), both saved under ``--out``. From identical initial SAC weights
per seed, SAC (``make_sac_loss`` and the library's ``SACUpdate``: polyak 0.995, Adam 3e-4,
batch 256, gamma 0.99, MBPO's target entropy) makes ``--updates`` updates on
``MixedReplayBuffer(D_ENV, D_MPC)``. ``D_MPC`` (a ``ModelBasedImagination`` on the fixed
model, keeping the last :data:`RETAIN_ROUNDS` rounds as MBPO keeps one epoch of 4) is refilled
every ``--refresh-every`` updates with the current actor.

Unlike the first design (``results/mechanism*``: MBPO's arm got a fifth of the planner's
transitions), every imagined arm of :data:`ARMS` gets the same imagined transitions per SAC
update (``--imagined-per-update``) or MBPO's own (``volume="mbpo"``); they differ in the data:

- ``none`` (real data only), ``mbpo`` (MBPO's sampled policy rollouts at H = 1) and
  ``demorl`` (the DMD-MPC planner, :data:`PLANNERS`, H = 5, its whole rollout stored);
- the decomposition: the policy's own H = 5 rollouts, sampled and mean (imagined states,
  determinism), the plan's first step alone and with the policy's noise;
- one inner-loop option each on top of ``demorl`` (labels, stored actions, terminal value,
  the TD3+BC term), real ratio 0.8, and MBPO's own volume.

Each round's start states come from a stream seeded by (seed, round), outside SAC's random
stream (arms drawing more start states draw more of that stream). Each run evaluates the
deterministic actor at ``--eval-points`` evenly spaced update counts on ``--eval-episodes``
episodes with fixed seeds, and its critic's ``Q(s, pi(s))`` against the policy's soft
Monte-Carlo return from 16 real states; the planner arms also log the planner's true gain
per round (``SimulatorReplay``, 32 start states) and the plan-then-policy gain (50 more steps).
One run (its settings, fixed inputs and SAC loop) is ``mechanism_run.py``'s :func:`run_one`.

The report (``benchmarks/report.py``): per task the mean eval return per arm at each update
count, the paired differences of :data:`COMPARISONS` (bootstrap 95% intervals over seeds) at
each and over the eval points after 0, the planners' true gains. :data:`TARGET`, :data:`ARMS`
and :data:`DECISION_RULE` were fixed before the runs. Resumable: each run writes
``runs/<task>_<arm>_seed<k>.json``; a rerun skips those with the same settings.
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

import experiment
import report
import torch
from mechanism_design import (
    ARMS,
    COMPARISONS,
    DECISION_RULE,
    DEFAULT_IMAGINED_PER_UPDATE,
    PLANNER_HORIZON,
    PRIMARY,
    REAL_RATIO,
    TARGET,
    decision,
)
from mechanism_run import (
    BATCH_SIZE,
    MBPO_ROLLOUTS_PER_ROUND,
    MODEL_EPOCHS,
    REAL_STEPS,
    RESULTS,
    RETAIN_ROUNDS,
    RUN_SETTINGS,
    SIZING,
    TASKS,
    RunSpec,
    prepare_task,
    run_one,
    subset_buffer,  # noqa: F401  (re-exported: the --real-subset leg)
)
from stats import excludes_zero_above, paired_bootstrap  # noqa: F401  (re-exported)

# ---------------------------------------------------------------- report
# per task: mean return per arm and eval point, paired differences, true gains; as markdown
summarise = partial(report.summarise_arms, arms=ARMS, comparisons=COMPARISONS, target=PRIMARY)
markdown_table = partial(report.arms_table, horizon=PLANNER_HORIZON, target=PRIMARY)


def readme(out: Path, runs: list[dict], summary: dict, table: str, command: str, note) -> str:
    one = report.common_settings(runs, (*RUN_SETTINGS, "max_episode_steps"))
    return report.readme(
        "The mechanism experiment",
        "`benchmarks/mechanism.py` (read its docstring for the design). "
        f"{TARGET[0].upper() + TARGET[1:]}.",
        report.runs_paragraph(out),
        f"This report: `{command}`",
        f"Sizing: {note or SIZING}",
        f"Settings of the runs: {one}; real ratio {REAL_RATIO} (unless the arm says), batch {BATCH_SIZE}, planner horizon\n"
        f"{PLANNER_HORIZON}, D_MPC keeps {RETAIN_ROUNDS} rounds, the model's epochs as its fit says "
        "(below). MBPO makes\n"
        f"{MBPO_ROLLOUTS_PER_ROUND:,} rollouts per model round for\n"
        f"{TASKS['halfcheetah'].mbpo_updates_per_round:,} (HalfCheetah) /\n"
        f"{TASKS['hopper'].mbpo_updates_per_round:,} (Hopper) updates; here every imagined arm gets\n"
        f"{one['imagined_per_update']} imagined transitions per update (or MBPO's own), a "
        f"round every {one['refresh_every']} updates. Decision rule: {DECISION_RULE}.",
        "Data and model:\n" + "\n".join(experiment.describe_inputs(out, summary)),
        report.runs_footer(runs),
        table,
    )


def make_report(
    out: Path,
    command: str,
    note: str | None = None,
    *,
    arms=None,
    tasks=None,
    report_dir: Path | None = None,
) -> dict:
    """The report of ``out``'s runs (of ``arms`` and ``tasks`` only, if given) into
    ``report_dir`` (or ``out``).

    Every figure is over the seeds that all its arms finished: a group of arms run on fewer
    seeds (a decomposition) gets its own ``report_dir`` so as not to cut the others' seeds.
    """
    runs = report.read_runs(out / "runs", arms)
    if tasks is not None:  # a task's own diagnostic leaves the other task's runs out
        runs = [r for r in runs if r["task"] in tasks]
    dest = report_dir or out
    dest.mkdir(parents=True, exist_ok=True)
    summary = summarise(runs)
    title = "{env_id}: fixed real buffer, imagined data by arm"
    figures = report.plot_arms(dest, summary, runs, title=title, xlabel="SAC updates")
    verdict = decision(summary)
    table = markdown_table(summary) + "\n\n" + report.verdict_markdown(verdict)
    return report.publish(
        dest,
        "mechanism",
        table + "\n",
        readme_text=readme(out, runs, summary, table, command, note),
        target=TARGET,
        target_met_on=[n for n, s in summary.items() if s.get("target_met")],
        decision=verdict,
        runs=len(runs),
        figures=figures,
        summary=summary,
    )


# ---------------------------------------------------------------- CLI
def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["halfcheetah", "hopper"], choices=TASKS)
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--updates", type=int, default=2500, help="SAC updates per run")
    parser.add_argument("--refresh-every", type=int, default=625, help="updates per D_MPC round")
    parser.add_argument(  # imagined transitions per SAC update of every arm at equal volume
        "--imagined-per-update", type=float, default=DEFAULT_IMAGINED_PER_UPDATE
    )
    parser.add_argument("--eval-points", type=int, default=5)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--max-episode-steps", type=int, default=None, help="default: the task's")
    parser.add_argument("--workers", type=int, default=2, help="runs side by side, 1 thread each")
    parser.add_argument("--out", type=Path, default=RESULTS)
    # for the tests only: a smaller model fit and random buffer
    parser.add_argument("--model-epochs", type=int, default=MODEL_EPOCHS, help=argparse.SUPPRESS)
    parser.add_argument("--real-steps", type=int, default=REAL_STEPS, help=argparse.SUPPRESS)
    parser.add_argument(
        "--real-subset",
        type=int,
        help="the scarce-data leg: a uniform random subset of this many transitions of the "
        "full buffer (in the default --out), the model fitted on it (mechanism_design.SCARCE)",
    )
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument(
        "--report-dir", type=Path, help="write the report of --arms' runs here (default: --out)"
    )
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--note", help="the README's sizing paragraph (default: the defaults')")
    return parser.parse_args(argv)


def main(argv=None) -> dict | None:
    args = parse_args(argv)
    command = "python benchmarks/mechanism.py " + " ".join(sys.argv[1:] if argv is None else argv)
    out = args.out.resolve()
    torch.set_num_threads(1)
    if not args.report_only:
        common = {k: getattr(args, k) for k in RUN_SETTINGS}
        specs = [
            RunSpec(name, arm, seed, **common, out=str(out),
                    max_episode_steps=args.max_episode_steps or TASKS[name].max_episode_steps)
            for seed in args.seeds  # seed-major: a stopped sweep leaves whole seeds
            for name in args.tasks
            for arm in args.arms
        ]  # fmt: skip
        todo = [s for s in specs if not s.done()]
        if todo:
            report.record_command(out, command)
        done = len(specs) - len(todo)
        print(f"# {done} of {len(specs)} runs done; {len(todo)} to run", flush=True)
        prepare = partial(
            prepare_task,
            out=str(out),
            model_epochs=args.model_epochs,
            real_steps=args.real_steps,
            real_subset=args.real_subset,
        )
        list(experiment.side_by_side(prepare, args.tasks, args.workers))
        for spec, r in zip(todo, experiment.side_by_side(run_one, todo, args.workers), strict=True):
            final = r["evals"][-1]["mean"]
            print(f"# {spec.task}/{spec.arm}/seed{spec.seed}: final {final:.1f}, {r['seconds']}")
    if args.no_report:
        return None
    return make_report(
        out, command, args.note, arms=args.arms, tasks=args.tasks, report_dir=args.report_dir
    )


if __name__ == "__main__":
    main()
