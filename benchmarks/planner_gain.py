"""True planner gain: the planner's sequences vs the policy's own, replayed in the real simulator.

    python benchmarks/planner_gain.py                                  # presets, both tasks, both policies
    python benchmarks/planner_gain.py --variants diagnostic --policies untrained
    python benchmarks/planner_gain.py --tasks Hopper-v5 --horizon 10 --variants demorl feedback
    python benchmarks/planner_gain.py --budget --tasks HalfCheetah-v5 InvertedPendulum-v5 Hopper-v5

For each task: an ensemble fitted on 5,000 random transitions (a fixed number
of epochs, so that the figures repeat), ``--states`` start states from those
transitions, and two policies: an untrained SAC actor (seeded) and one
trained by a short recipe run (its SAC loss saved under
``benchmarks/results/planner_gain/policies/``; ``--train-policies`` makes
them, the command is in that folder's README). Each variant is a set of
planner settings; the presets' settings are composed by Hydra from the
recipe's config (``recipes/config``), so the figures follow the presets. For every (task, policy, variant):
the mean true ``H``-step gain of the plans over the policy's own closed-loop
sequence (:func:`torchrl_demorl.evaluation.measure_planner_gain`), its
standard error, the fraction of start states improved, the gain of what goes
into ``D_MPC`` (plans kept only where they beat the policy on the model), the
model's predicted gain and the sign agreement of the two.

Prints one JSON line per result, then all of them as one JSON line last.

``--budget`` (issue 20): cost-aware variants of the ``demorl`` planner, their true gain
against the counted model steps (``planner_budget.py``, its grid, rule and outputs);
``--budget-online-profile``: where an online plan's time goes. The setup
both share (the fitted model, the actors, the planner from a preset) is in
``planner_gain_setup.py``.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import time
from pathlib import Path

import torch
import yaml
from planner_budget import BUDGET_RESULTS, run_budget, run_online_profile
from planner_gain_setup import (
    MODEL_EPOCHS,
    dotted,
    load_task,
    make_loss,
    make_planner,
    merged,
    preset_planner_settings,
    train_policies,
)
from provenance import provenance

from torchrl_demorl.evaluation import measure_planner_gain
from torchrl_demorl.objectives import SoftStateValue
from torchrl_demorl.planners._legacy import FLAT_PLANNER_KEYS, flat_planner_keys

# Settings compared by the diagnostic (each on top of the `demorl` preset's whole planner block,
# section by section: planner_gain_setup.merged).
FEEDBACK = {"shift": {"name": "feedback"}}  # plans as offsets around the policy's mean
DIAGNOSTIC = {
    "sampled_scores": {"stepper": {"scoring": "sample"}},
    "shared_elite": {"stepper": {"scoring": "mean"}},
    "elite_mean": {"stepper": {"scoring": "elite_mean"}},
    "alpha1": {"alpha": 1.0},
    "alpha1_iter3": {"alpha": 1.0, "iterations": {"steps": 3}},
    "alpha1_iter5": {"alpha": 1.0, "iterations": {"steps": 5}},
    "std0.15": {"proposal": {"action_std": 0.15}},
    "std0.5": {"proposal": {"action_std": 0.5}},
    "mean_shift": {"shift": {"sample": False}},
    "feedback": FEEDBACK,
    "feedback_alpha1_iter3": {**FEEDBACK, "alpha": 1.0, "iterations": {"steps": 3}},
    "no_value": {"value": None},
}


def print_table(results: list[dict]) -> None:
    """The results as a markdown table (before the JSON line)."""
    print(
        "| task | policy | variant | true gain (+- s.e.) | improved | win rate | D_MPC gain "
        "| predicted | sign agreement | plan used | true score gain (with V) "
        "| plan-then-policy gain (+- s.e.) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['task']} | {r['policy']} | {r['variant']} | {r['mean_true_gain']:+.3f} "
            f"({r['stderr_true_gain']:.3f}) | {r['fraction_improved']:.0%} | {r['win_rate']:.0%} "
            f"| {r['mean_true_data_gain']:+.3f} | {r['mean_predicted_gain']:+.3f} "
            f"| {r['sign_agreement']:.0%} | {r['plan_used_fraction']:.0%} "
            f"| {r['mean_true_score_gain']:+.3f} "
            f"| {r.get('mean_true_tail_gain', float('nan')):+.2f} ({r.get('stderr_true_tail_gain', float('nan')):.2f}) |"
        )


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["HalfCheetah-v5", "InvertedPendulum-v5"])
    parser.add_argument("--policies", nargs="+", default=["untrained", "trained"])
    parser.add_argument(
        "--variants",
        nargs="+",
        default=["presets"],
        help="'presets' (demorl, mopac), 'diagnostic', or names of presets / diagnostic entries",
    )
    parser.add_argument(
        "--grid",
        nargs="+",
        metavar="KEY=V1,V2",
        help="product of planner settings on top of the demorl preset's (dotted keys of its "
        "sections), e.g. alpha=0.5,1.0 iterations.steps=1,5 (replaces --variants)",
    )
    parser.add_argument(
        "--tail-steps",
        type=int,
        default=50,
        help="policy steps after the H planned ones for the plan-then-policy gain (0: off)",
    )
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--horizon", type=int, default=5)
    parser.add_argument("--transitions", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", type=Path, default=Path("/tmp/planner_gain_cache"))
    parser.add_argument("--train-policies", action="store_true")
    parser.add_argument(
        "--budget",
        action="store_true",
        help="true gain vs model steps of BUDGET_GRID (issue 20): Pareto table, figure, JSON",
    )
    parser.add_argument("--budget-variants", nargs="+", help="a subset of BUDGET_GRID's names")
    parser.add_argument("--budget-dir", type=Path, default=BUDGET_RESULTS)
    parser.add_argument(
        "--budget-timing",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="seconds per start state at 1 and 2 threads, reference and chosen variant",
    )
    parser.add_argument(
        "--budget-posthoc",
        action="store_true",
        help="also run BUDGET_POSTHOC (added after the sweep; never frozen by the rule)",
    )
    parser.add_argument(
        "--budget-time-variants", nargs="+", help="also time these (beside reference, chosen)"
    )
    parser.add_argument(
        "--budget-online",
        action="store_true",
        help="BUDGET_ONLINE_GRID at H = 15 (online MPC, issue 20 item 4) and its latencies",
    )
    parser.add_argument(
        "--budget-online-profile",
        action="store_true",
        help="where an online plan's time goes (first task, H = 15, one thread): its latency "
        "against its sequential model steps, one step against its bare forward",
    )
    parser.add_argument("--profile-repeats", type=int, default=30)
    return parser.parse_args(argv)


def main() -> None:
    args = parse_args()
    if args.train_policies:
        train_policies(args.tasks)
        return
    if args.budget_online_profile:
        run_online_profile(args)
        return
    if args.budget:
        run_budget(args)
        return

    variants: dict[str, dict] = {}
    if args.grid:
        keys, values = [], []
        for item in args.grid:
            key, _, vals = item.partition("=")
            keys.append(key)
            values.append([yaml.safe_load(v) for v in vals.split(",")])
            if flat_planner_keys({key: values[-1][0]}):  # the results READMEs' older commands
                raise SystemExit(
                    f"--grid {key}: 0.2's flat planner key; write the dotted key of its section, "
                    f"{FLAT_PLANNER_KEYS[key]} (the READMEs' commands ran at their recorded commit)"
                )
        base = preset_planner_settings("demorl")
        for combo in itertools.product(*values):
            name = " ".join(f"{k}={v}" for k, v in zip(keys, combo))
            deltas = (dotted(k, v) for k, v in zip(keys, combo))
            variants[name] = functools.reduce(merged, deltas, base)
        args.variants = []
    for name in args.variants:
        if name == "presets":
            names = ["demorl", "mopac"]
        elif name == "diagnostic":
            names = ["demorl", *DIAGNOSTIC]
        else:
            names = [name]
        for n in names:
            base = preset_planner_settings("demorl")
            variants[n] = (
                merged(base, DIAGNOSTIC[n]) if n in DIAGNOSTIC else preset_planner_settings(n)
            )
        variants.setdefault(
            "policy (alpha=0)", merged(preset_planner_settings("demorl"), {"alpha": 0.0})
        )

    results = []
    for env_id in args.tasks:
        model_env, observations, replay, note = load_task(env_id, args, epochs=MODEL_EPOCHS)
        for kind in args.policies:
            loss = make_loss(env_id, observations.shape[-1], model_env.action_spec, kind, args.seed)
            for name, settings in variants.items():
                planner = make_planner(
                    model_env, loss, settings, horizon=args.horizon, seed=args.seed
                )
                torch.manual_seed(args.seed)
                t1 = time.perf_counter()
                # every variant's real score with the same critic, value in the planner or not
                _, summary = measure_planner_gain(
                    planner,
                    observations,
                    replay,
                    value=SoftStateValue.from_sac_loss(loss),
                    tail_steps=args.tail_steps,
                )
                row = {
                    "task": env_id,
                    "policy": kind,
                    "variant": name,
                    "horizon": args.horizon,
                    **{k: round(v, 4) if isinstance(v, float) else v for k, v in summary.items()},
                    "seconds": round(time.perf_counter() - t1, 2),
                    "settings": settings,
                }
                results.append(row)
                print(json.dumps(row), flush=True)
        print(note, flush=True)
    print_table(results)
    print(
        json.dumps(
            {
                "benchmark": "planner_gain",
                "states": args.states,
                "horizon": args.horizon,
                "transitions": args.transitions,
                "model_epochs": MODEL_EPOCHS,
                "tail_steps": args.tail_steps,
                "results": results,
                **provenance(),
            }
        )
    )


if __name__ == "__main__":
    main()
