"""Issue 32: the 2R leg's task design, its diagnostic and the presets' comparison.

    python benchmarks/leg2r.py pd                                  # the PD reference per rate
    python benchmarks/leg2r.py diagnose --root runs/leg2r_diag     # DIAGNOSTIC's runs
    python benchmarks/leg2r.py choose --root runs/leg2r_diag       # the design rule's choice
    python benchmarks/leg2r.py compare --root runs/leg2r           # COMPARISON's runs
    python benchmarks/leg2r.py report --root runs/leg2r --out benchmarks/results/leg2r_v1
    python benchmarks/leg2r.py repair --root runs/leg2r_repair     # REPAIR's demorl variants
    python benchmarks/leg2r.py repair --root runs/leg2r_repair --stage 2   # if none repairs
    python benchmarks/leg2r.py repair --root runs/leg2r_repair --stage 3   # stage 2's to 20k
    python benchmarks/leg2r.py repair-report --root runs/leg2r_repair --out benchmarks/results/leg2r_v1

Everything decided before the runs is in ``benchmarks/leg2r_design.py``. Runs go through
``recipes/demorl.py`` (Hydra multirun, joblib, two side by side, one thread each,
``resume=auto``). A run is scored by its final actor on fixed episodes (``evaluate``, cached
as ``<run_dir>/tracking.json``): the mean foot-position error in cm over every step, free of
the reward's units, and the return; the PD reference is scored on the same episodes.
Prints its figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import leg2r_design as design
import numpy as np
import torch
from experiment import env_overrides, recipe_sweep
from provenance import ROOT, provenance
from stats import paired_bootstrap

sys.path.insert(0, str(ROOT / "recipes"))


def pd_table(seconds: float = 10.0) -> list[dict]:
    """The joint PD reference's best mean foot error per policy rate (1 N·m range)."""
    from torchrl_demorl.robots.leg2r import Leg2REnv

    rows = []
    for substeps in (1, 2, 5, 10):
        best = None
        for kp in (2, 3, 5, 8, 12, 20, 40):
            for kd in (0.05, 0.1, 0.2, 0.3, 0.6):
                env = Leg2REnv(control_substeps=substeps, max_torque=1.0)
                obs, _ = env.reset(seed=0)
                steps = int(round(seconds * env.control_rate))
                errors, torques = [], []
                for _ in range(steps):
                    action = env.pd_action(obs, kp=kp, kd=kd)
                    obs, _, _, _, info = env.step(action)
                    errors.append(info["tracking_error"])
                    torques.append(np.abs(action) * env.max_torque)
                settle = int(round(0.4 * env.control_rate))
                error = 100 * float(np.mean(errors[settle:]))
                if best is None or error < best["foot_error_cm"]:
                    p95 = np.percentile(torques, 95, axis=0)
                    best = {
                        "rate_hz": env.control_rate,
                        "kp": kp,
                        "kd": kd,
                        "foot_error_cm": error,
                        "torque_p95": [round(float(t), 3) for t in p95],
                    }
        rows.append(best)
    return rows


STAGES = {1: design.env_kwargs, 2: design.stage2_env_kwargs}


def diagnose(args: argparse.Namespace) -> None:
    d = design.DIAGNOSTIC
    for unit in design.REWARD_UNITS_CM:
        overrides = [
            "task=leg2r",
            "task.env_id=torchrl_demorl/Leg2R-v0",
            *env_overrides(STAGES[args.stage](unit)),
            f"task.total_steps={d['total_steps']}",
            f"preset.utd_ratio={d['utd_ratio']}",
            f"task.eval_episodes={d['eval_episodes']}",
        ]
        sub = f"u{unit}" if args.stage == 1 else f"s{args.stage}-u{unit}"
        recipe_sweep(
            args.root, seeds=d["seeds"], overrides=[f"preset={d['preset']}", *overrides], sub=sub
        )


def _scripted(fn):
    """A numpy controller of observations as a TensorDictModule (for SeededEvaluator)."""
    from tensordict.nn import TensorDictModule

    def act(observation: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(fn(observation.cpu().numpy()), dtype=torch.float32)

    return TensorDictModule(act, in_keys=["observation"], out_keys=["action"])


def score(env_id: str, env_kwargs: dict, policy, *, max_steps: int) -> dict:
    """Mean foot error (cm) and return of ``policy`` on DIAGNOSTIC's fixed episodes: whole
    episodes from the path's start (``EVAL_ENV_KWARGS``), whatever the task's own rule."""
    from torchrl_demorl.evaluation import SeededEvaluator

    env_kwargs = {**env_kwargs, **design.EVAL_ENV_KWARGS}
    evaluator = SeededEvaluator(
        env_id,
        episodes=design.DIAGNOSTIC["eval_episodes"],
        max_steps=max_steps,
        seed=design.DIAGNOSTIC["eval_seed"],
        env_kwargs=env_kwargs,
        info_keys=["tracking_error"],
    )
    out = evaluator.rollout(policy)
    errors = [100 * e for e in out["tracking_error"]]
    return {
        "foot_error_cm": float(np.mean(errors)),
        "episode_errors_cm": errors,
        "return": float(np.mean(out["returns"])),
    }


def evaluate(run_dir: Path) -> dict:
    """The run's final actor scored by :func:`score` (cached in ``tracking.json``)."""
    cache = run_dir / "tracking.json"
    ckpt_path = run_dir / "checkpoint.pt"
    if cache.exists() and cache.stat().st_mtime >= ckpt_path.stat().st_mtime:
        return json.loads(cache.read_text())
    from run_files import load_trained_actor

    actor, cfg, ckpt = load_trained_actor(run_dir)
    kwargs = dict(cfg.task.get("env_kwargs") or {})
    result = score(cfg.task.env_id, kwargs, actor, max_steps=cfg.task.max_episode_steps)
    result["env_steps"] = int(ckpt["progress"]["env_steps"])
    cache.write_text(json.dumps(result))
    return result


def pd_reference(env_id: str, env_kwargs: dict, max_steps: int) -> dict:
    import gymnasium as gym

    import torchrl_demorl.robots  # noqa: F401  (registers the ids)

    env = gym.make(env_id, **env_kwargs).unwrapped
    return score(env_id, env_kwargs, _scripted(env.pd_action), max_steps=max_steps)


def choose(args: argparse.Namespace) -> None:
    """Stage 1's rule (``choose_unit``); with stage 2's runs present, ``choose_candidate``."""
    root = Path(args.root)
    errors, rows = {}, {}
    for stage in STAGES:
        for unit in design.REWARD_UNITS_CM:
            sub = f"u{unit}" if stage == 1 else f"s{stage}-u{unit}"
            dirs = [root / sub / f"seed{s}" for s in design.DIAGNOSTIC["seeds"]]
            if not all((d / "checkpoint.pt").exists() for d in dirs):
                continue
            runs = [evaluate(d) for d in dirs]
            errors[f"s{stage}-u{unit}"] = float(np.mean([r["foot_error_cm"] for r in runs]))
            rows[f"s{stage}-u{unit}"] = runs
    for name, runs in rows.items():
        per_seed = ", ".join(f"{r['foot_error_cm']:.2f} cm / {r['return']:.0f}" for r in runs)
        print(
            f"{name}: mean foot error {errors[name]:.2f} cm (per seed: error / return {per_seed})"
        )
    stage1 = {float(k.split("-u")[1]): e for k, e in errors.items() if k.startswith("s1")}
    unit1 = design.choose_unit(stage1)
    print(
        f"stage 1's choice: {unit1} cm ({stage1[unit1]:.2f} cm; stage 2 runs if > "
        f"{design.TARGET_CM} cm)"
    )
    chosen = design.choose_candidate(errors) if len(errors) > len(stage1) else f"s1-u{unit1}"
    stage, unit = int(chosen[1]), float(chosen.split("-u")[1])
    kwargs = STAGES[stage](unit)
    pd = pd_reference("torchrl_demorl/Leg2R-v0", kwargs, 1000)
    print(
        f"chosen: {chosen} {kwargs}; PD reference {pd['foot_error_cm']:.2f} cm / {pd['return']:.0f}"
    )
    print(
        json.dumps(
            {"errors_cm": errors, "chosen": chosen, "env_kwargs": kwargs, "pd": pd, **provenance()}
        )
    )


# --- the comparison -----------------------------------------------------------------------


def compare(args: argparse.Namespace) -> None:
    """Every preset x seed in one multirun (no core idles between presets), seeds slowest."""
    c = design.COMPARISON
    presets = ",".join(args.presets or c["presets"])
    overrides = [f"task={c['task']}", *c["overrides"]]
    recipe_sweep(
        args.root,
        seeds=c["seeds"],
        overrides=[f"preset={presets}", *overrides],
        sub="${preset.name}",
    )


def read_curve(run_dir: Path, name: str) -> list[tuple[int, float]]:
    """``logs/*/scalars/<name>.csv`` of a run as ``(env_steps, value)`` rows."""
    files = sorted(run_dir.glob(f"logs/*/scalars/{name}.csv"))
    if not files:
        return []
    with files[0].open() as f:
        return [(int(float(step)), float(value)) for step, value in csv.reader(f)]


def steps_to_target(curve: list[tuple[int, float]], target: float) -> int | None:
    return next((step for step, error in curve if 100 * error <= target), None)


def report(args: argparse.Namespace) -> None:
    c = design.COMPARISON
    root, out = Path(args.root), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, dict[int, dict]] = {}
    for preset in c["presets"]:
        for seed in c["seeds"]:
            run_dir = root / preset / f"seed{seed}"
            if not (run_dir / "checkpoint.pt").exists():
                continue
            result = evaluate(run_dir)
            if result["env_steps"] < c["total_steps"]:
                continue
            errors = read_curve(run_dir, "eval/tracking_error")
            result["steps_to_target"] = steps_to_target(errors, c["target_cm"])
            result["curve"] = read_curve(run_dir, "eval/return")
            result["error_curve"] = [(s, 100 * e) for s, e in errors]
            runs.setdefault(preset, {})[seed] = result
    kwargs = dict(design.frozen_env_kwargs())
    pd = pd_reference(c["env_id"], {}, c["max_episode_steps"])
    summary = {"pd_reference": pd, "presets": {}, "paired": {}, "env_kwargs": kwargs}
    lines = [
        f"| preset | seeds | foot error (cm) | tracking (<= {c['target_cm']} cm) | return | "
        "interactions to the target |",
        "|---|---|---|---|---|---|",
    ]
    for preset, by_seed in runs.items():
        errs = [r["foot_error_cm"] for r in by_seed.values()]
        rets = [r["return"] for r in by_seed.values()]
        tracking = sum(e <= c["target_cm"] for e in errs)
        reach = [r["steps_to_target"] for r in by_seed.values()]
        summary["presets"][preset] = {
            "seeds": sorted(by_seed),
            "foot_error_cm": errs,
            "return": rets,
            "tracking": tracking,
            "steps_to_target": reach,
        }
        lines.append(
            f"| `{preset}` | {len(errs)} | {np.mean(errs):.2f} ({', '.join(f'{e:.2f}' for e in errs)}) "
            f"| {tracking} of {len(errs)} | {np.mean(rets):.0f} | "
            f"{', '.join('never' if s is None else str(s) for s in reach)} |"
        )
    lines.append(f"| PD reference | - | {pd['foot_error_cm']:.2f} | - | {pd['return']:.0f} | - |")
    lines += ["", "Paired differences (bootstrap 95 % over seeds):", ""]
    for a, b in c["differences"]:
        if a not in runs or b not in runs:
            continue
        seeds = sorted(set(runs[a]) & set(runs[b]))
        never = c["total_steps"] + c["epoch_steps"]  # a seed that never reaches counts as this
        figures = {
            **{
                f"return_at_{budget}": [
                    dict(runs[a][s]["curve"])[budget] - dict(runs[b][s]["curve"])[budget]
                    for s in seeds
                ]
                for budget in c["budgets"][:-1]
            },
            "return": [runs[a][s]["return"] - runs[b][s]["return"] for s in seeds],
            "foot_error_cm": [
                runs[a][s]["foot_error_cm"] - runs[b][s]["foot_error_cm"] for s in seeds
            ],
            "steps_to_target": [
                (runs[a][s]["steps_to_target"] or never) - (runs[b][s]["steps_to_target"] or never)
                for s in seeds
            ],
        }
        stats = {name: paired_bootstrap(d) for name, d in figures.items()}
        summary["paired"][f"{a} - {b}"] = stats
        for name, st in stats.items():
            lines.append(
                f"- `{a} - {b}`, {name}: {st['mean']:+.2f} [{st['low']:+.2f}, {st['high']:+.2f}] "
                f"(n = {st['n']})"
            )
    (out / "table.md").write_text("\n".join(lines) + "\n")
    plot_curves(runs, out / "leg2r_v1.png", c)
    print("\n".join(lines))
    print(json.dumps({**summary, **provenance()}, default=str))


# --- demorl's repair on the leg --------------------------------------------------------------


def repair_variants(root: Path, stage: int, choice: str | None = None) -> dict[str, list[str]]:
    """The repair's variants of ``stage``: stage 1's ``REPAIR["variants"]``; stage 2's
    ``REPAIR_STAGE2`` each on top of stage 1's rule ``choice`` (read from its runs if not
    given), named ``<choice>+<variant>``."""
    if stage == 1:
        return design.REPAIR["variants"]
    choice = choice or repair_rule(root, design.REPAIR["variants"])["best"]
    base = design.REPAIR["variants"][choice]
    return {f"{choice}+{name}": [*base, *extra] for name, extra in design.REPAIR_STAGE2.items()}


def repair(args: argparse.Namespace) -> None:
    """The stage's variants, one multirun each over REPAIR's seeds, into
    ``<root>/<variant>/seed<s>``; stage 3 copies stage 2's choice to ``<root>/stage3`` and
    resumes it to ``REPAIR_STAGE3["total_steps"]``."""
    root, r = Path(args.root), design.REPAIR
    if args.stage == 3:
        repair_stage3(root)
        return
    for name, overrides in repair_variants(root, args.stage).items():
        sweep_variant(root, name, r["total_steps"], overrides)


def sweep_variant(root: Path, sub: str, total_steps: int, overrides: list[str]) -> None:
    """One ``demorl`` multirun over REPAIR's seeds on the leg, into ``<root>/<sub>/seed<s>``."""
    r = design.REPAIR
    recipe_sweep(
        str(root),
        seeds=r["seeds"],
        overrides=[f"preset={r['preset']}", "task=leg2r", f"task.total_steps={total_steps}",
                   *overrides],
        sub=sub,
    )  # fmt: skip


def repair_stage3(root: Path) -> None:
    """Stage 2's choice, copied from its finished runs and resumed to the stage's budget."""
    import shutil

    s3 = design.REPAIR_STAGE3
    first = s3["variant"].partition("+")[0]  # stage 1's choice, under stage 2's
    for seed in design.REPAIR["seeds"]:
        source, target = root / s3["variant"] / f"seed{seed}", root / "stage3" / f"seed{seed}"
        if not target.exists():
            shutil.copytree(source, target, ignore=shutil.ignore_patterns("tracking.json"))
    sweep_variant(root, "stage3", s3["total_steps"], repair_variants(root, 2, first)[s3["variant"]])


def last_logged(run_dir: Path, name: str, at: int | None = None) -> float | None:
    """The value of the scalar ``name`` logged last (at or before ``at`` interactions)."""
    rows = [(s, v) for s, v in read_curve(run_dir, name) if at is None or s <= at]
    return rows[-1][1] if rows else None


def _env_steps(run_dir: Path) -> int:
    """Interactions in the run's checkpoint (0 without one)."""
    path = run_dir / "checkpoint.pt"
    if not path.exists():
        return 0
    return int(torch.load(path, weights_only=False, map_location="cpu")["progress"]["env_steps"])


def repair_rule(root: Path, variants, *, total_steps: int | None = None) -> dict:
    """REPAIR's rule on the runs of ``variants`` finished at ``total_steps`` (REPAIR's by
    default): per variant and seed the final foot error, the return and the TD loss at 5,000
    and at the end; the best variant and whether it repairs demorl (tracks on every seed)."""
    r = design.REPAIR
    total_steps = total_steps or r["total_steps"]
    errors, rows = {}, {}
    for name in variants:
        dirs = [root / name / f"seed{s}" for s in r["seeds"]]
        progress = [_env_steps(d) for d in dirs]
        if min(progress) < total_steps:  # a checkpoint mid-run is not the final actor
            print(f"{name}: not finished ({progress} of {total_steps} interactions)")
            continue
        runs = []
        for d in dirs:
            result = evaluate(d)
            result["td_loss_at_5000"] = last_logged(d, "train/loss_qvalue", 5000)
            result["td_loss_last"] = last_logged(d, "train/loss_qvalue")
            runs.append(result)
        errors[name] = float(np.mean([x["foot_error_cm"] for x in runs]))
        rows[name] = runs
        for seed, x in zip(r["seeds"], runs, strict=True):
            print(
                f"{name} seed {seed}: foot error {x['foot_error_cm']:.2f} cm, return "
                f"{x['return']:.0f}, TD loss {x['td_loss_at_5000']:.3g} at 5,000 / "
                f"{x['td_loss_last']:.3g} at {x['env_steps']}"
            )
    best = min(errors, key=errors.get) if errors else None
    repaired = best is not None and all(x["foot_error_cm"] <= design.TARGET_CM for x in rows[best])
    if best is not None:
        print(f"rule: {best} ({errors[best]:.2f} cm mean); repairs demorl: {repaired}")
    return {"runs": rows, "best": best, "repaired": repaired}


def repair_report(args: argparse.Namespace) -> None:
    """The rule's reading of stage 1, and of stage 2 where its runs exist; with ``--out``, the
    curves of every finished variant (``repair.png``) and the figures (``repair.json``); one
    JSON line."""
    root = Path(args.root)
    result = {"stage1": repair_rule(root, design.REPAIR["variants"])}
    variants = list(design.REPAIR["variants"])
    if result["stage1"]["best"] is not None and not result["stage1"]["repaired"]:
        stage2 = repair_variants(root, 2, result["stage1"]["best"])
        result["stage2"] = repair_rule(root, stage2)
        variants += list(stage2)
    if (root / "stage3").exists():
        result["stage3"] = repair_rule(
            root, ["stage3"], total_steps=design.REPAIR_STAGE3["total_steps"]
        )
        variants.append("stage3")
    line = json.dumps({**result, **provenance()})
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        plot_repair(root, variants, out / "repair.png")
        (out / "repair.json").write_text(line + "\n")
    print(line)


def plot_repair(root: Path, variants: list[str], path: Path) -> None:
    """Eval return, foot error and TD loss against interactions: one colour per variant, one
    line per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for k, name in enumerate(variants):
        for seed in design.REPAIR["seeds"]:
            run_dir = root / name / f"seed{seed}"
            shown = name
            if name == "stage3":
                s3 = design.REPAIR_STAGE3
                shown = f"{s3['variant']} to {s3['total_steps']:,}"
            label = shown if seed == design.REPAIR["seeds"][0] else None
            style = {"color": f"C{k}", "alpha": 0.8, "label": label}
            for ax, scalar, scale in (
                (axes[0], "eval/return", 1.0),
                (axes[1], "eval/tracking_error", 100.0),
                (axes[2], "train/loss_qvalue", 1.0),
            ):
                curve = read_curve(run_dir, scalar)
                if curve:
                    steps, values = zip(*curve)
                    ax.plot(steps, np.asarray(values) * scale, **style)
    axes[1].axhline(design.TARGET_CM, color="k", ls=":", lw=0.8, label="target")
    axes[0].set(xlabel="interactions", ylabel="eval return (of ~1,000)")
    axes[1].set(xlabel="interactions", ylabel="foot error (cm)", yscale="log")
    axes[2].set(xlabel="interactions", ylabel="SAC TD loss", yscale="log")
    for ax in axes:
        ax.xaxis.set_major_locator(plt.MaxNLocator(5))
    axes[0].legend(fontsize=7)
    fig.suptitle(f"demorl's repair on Leg2R-v1 (seeds {design.REPAIR['seeds']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_curves(runs: dict, path: Path, c: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    colours = {
        "demorl": "tab:red",
        "mbpo": "tab:blue",
        "sac": "tab:green",
        "demorl_act": "tab:purple",
    }
    for preset, by_seed in runs.items():
        for i, r in enumerate(by_seed.values()):
            label = preset if i == 0 else None
            colour = colours.get(preset)
            if r["curve"]:
                axes[0].plot(*zip(*r["curve"]), color=colour, alpha=0.7, label=label)
            if r["error_curve"]:
                axes[1].plot(*zip(*r["error_curve"]), color=colour, alpha=0.7, label=label)
    axes[0].set(xlabel="interactions", ylabel="eval return (10 episodes)", title="Leg2R-v1")
    axes[1].axhline(c["target_cm"], color="k", ls="--", lw=0.8)
    axes[1].set(xlabel="interactions", ylabel="mean foot error (cm)", yscale="log")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("pd")
    for name in ("diagnose", "choose"):
        sub.add_parser(name).add_argument("--root", default="runs/leg2r_diag")
    sub.choices["diagnose"].add_argument("--stage", type=int, choices=sorted(STAGES), default=1)
    p_cmp = sub.add_parser("compare")
    p_cmp.add_argument("--root", default="runs/leg2r")
    p_cmp.add_argument("--presets", nargs="*", help="default: COMPARISON's")
    p_rep = sub.add_parser("report")
    p_rep.add_argument("--root", default="runs/leg2r")
    p_rep.add_argument("--out", default="benchmarks/results/leg2r_v1")
    for name in ("repair", "repair-report"):
        sub.add_parser(name).add_argument("--root", default="runs/leg2r_repair")
    sub.choices["repair"].add_argument("--stage", type=int, choices=(1, 2, 3), default=1)
    sub.choices["repair-report"].add_argument("--out", default=None, help="figures' folder")
    args = parser.parse_args()
    if args.command == "pd":
        rows = pd_table()
        for r in rows:
            print(r)
        print(json.dumps({"pd": rows, **provenance()}))
    else:
        commands = {"diagnose": diagnose, "choose": choose, "compare": compare, "report": report}
        commands |= {"repair": repair, "repair-report": repair_report}
        commands[args.command](args)


if __name__ == "__main__":
    main()
