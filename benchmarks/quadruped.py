"""Issue 32: the quadruped walks. The training terrain's diagnostic, the comparison, the report.

    python benchmarks/quadruped.py diagnose --root runs/quad_diag   # DIAGNOSTIC's runs
    python benchmarks/quadruped.py choose --root runs/quad_diag     # the design rule's choice
    python benchmarks/quadruped.py compare --root runs/quad --candidate <chosen>
    python benchmarks/quadruped.py report --root runs/quad --out benchmarks/results/quadruped

Everything decided before the runs is in ``benchmarks/quadruped_design.py``. Runs go through
``recipes/demorl.py`` (a Hydra multirun, two side by side, one thread each, ``resume=auto``).
A run is scored by its final actor (deterministic) on the design's fixed evaluation sets, and
so is the trajectory generator alone (zero modulation): return, falls, forward distance and
lateral drift per episode (:func:`score`, cached as ``<run_dir>/walking.json``). Prints its
figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import quadruped_design as design
import torch
from experiment import env_overrides, recipe_sweep
from provenance import ROOT, provenance
from stats import paired_bootstrap

sys.path.insert(0, str(ROOT / "recipes"))

from torchrl_demorl.robots.quadruped import QUADRUPED_ACTION_LAYOUT, QuadrupedTGEnv  # noqa: E402

MAX_STEPS = 1000


def episodes(act, eval_set: str, *, action_kwargs: dict, record: bool = False) -> dict:
    """``act(observation) -> action`` on the set's fixed episodes (``design.EVAL_SETS``), with
    the policy's action scale (``action_kwargs``, ``design.ACTION_KEYS``) and the nominal reward."""
    kwargs, seed0 = design.EVAL_SETS[eval_set]
    env = QuadrupedTGEnv(**kwargs, **action_kwargs)
    rows = {"return": [], "steps": [], "fell": [], "forward_m": [], "drift_m": []}
    trace = {"observation": [], "action": []}
    for i in range(design.EVAL_EPISODES):
        obs, info = env.reset(seed=seed0 + i)
        start = np.array([info["x"], info["y"]])
        total, steps, terminated = 0.0, 0, False
        for steps in range(1, MAX_STEPS + 1):  # noqa: B007  (read after the loop)
            action = act(obs)
            if record:
                trace["observation"].append(obs)
                trace["action"].append(action)
            obs, reward, terminated, _, info = env.step(action)
            total += reward
            if terminated:
                break
        # along the ground plane's axes (the reward's)
        frame = env._slope_frame()
        moved = np.array([info["x"], info["y"], 0.0])
        moved[:2] -= start
        rows["return"].append(total)
        rows["steps"].append(steps)
        rows["fell"].append(bool(terminated))
        rows["forward_m"].append(float(moved @ frame[:, 0]))
        rows["drift_m"].append(float(abs(moved @ frame[:, 1])))
    env.close()
    if record:
        rows["trace"] = {k: np.asarray(v).tolist() for k, v in trace.items()}
    return rows


def generator_alone(obs: np.ndarray) -> np.ndarray:
    return np.zeros(len(QUADRUPED_ACTION_LAYOUT), dtype=np.float32)


def actor_policy(actor):
    """A run's actor as ``act(observation) -> action`` (its mean action)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    def act(obs: np.ndarray) -> np.ndarray:
        td = TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)[None]}, [1])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return actor(td)["action"][0].numpy()

    return act


def score(run_dir: Path | None, *, sets=tuple(design.EVAL_SETS), record: str | None = None) -> dict:
    """Evaluation ``sets`` for a run's final actor (``run_dir``) or the generator alone
    (``None``); cached per set as ``walking.json`` beside the checkpoint (or in ``runs/``)."""
    if run_dir is None:
        cache, stamp = ROOT / "runs" / "quadruped_generator.json", 0.0
    else:
        cache, stamp = run_dir / "walking.json", (run_dir / "checkpoint.pt").stat().st_mtime
    result = {}
    if cache.exists() and cache.stat().st_mtime >= stamp:
        result = json.loads(cache.read_text())
    missing = [n for n in sets if n not in result or (n == record and "trace" not in result[n])]
    if not missing:
        return result
    action_kwargs, act = {}, generator_alone
    if run_dir is not None:
        from run_files import load_trained_actor

        actor, cfg, ckpt = load_trained_actor(run_dir)
        act = actor_policy(actor)
        env_kwargs = dict(cfg.task.get("env_kwargs") or {})
        action_kwargs = {k: env_kwargs[k] for k in design.ACTION_KEYS if k in env_kwargs}
        result["env_steps"] = int(ckpt["progress"]["env_steps"])
    for name in missing:
        result[name] = episodes(act, name, action_kwargs=action_kwargs, record=name == record)
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(result))
    return result


def candidate_kwargs(candidate: str) -> dict:
    """Env keyword arguments of a stage 1 candidate (``flat``) or stage 2's
    (``<variant>-<terrain>``, e.g. ``half-flat``)."""
    if candidate in design.CANDIDATES:
        return design.CANDIDATES[candidate]
    variant, _, terrain = candidate.rpartition("-")
    return design.stage2_candidate(terrain, variant)


def stage2_names(chosen: str) -> list[str]:
    return [f"{variant}-{chosen}" for variant in design.STAGE2]


def sweep(root: str, candidate: str, seeds: list[int], total_steps: int) -> None:
    overrides = [
        *design.RUN_OVERRIDES,
        f"task.total_steps={total_steps}",
        *env_overrides(candidate_kwargs(candidate)),
    ]
    recipe_sweep(root, seeds=seeds, overrides=overrides, sub=candidate)


def diagnose(args: argparse.Namespace) -> None:
    d = design.DIAGNOSTIC
    if args.stage == 1:
        for candidate in design.CANDIDATES:
            sweep(args.root, candidate, d["seeds"], d["total_steps"])
    else:
        chosen = stage1(Path(args.root))["chosen"]
        for candidate in stage2_names(chosen):
            sweep(args.root, candidate, d["seeds"], design.STAGE2_STEPS)


def summary(result: dict, generator: dict) -> dict:
    """Per set: mean return, its gain over the generator and their ratio, falls, distances."""
    out = {}
    for name in [n for n in design.EVAL_SETS if n in result]:
        r, g = result[name], generator[name]
        out[name] = {
            "return": float(np.mean(r["return"])),
            "gain": float(np.mean(r["return"]) - np.mean(g["return"])),
            "ratio": float(np.mean(r["return"]) / np.mean(g["return"])),
            "falls": int(sum(r["fell"])),
            "forward_m": float(np.mean(r["forward_m"])),
            "drift_m": float(np.mean(r["drift_m"])),
        }
    return out


def diagnostic_figures(root: Path, candidate: str, generator: dict) -> dict:
    """A candidate's diagnostic seeds: per-seed summaries, the rule's gain, falls on flat."""
    seeds = design.DIAGNOSTIC["seeds"]
    rule_sets = ("flat", "slopes")
    runs = [summary(score(root / candidate / f"seed{s}", sets=rule_sets), generator) for s in seeds]
    for seed, r in zip(seeds, runs):
        print(candidate, seed, json.dumps(r))
    return {
        "runs": runs,
        "gain": float(np.mean([(r["flat"]["gain"] + r["slopes"]["gain"]) / 2 for r in runs])),
        "flat_falls": int(sum(r["flat"]["falls"] for r in runs)),
        "flat_ratio": float(np.mean([r["flat"]["ratio"] for r in runs])),
    }


def stage1(root: Path) -> dict:
    generator = score(None)
    figures = {c: diagnostic_figures(root, c, generator) for c in design.CANDIDATES}
    gains = {c: f["gain"] for c, f in figures.items()}
    falls = {c: f["flat_falls"] for c, f in figures.items()}
    chosen = design.choose(gains, falls)
    print(
        f"stage 1: gains over the generator {gains}, falls on flat {falls}: chosen {chosen!r} "
        f"(flat ratio {figures[chosen]['flat_ratio']:.2f}; stage 2 runs below "
        f"{design.TARGET_RATIO})"
    )
    return {"figures": figures, "chosen": chosen, "generator": summary(generator, generator)}


def choose(args: argparse.Namespace) -> None:
    root = Path(args.root)
    result = stage1(root)
    chosen = stage1_choice = result["chosen"]
    seeds, generator = design.DIAGNOSTIC["seeds"], score(None)
    for s2 in stage2_names(stage1_choice):
        if not all((root / s2 / f"seed{s}" / "checkpoint.pt").exists() for s in seeds):
            continue
        best, f2 = result["figures"][chosen], diagnostic_figures(root, s2, generator)
        result["figures"][s2] = f2
        if f2["flat_falls"] == 0 and f2["gain"] > best["gain"]:
            chosen = s2
        print(
            f"stage 2: {s2} gain {f2['gain']:.1f} (best so far {chosen!r}), falls on flat "
            f"{f2['flat_falls']}, flat ratio {f2['flat_ratio']:.2f}"
        )
    result["chosen"] = chosen
    print(f"chosen: {chosen!r} {candidate_kwargs(chosen)}")
    print(json.dumps({**result, **provenance()}))


def compare(args: argparse.Namespace) -> None:
    c = design.COMPARISON
    sweep(args.root, args.candidate, c["seeds"], c["total_steps"])


def report(args: argparse.Namespace) -> None:
    c = design.COMPARISON
    root, out = Path(args.root) / args.candidate, Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    generator = score(None, record="slopes")
    runs = {}
    for seed in c["seeds"]:
        run_dir = root / f"seed{seed}"
        if (run_dir / "checkpoint.pt").exists():
            result = score(run_dir, record="slopes")
            if result["env_steps"] >= c["total_steps"]:
                runs[seed] = result
    per_seed = {s: summary(r, generator) for s, r in runs.items()}
    gen = summary(generator, generator)
    lines = [
        f"Candidate `{args.candidate}`, {len(runs)} seeds at {c['total_steps']} interactions; "
        "10 fixed episodes per set.",
        "",
        "| set | policy | return | x generator | falls (of 10 per seed) | forward (m) | drift (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in design.EVAL_SETS:
        g = gen[name]
        lines.append(
            f"| {name} | generator alone | {g['return']:.0f} | 1.00 | {g['falls']} | "
            f"{g['forward_m']:.2f} | {g['drift_m']:.2f} |"
        )
        for s, r in per_seed.items():
            x = r[name]
            lines.append(
                f"| {name} | seed {s} | {x['return']:.0f} | {x['ratio']:.2f} | {x['falls']} | "
                f"{x['forward_m']:.2f} | {x['drift_m']:.2f} |"
            )
    met = [
        s
        for s, r in per_seed.items()
        if r["flat"]["ratio"] >= design.TARGET_RATIO and r["flat"]["falls"] == 0
    ]
    lines += [
        "",
        f"Target (flat: >= {design.TARGET_RATIO}x the generator, 0 falls): met on "
        f"{len(met)} of {len(per_seed)} seeds {sorted(met)}.",
        "",
        "Actor - generator, paired over the 10 episodes of each set and pooled over seeds "
        "(bootstrap 95 %):",
        "",
    ]
    paired = {}
    for name in design.EVAL_SETS:
        for what in ("return", "forward_m", "drift_m"):
            diffs = [
                a - b for r in runs.values() for a, b in zip(r[name][what], generator[name][what])
            ]
            st = paired_bootstrap(diffs)
            paired[f"{name}/{what}"] = st
            lines.append(
                f"- {name}, {what}: {st['mean']:+.2f} [{st['low']:+.2f}, {st['high']:+.2f}] "
                f"(n = {st['n']})"
            )
    correlations = shift_tilt_correlations(runs)
    lines += [
        "",
        "The policy's shifts against the torso's tilt (slopes set, every step, Pearson r):",
        "",
    ]
    lines += [f"- seed {s}: X shift ~ pitch {c['x_pitch']:+.2f}, Y shift ~ roll {c['y_roll']:+.2f}"
              for s, c in correlations.items()]  # fmt: skip
    (out / "table.md").write_text("\n".join(lines) + "\n")
    plot_curves(root, runs, out / "learning_curves.png")
    plot_shifts(runs, out / "shifts_vs_tilt.png")
    print("\n".join(lines))
    print(json.dumps({"per_seed": per_seed, "generator": gen, "paired": paired,
                      "target_met_seeds": met, "shift_tilt_r": correlations,
                      **provenance()}))  # fmt: skip


def plot_curves(root: Path, runs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from leg2r import read_curve

    generator = score(None)["flat"]["return"]
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for seed in runs:
        curve = read_curve(root / f"seed{seed}", "eval/return")
        ax.plot(*zip(*curve), marker="o", alpha=0.8, label=f"seed {seed}")
    ax.axhline(np.mean(generator), color="k", ls="--", lw=0.8, label="generator alone (flat)")
    ax.axhline(design.TARGET_RATIO * np.mean(generator), color="k", ls=":", lw=0.8, label="1.3x")
    ax.set(
        xlabel="interactions",
        ylabel="eval return (3 episodes, training terrain)",
        title="QuadrupedTG, sac",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def leg_shifts(result: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A scored run's ``slopes`` trace: torso pitch, roll, and the X and Y shift actions
    (mean over the four legs), one entry per step."""
    from torchrl_demorl.robots.quadruped import QUADRUPED_OBS_LAYOUT

    roll, pitch = QUADRUPED_OBS_LAYOUT.index("roll"), QUADRUPED_OBS_LAYOUT.index("pitch")
    obs = np.asarray(result["slopes"]["trace"]["observation"])
    act = np.asarray(result["slopes"]["trace"]["action"])
    return obs[:, pitch], obs[:, roll], act[:, 0::4].mean(1), act[:, 1::4].mean(1)


def shift_tilt_correlations(runs: dict) -> dict:
    """Per seed, Pearson's r of the X shift with pitch and of the Y shift with roll."""
    out = {}
    for seed, result in runs.items():
        pitch, roll, x_shift, y_shift = leg_shifts(result)
        out[seed] = {
            "x_pitch": float(np.corrcoef(pitch, x_shift)[0, 1]),
            "y_roll": float(np.corrcoef(roll, y_shift)[0, 1]),
        }
    return out


def plot_shifts(runs: dict, path: Path) -> None:
    """The policy's X shift against pitch and Y shift against roll (the paper's figure), every
    step of the ``slopes`` set, mean over the four legs, one colour per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for seed, r in runs.items():
        pitch, roll, x_shift, y_shift = leg_shifts(r)
        axes[0].scatter(pitch, x_shift, s=1, alpha=0.3, label=f"seed {seed}")
        axes[1].scatter(roll, y_shift, s=1, alpha=0.3, label=f"seed {seed}")
    axes[0].set(xlabel="torso pitch (rad)", ylabel="X shift (action, mean over legs)")
    axes[1].set(xlabel="torso roll (rad)", ylabel="Y shift (action, mean over legs)")
    axes[0].legend(markerscale=8, fontsize=7)
    fig.suptitle("slopes set: the policy's shifts against the torso's tilt")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("diagnose", "choose"):
        sub.add_parser(name).add_argument("--root", default="runs/quad_diag")
    sub.choices["diagnose"].add_argument("--stage", type=int, choices=(1, 2), default=1)
    for name in ("compare", "report"):
        p_cmd = sub.add_parser(name)
        p_cmd.add_argument("--root", default="runs/quad")
        p_cmd.add_argument(
            "--candidate",
            choices=sorted(
                [*design.CANDIDATES, *(n for c in design.CANDIDATES for n in stage2_names(c))]
            ),
            required=True,
        )
    sub.choices["report"].add_argument("--out", default="benchmarks/results/quadruped")
    args = parser.parse_args()
    {"diagnose": diagnose, "choose": choose, "compare": compare, "report": report}[args.command](
        args
    )


if __name__ == "__main__":
    main()
