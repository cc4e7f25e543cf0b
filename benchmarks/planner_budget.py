"""``planner_gain.py --budget`` (issue 20): the planner's true gain per counted model step.

    python benchmarks/planner_gain.py --budget --tasks HalfCheetah-v5 InvertedPendulum-v5 Hopper-v5
    python benchmarks/planner_gain.py --budget --budget-online      # H = 15, online latency
    python benchmarks/planner_gain.py --budget-online-profile       # where its time goes

Every variant of :data:`BUDGET_GRID` (cost-aware settings on top of the ``demorl`` planner,
named in :data:`BUDGET_VARIANTS`) on every task x actor cell, its true gain against the
counted model steps per start state (the planner's ``model_steps`` statistic), each compared
with the reference on the same start states (paired); a Pareto table, a figure and JSON under
``benchmarks/results/planner_budget/`` (cells cached per variant: a rerun skips what is done),
the variant :data:`BUDGET_RULE` picks, and the seconds per start state at one and two threads
beside the bare ``baddbmm`` forward of the same shapes (``planner_latency.py``).
``--budget-online-profile``: :func:`run_online_profile`.
"""

from __future__ import annotations

import functools
import json
import math
import time
from pathlib import Path

import torch
from planner_gain_setup import (
    MODEL_EPOCHS,
    POLICIES,
    load_task,
    make_loss,
    make_planner,
    merged,
    preset_planner_settings,
    same_planner,
)
from planner_latency import budget_timing, online_latencies, online_profile
from provenance import ROOT, provenance
from tensordict import TensorDict

from torchrl_demorl.evaluation import gain_summary, true_gain_of_round
from torchrl_demorl.objectives import SoftStateValue

BUDGET_RESULTS = ROOT / "benchmarks" / "results" / "planner_budget"

# The decision rule, fixed before the sweep (issue 20, item 3; this constant was committed
# before any --budget run). On every task x actor cell the variant and the reference (the
# frozen `demorl` planner, BUDGET_GRID["reference"]) plan from the same start states, so their
# per-state true gains are paired. A variant QUALIFIES on a cell if
#     mean(g_v) >= mean(g_ref) - BUDGET_SE_MARGIN * s.e.(g_v - g_ref)     (paired difference)
#  or mean(g_v) >= BUDGET_GAIN_FRACTION * mean(g_ref).
# The rule FREEZES the qualifying-on-every-cell variant with the fewest model steps per start
# state (the `model_steps` stat; its largest value over the cells, as early stopping can
# differ by cell), ties broken by the larger smallest-over-cells gain ratio g_v / g_ref; it
# must spend fewer model steps than the reference on every cell, else nothing is frozen.
# The target (>= 90 % of the gain at <= 25 % of the model steps on every cell) is
# reported beside it, not used to choose.
BUDGET_SE_MARGIN = 1.0
BUDGET_GAIN_FRACTION = 0.9
BUDGET_RULE = (
    "on every task x actor cell: mean true gain >= reference - 1 s.e. of the paired "
    "difference, or >= 90 % of the reference's; of those, the fewest model steps per start "
    "state (largest over cells), fewer than the reference's"
)


# The sweep's grid, fixed with the rule before the sweep (commit dd2f7bd), each entry on top
# of the `demorl` preset's planner block (N = 100 candidates, 5 iterations, H = 5: 2,500 model
# steps per start state). Single knobs, then combinations in iCEM's spirit (Pinneri et al.,
# CoRL 2020: colored noise beta 2-4, population decay 1.25, 30 % of the elites kept, fewer
# candidates and iterations).
def _n(m: int) -> dict:  # the grid's knobs, each a planner section's (planner_gain_setup.merged)
    return {"num_candidates": m}


def _steps(k: int) -> dict:
    return {"iterations": {"steps": k}}


def _decay(rate: float) -> dict:
    return {"iterations": {"population": {"rate": rate}}}


def _carry(fraction: float) -> dict:
    return {"iterations": {"elite_carry": {"fraction": fraction}}}


def _stop(tolerance: float) -> dict:
    return {"iterations": {"early_stop": {"tolerance": tolerance}}}


def _with(*deltas: dict) -> dict:
    return functools.reduce(merged, deltas, {})


BETA2 = {"proposal": {"name": "colored_noise", "beta": 2.0}}
ICEM = _with(BETA2, _decay(1.25), _carry(0.3))
BUDGET_GRID: dict[str, dict] = {
    "reference": {},
    "n50": _n(50),
    "n25": _n(25),
    "iter3": _steps(3),
    "iter2": _steps(2),
    "iter1": _steps(1),
    "beta2": BETA2,
    "decay1.25": _decay(1.25),
    "decay2": _decay(2.0),
    "carry0.3": _carry(0.3),
    "stop0.1": _stop(0.1),
    "n50_iter3": _with(_n(50), _steps(3)),
    "n25_iter3": _with(_n(25), _steps(3)),
    "n50_iter2": _with(_n(50), _steps(2)),
    "icem": ICEM,
    "icem_decay2": _with(ICEM, _decay(2.0)),
    "icem_n50": _with(_n(50), ICEM),
    "icem_n50_iter3": _with(_n(50), _steps(3), ICEM),
    "icem_n25": _with(_n(25), ICEM),
    "icem_n25_iter3": _with(_n(25), _steps(3), ICEM),
    "beta2_carry_n25_iter3": _with(_n(25), _steps(3), BETA2, _carry(0.3)),
    "beta2_n50_iter2": _with(_n(50), _steps(2), BETA2),
    "icem_decay2_stop0.1": _with(ICEM, _decay(2.0), _stop(0.1)),
}

# Added AFTER the sweep (commit dd2f7bd fixed BUDGET_GRID and the rule; the sweep found no
# variant meeting the rule): colored noise was the one knob that raised the gain at equal
# cost, so these combine it with fewer candidates / iterations. Exploratory only: `--budget
# --budget-posthoc` runs them; the rule never freezes them (choose_budget_variant skips them).
BUDGET_POSTHOC: dict[str, dict] = {
    "beta2_n50": _with(_n(50), BETA2),
    "beta2_iter3": _with(_steps(3), BETA2),
    "beta2_n50_iter3": _with(_n(50), _steps(3), BETA2),
}

# Every named variant: the grids above and the online sweep's own four; each written once.
BUDGET_VARIANTS: dict[str, dict] = {
    **BUDGET_GRID,
    **BUDGET_POSTHOC,
    "beta2_n25": _with(_n(25), BETA2),
    "beta2_decay2": _with(BETA2, _decay(2.0)),
    "beta2_n50_decay2": _with(_n(50), BETA2, _decay(2.0)),
    "beta2_n25_decay2": _with(_n(25), BETA2, _decay(2.0)),
}

# The confirmation, written after the seed-0 sweep and committed before its run: the cheapest
# post-hoc variant meeting the rule on every cell at seed 0 (beta2_n50, 1,250 model steps
# per start state, 50 %) is measured again with --seed 1: a fresh model fit on fresh random
# transitions, fresh start states, a fresh untrained actor and fresh planner draws (the
# trained actors are the same files). It is CONFIRMED if it meets BUDGET_RULE's per-cell test
# on every cell at seed 1. Being post hoc, it is not frozen either way: the lead decides.
BUDGET_CONFIRM = ("beta2_n50", 1)


# Online MPC (issue 20 item 4, `act_with_planner`): the same options at the online horizon,
# H = 15 (the demorl preset's last horizon), written 2026-12-18 09:05 UTC before any run. Every
# variant but `iter1` keeps the 5 DMD iterations the latency target names; `iter1` is
# the 1-iteration figure the target is reported beside (never chosen). The reference plans
# 100 x 5 x 15 = 7,500 model steps per state.
BUDGET_ONLINE_GRID: dict[str, dict] = {
    name: BUDGET_VARIANTS[name]
    for name in ("reference", "iter1", "n50", "n25", "decay2", "beta2_n50", "beta2_n25")
    + ("beta2_decay2", "beta2_n50_decay2", "beta2_n25_decay2", "icem_n50", "icem_n25")
}
BUDGET_ONLINE_HORIZON = 15
BUDGET_ONLINE_RULE = (
    "at H = 15 on every task x actor cell, BUDGET_RULE's per-cell test against the reference "
    "(5 iterations x 100 candidates); of the 5-iteration variants that pass on every cell, "
    "the one with the fewest model steps per start state is chosen; the issue's latency "
    "target is met if its online plan (one state, H 15, one thread, median of 30 after 5 "
    "warm-ups, on the idle machine) takes <= 15 ms"
)


def paired_comparison(gain: torch.Tensor, reference: torch.Tensor) -> dict:
    """Mean gains, the paired difference and its s.e., the ratio, and whether the rule holds.

    Examples:
        >>> import torch
        >>> c = paired_comparison(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 2.0, 4.0]))
        >>> round(c["difference"], 3), round(c["ratio"], 3), c["meets_rule"]
        (-0.333, 0.857, True)
    """
    gain, reference = gain.double(), reference.double()
    diff = gain - reference
    n = diff.numel()
    se = float(diff.std() / math.sqrt(n)) if n > 1 else math.nan
    mean, ref = float(gain.mean()), float(reference.mean())
    within = mean >= ref - BUDGET_SE_MARGIN * se if n > 1 else mean >= ref
    share = ref > 0 and mean >= BUDGET_GAIN_FRACTION * ref
    return {
        "gain": mean,
        "reference_gain": ref,
        "difference": float(diff.mean()),
        "stderr_difference": se,
        "ratio": mean / ref if ref != 0 else math.nan,
        "meets_rule": bool(within or share),
    }


def pareto_front(points: dict[str, tuple[float, float]]) -> list[str]:
    """Names not dominated in (fewer model steps, higher gain), sorted by model steps.

    A point is dominated when another spends no more model steps and gains at least as
    much, one of the two strictly.

    Examples:
        >>> pareto_front({"a": (100, 1.0), "b": (50, 1.0), "c": (200, 2.0), "d": (60, 0.5)})
        ['b', 'c']
    """

    def dominated(name):
        s, g = points[name]
        return any(
            (s2 <= s and g2 >= g) and (s2 < s or g2 > g)
            for other, (s2, g2) in points.items()
            if other != name
        )

    return sorted((n for n in points if not dominated(n)), key=lambda n: points[n])


def choose_budget_variant(
    cells: dict[str, dict[str, dict]], *, ineligible: tuple[str, ...] = tuple(BUDGET_POSTHOC)
) -> str | None:
    """The variant :data:`BUDGET_RULE` freezes (``None``: none qualifies on every cell).

    Args:
        cells: ``{cell: {variant: row}}``, each row with ``"model_steps"`` and the
            :func:`paired_comparison` fields, the reference under ``"reference"``.
        ineligible: names never chosen (default: :data:`BUDGET_POSTHOC`, exploratory,
            added after the sweep).
    """
    names = set.intersection(*(set(rows) for rows in cells.values())) - {"reference"}
    names -= set(ineligible)
    candidates = []
    for name in names:
        rows = [cells[c][name] for c in cells]
        refs = [cells[c]["reference"] for c in cells]
        if not all(r["meets_rule"] for r in rows):
            continue
        if not all(r["model_steps"] < ref["model_steps"] for r, ref in zip(rows, refs)):
            continue
        worst_ratio = min(r["ratio"] for r in rows)
        candidates.append((max(r["model_steps"] for r in rows), -worst_ratio, name))
    return min(candidates)[2] if candidates else None


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    tmp.replace(path)


def run_budget_cell(
    env_id, kind, *, model_env, loss, observations, replay, grid, horizon, seed, path
) -> dict[str, dict]:
    """Every variant of ``grid`` on one task x actor cell; cached in ``path`` per variant.

    A rerun skips the variants whose settings are already in ``path``. Each row keeps the
    per-state true gains (for the paired comparison with the reference).
    """
    cell = json.loads(path.read_text()) if path.exists() else {}
    base = preset_planner_settings("demorl")
    for name, delta in grid.items():
        settings = merged(base, delta)
        cached = cell.get(name, {})
        same = "settings" in cached and same_planner(cached["settings"], settings)
        if same and cached.get("horizon", 5) == horizon:
            continue
        planner = make_planner(model_env, loss, settings, horizon=horizon, seed=seed)
        torch.manual_seed(seed)
        t0 = time.perf_counter()
        start = TensorDict({"observation": observations}, [observations.shape[0]])
        _, stats = planner.plan_rollout(start, return_stats=True)
        plan_s = time.perf_counter() - t0
        per_state = true_gain_of_round(
            planner, observations, stats, replay, value=SoftStateValue.from_sac_loss(loss)
        )
        summary = gain_summary(per_state)
        cell[name] = {
            "task": env_id,
            "policy": kind,
            "variant": name,
            "settings": settings,
            "horizon": horizon,
            "model_steps": float(stats["model_steps"].double().mean()),
            "iterations": float(stats["iterations"].double().mean()),
            "plan_seconds": round(plan_s, 3),
            "mean_true_gain": summary["mean_true_gain"],
            "stderr_true_gain": summary["stderr_true_gain"],
            "fraction_improved": summary["fraction_improved"],
            "mean_predicted_gain": summary["mean_predicted_gain"],
            "true_gain": [round(float(g), 5) for g in per_state["true_gain"]],
        }
        print(
            json.dumps({k: v for k, v in cell[name].items() if k not in ("true_gain", "settings")}),
            flush=True,
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_json(path, cell)
    return {name: cell[name] for name in grid}


def compare_cell(rows: dict[str, dict]) -> dict[str, dict]:
    """Each row with its :func:`paired_comparison` against the cell's reference."""
    ref = torch.tensor(rows["reference"]["true_gain"])
    return {
        name: {**row, **paired_comparison(torch.tensor(row["true_gain"]), ref)}
        for name, row in rows.items()
    }


def budget_table(
    cells: dict[str, dict[str, dict]], chosen: str | None, *, marked: dict[str, str] | None = None
) -> str:
    """Markdown: one row per variant, its model steps and each cell's gain (Pareto marked).

    ``marked``: a note after some names (default: ``(post hoc)`` after :data:`BUDGET_POSTHOC`'s).
    """
    if marked is None:
        marked = {name: "post hoc" for name in BUDGET_POSTHOC}
    names = list(next(iter(cells.values())))
    fronts = {
        c: set(pareto_front({n: (r["model_steps"], r["gain"]) for n, r in rows.items()}))
        for c, rows in cells.items()
    }
    ref_steps = max(cells[c]["reference"]["model_steps"] for c in cells)
    head = "| variant | model steps / state | of reference | " + " | ".join(cells) + " | rule |"
    lines = [head, "|" + "---|" * (4 + len(cells))]
    order = sorted(names, key=lambda n: max(cells[c][n]["model_steps"] for c in cells))
    for name in order:
        steps = max(cells[c][name]["model_steps"] for c in cells)
        parts = []
        for c in cells:
            r = cells[c][name]
            mark = "**" if name in fronts[c] else ""
            ok = "" if name == "reference" else (" ok" if r["meets_rule"] else " no")
            parts.append(
                f"{mark}{r['gain']:+.3f}{mark} ({r['difference']:+.3f} +- "
                f"{r['stderr_difference']:.3f}, {r['ratio']:.0%}){ok}"
            )
        every = all(cells[c][name]["meets_rule"] for c in cells)
        rule = "reference" if name == "reference" else ("every cell" if every else "no")
        label = f"**{name}** (frozen)" if name == chosen else name
        label += f" ({marked[name]})" if name in marked else ""
        lines.append(
            f"| {label} | {steps:,.0f} | {steps / ref_steps:.0%} | "
            + " | ".join(parts)
            + f" | {rule} |"
        )
    return "\n".join(lines)


def budget_figure(
    cells: dict[str, dict[str, dict]], chosen: str | None, path: Path, *, horizon: int = 5
) -> None:
    """True gain vs model steps per start state (log x), one panel per cell."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(3, len(cells))
    rows_n = math.ceil(len(cells) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(5 * cols, 4 * rows_n), squeeze=False)
    for ax in axes.flat[len(cells) :]:
        ax.axis("off")
    for ax, (cell, rows) in zip(axes.flat, cells.items()):
        front = pareto_front({n: (r["model_steps"], r["gain"]) for n, r in rows.items()})
        for name, r in rows.items():
            color = "k" if name == "reference" else ("C3" if name == chosen else "C0")
            ax.errorbar(
                r["model_steps"],
                r["gain"],
                yerr=r["stderr_difference"] if name != "reference" else r["stderr_true_gain"],
                fmt="*" if name == "reference" else "o",
                ms=12 if name in ("reference", chosen) else 5,
                color=color,
                alpha=0.9,
            )
            if name in front or name in ("reference", chosen):
                ax.annotate(
                    name,
                    (r["model_steps"], r["gain"]),
                    fontsize=6,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
        xs = [rows[n]["model_steps"] for n in front]
        ax.plot(xs, [rows[n]["gain"] for n in front], "C1--", lw=1)
        ref = rows["reference"]["gain"]
        ax.axhline(ref, color="k", lw=0.5)
        ax.axhline(BUDGET_GAIN_FRACTION * ref, color="k", lw=0.5, ls=":")
        ax.set_xscale("log")
        ax.set_title(cell, fontsize=9)
        ax.set_xlabel("model steps per start state")
    for ax in axes[:, 0]:
        ax.set_ylabel(f"true {horizon}-step gain")
    fig.suptitle(
        "true gain vs model steps per start state (star: the frozen demorl planner; dotted: "
        "90 % of it; error bars: s.e. of the paired difference; dashed: Pareto front)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_budget(args) -> None:
    """``--budget``: the grid on every task x actor cell, the table, the figure, the choice.

    With ``--budget-online``: :data:`BUDGET_ONLINE_GRID` at H = 15, chosen by
    :data:`BUDGET_ONLINE_RULE`, and the online latency of every variant (no round timing).
    """
    online = getattr(args, "budget_online", False)
    out_dir = args.budget_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    if online:
        known, default, rule = BUDGET_ONLINE_GRID, BUDGET_ONLINE_GRID, BUDGET_ONLINE_RULE
        ineligible, marked = ("iter1",), {"iter1": "1 iteration: not eligible"}
        horizon = BUDGET_ONLINE_HORIZON
    else:
        known, default, rule = {**BUDGET_GRID, **BUDGET_POSTHOC}, BUDGET_GRID, BUDGET_RULE
        ineligible, marked = tuple(BUDGET_POSTHOC), {n: "post hoc" for n in BUDGET_POSTHOC}
        horizon = args.horizon
    unknown = sorted(set(args.budget_variants or ()) - set(known))
    if unknown:
        raise SystemExit(f"unknown --budget-variants {unknown}; allowed: {sorted(known)}")
    grid = {k: known[k] for k in (args.budget_variants or default)}
    if getattr(args, "budget_posthoc", False) and not online:
        grid.update(BUDGET_POSTHOC)
    if "reference" not in grid:
        grid = {"reference": {}, **grid}
    cells, envs = {}, {}
    for env_id in args.tasks:
        model_env, observations, replay, note = load_task(env_id, args, epochs=MODEL_EPOCHS)
        print(note, flush=True)
        envs[env_id] = (model_env, observations)
        for kind in args.policies:
            if kind == "trained" and not (POLICIES / f"{env_id}.pt").exists():
                print(f"# {env_id}: no trained policy, untrained only", flush=True)
                continue
            loss = make_loss(env_id, observations.shape[-1], model_env.action_spec, kind, args.seed)
            t1 = time.perf_counter()
            path = out_dir / "cells" / f"{env_id}_{kind}_states{args.states}_seed{args.seed}.json"
            rows = run_budget_cell(
                env_id,
                kind,
                model_env=model_env,
                loss=loss,
                observations=observations,
                replay=replay,
                grid=grid,
                horizon=horizon,
                seed=args.seed,
                path=path,
            )
            cells[f"{env_id} {kind}"] = compare_cell(rows)
            print(f"# {env_id} {kind}: {time.perf_counter() - t1:.1f} s", flush=True)
    chosen = choose_budget_variant(cells, ineligible=ineligible)
    ref_steps = max(cells[c]["reference"]["model_steps"] for c in cells)
    target = [
        n
        for n in next(iter(cells.values()))
        if n != "reference"
        and all(cells[c][n]["ratio"] >= 0.9 for c in cells)
        and max(cells[c][n]["model_steps"] for c in cells) <= 0.25 * ref_steps
        and n not in ineligible
    ]
    table = budget_table(cells, chosen, marked=marked)
    print(table, flush=True)
    print(f"# rule: {rule}\n# chosen: {chosen}; gain target met by: {target}", flush=True)
    (out_dir / "pareto.md").write_text(
        f"Rule (fixed before the sweep): {rule}.\n\nChosen by the rule: "
        f"{chosen or 'none'}. Issue target (>= 90 % of the gain at <= 25 % of the model "
        f"steps, every cell) met by: {', '.join(target) or 'none'}.\n\n{table}\n"
    )
    budget_figure(cells, chosen, out_dir / "gain_vs_model_steps.png", horizon=horizon)
    timing, latency = [], []
    base = preset_planner_settings("demorl")
    if args.budget_timing and args.tasks:
        env_id = args.tasks[0]
        model_env, observations = envs[env_id]
        loss = make_loss(
            env_id, observations.shape[-1], model_env.action_spec, "untrained", args.seed
        )
        if online:
            variants = {name: merged(base, delta) for name, delta in grid.items()}
            latency = online_latencies(
                model_env, loss, observations[0], variants, horizon=horizon, seed=args.seed
            )
        else:
            timed = {"reference": base}
            for name in [chosen, *(args.budget_time_variants or [])]:
                if name is not None:
                    timed[name] = merged(base, known[name])
            timing = budget_timing(
                model_env, loss, observations, timed, horizon=horizon, seed=args.seed
            )
    summary = {
        "benchmark": "planner_budget_online" if online else "planner_budget",
        "rule": rule,
        "chosen": chosen,
        "target_met_by": target,
        "states": args.states,
        "horizon": horizon,
        "transitions": args.transitions,
        "model_epochs": MODEL_EPOCHS,
        "grid": grid,
        "cells": {
            c: {n: {k: v for k, v in r.items() if k != "true_gain"} for n, r in rows.items()}
            for c, rows in cells.items()
        },
        "timing": timing,
        "online_latency": latency,
        "timing_task": args.tasks[0] if timing or latency else None,
        **provenance(),
    }
    _write_json(out_dir / "planner_budget.json", summary)
    print(json.dumps({k: summary[k] for k in ("chosen", "target_met_by", "commit")}))


def run_online_profile(args) -> list[dict]:
    """``--budget-online-profile``: where an online plan's time goes (issue 20 item 4).

    On the first of ``--tasks``, its fitted model and untrained actor, from the state the
    online latencies plan from (``--budget-online``), at H = 15: the reference planner and
    ``n25`` (or ``--budget-variants``) through :func:`planner_latency.online_profile`, one
    JSON line per variant, eager and with compiled layers.
    """
    names = args.budget_variants or ["reference", "n25"]
    unknown = sorted(set(names) - set(BUDGET_VARIANTS))
    if unknown:
        raise SystemExit(f"unknown --budget-variants {unknown}; allowed: {sorted(BUDGET_VARIANTS)}")
    env_id = args.tasks[0]
    model_env, observations, _, note = load_task(env_id, args, epochs=MODEL_EPOCHS)
    print(note, flush=True)
    loss = make_loss(env_id, observations.shape[-1], model_env.action_spec, "untrained", args.seed)
    base = preset_planner_settings("demorl")
    variants = {name: merged(base, BUDGET_VARIANTS[name]) for name in names}
    return online_profile(
        model_env,
        loss,
        observations[0],
        variants,
        horizon=BUDGET_ONLINE_HORIZON,
        seed=args.seed,
        repeats=args.profile_repeats,
    )
