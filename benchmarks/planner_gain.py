"""True planner gain: the planner's sequences vs the policy's own, replayed in the real simulator.

    python benchmarks/planner_gain.py                                  # presets, both tasks, both policies
    python benchmarks/planner_gain.py --variants diagnostic --policies untrained
    python benchmarks/planner_gain.py --tasks Hopper-v5 --horizon 10 --variants demorl feedback

For each task: an ensemble fitted on 5,000 random transitions (a fixed number
of epochs, so that the figures repeat), ``--states`` start states from those
transitions, and two policies: an untrained SAC actor (seeded) and one
trained by a short recipe run (its SAC loss saved under
``benchmarks/results/planner_gain/policies/``; ``--train-policies`` makes
them, the command is in that folder's README). Each variant is a set of
planner settings; the presets' settings are read from the recipe's preset
files, so the figures follow the presets. For every (task, policy, variant):
the mean true ``H``-step gain of the plans over the policy's own closed-loop
sequence (:func:`torchrl_demorl.evaluation.measure_planner_gain`), its
standard error, the fraction of start states improved, the gain of what goes
into ``D_MPC`` (plans kept only where they beat the policy on the model), the
model's predicted gain and the sign agreement of the two.

Prints one JSON line per result, then all of them as one JSON line last.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import torch
import yaml
from omegaconf import OmegaConf
from provenance import ROOT, provenance
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_demorl.data import random_transitions
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import SimulatorReplay, measure_planner_gain
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import DMDMPCPlanner, DMDMPCPlannerConfig

RESULTS = ROOT / "benchmarks" / "results" / "planner_gain"
POLICIES = RESULTS / "policies"
TASK_OF_ENV = {  # recipe task names, for --train-policies
    "HalfCheetah-v5": "halfcheetah",
    "InvertedPendulum-v5": "inverted_pendulum",
    "Hopper-v5": "hopper",
    "Walker2d-v5": "walker2d",
    "Ant-v5": "ant",
}
MODEL_EPOCHS = 40  # fixed: the fit is the same on every run

# Settings compared by the diagnostic (each on top of the `demorl` preset's).
DIAGNOSTIC = {
    "sampled_scores": dict(scoring="sample"),
    "shared_elite": dict(scoring="mean"),
    "elite_mean": dict(scoring="elite_mean"),
    "alpha1": dict(alpha=1.0),
    "alpha1_iter3": dict(alpha=1.0, optim_steps=3),
    "alpha1_iter5": dict(alpha=1.0, optim_steps=5),
    "std0.15": dict(action_std=0.15),
    "std0.5": dict(action_std=0.5),
    "mean_shift": dict(sample_shift=False),
    "feedback": dict(execution="feedback", sample_shift=False),
    "feedback_alpha1_iter3": dict(
        execution="feedback", sample_shift=False, alpha=1.0, optim_steps=3
    ),
    "no_value": dict(terminal_value=False),
}


def preset_planner_settings(name: str) -> dict:
    """The planner block of ``recipes/config/preset/<name>.yaml`` (:class:`DMDMPCPlannerConfig` keys)."""
    path = ROOT / "recipes" / "config" / "preset" / f"{name}.yaml"
    cfg = OmegaConf.load(path)
    for parent in [d for d in cfg.get("defaults", []) if d != "_self_"]:
        cfg = OmegaConf.merge(OmegaConf.load(path.parent / f"{parent}.yaml"), cfg)
    planner = cfg.get("planner", cfg)
    keys = (
        "utility",
        "elite_fraction",
        "weighting",
        "temperature",
        "alpha",
        "num_candidates",
        "action_std",
        "std_source",
        "optim_steps",
        "sample_shift",
        "terminal_value",
        "scoring",
        "execution",
        "never_worse",
    )
    return {k: planner[k] for k in keys if k in planner}


def make_planner(model_env, loss, settings: dict, *, horizon: int, seed: int) -> DMDMPCPlanner:
    return DMDMPCPlannerConfig.from_config(settings).make(
        model_env,
        loss.actor_network,
        SoftStateValue.from_sac_loss(loss),  # used with terminal_value
        horizon=horizon,
        generator=torch.Generator().manual_seed(seed),
    )


def fit_world_model(env_id: str, *, transitions: int, seed: int, cache: Path):
    """Ensemble fitted on random transitions (cached by id, size and seed)."""
    data = random_transitions(env_id, transitions, seed=seed)
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    torch.manual_seed(seed)
    ensemble = ProbabilisticEnsemble(obs_dim + act_dim, obs_dim + 1)
    world_model = WorldModel(
        ensemble,
        observation_dim=obs_dim,
        action_dim=act_dim,
        termination_fn=env_id,
        generator=torch.Generator().manual_seed(seed),
    )
    path = cache / f"{env_id}_{transitions}_{seed}.pt"
    if path.exists():
        world_model.load_state_dict(torch.load(path))
        metrics = {"cached": True}
    else:
        trainer = WorldModelTrainer(
            world_model, lr=3e-3, max_epochs=MODEL_EPOCHS, patience=MODEL_EPOCHS
        )
        metrics = trainer.fit(data)
        cache.mkdir(parents=True, exist_ok=True)
        torch.save(world_model.state_dict(), path)
    return world_model, data, metrics


def make_loss(env_id: str, obs_dim: int, action_spec, kind: str, seed: int):
    torch.manual_seed(seed)
    actor, qvalue = make_sac_modules(obs_dim, action_spec)
    loss, _ = make_sac_loss(actor, qvalue)
    if kind == "trained":
        path = POLICIES / f"{env_id}.pt"
        if not path.exists():
            raise FileNotFoundError(
                f"{path} is missing: make it with python benchmarks/planner_gain.py "
                "--train-policies"
            )
        loss.load_state_dict(torch.load(path))
    return loss


def train_policies(env_ids: list[str]) -> None:
    """Short recipe runs (SAC alone) whose losses become the 'trained' policies."""
    import subprocess

    budgets = {"InvertedPendulum-v5": ["task.total_steps=2000"]}
    POLICIES.mkdir(parents=True, exist_ok=True)
    for env_id in env_ids:
        run_dir = Path("/tmp") / "planner_gain_policies" / env_id
        overrides = budgets.get(env_id, ["scale=cpu", "task.total_steps=5000"])
        cmd = [
            "python",
            str(ROOT / "recipes" / "demorl.py"),
            f"task={TASK_OF_ENV[env_id]}",
            "preset=sac",
            *overrides,
            "threads=1",
            "logger.backend=none",
            f"run_dir={run_dir}",
            "overwrite=true",
        ]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)
        ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
        torch.save(ckpt["sac"], POLICIES / f"{env_id}.pt")
        (POLICIES / f"{env_id}.txt").write_text(
            " ".join(cmd) + f"\nfinal eval returns: {ckpt['progress']['eval_returns']}\n"
        )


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


def main() -> None:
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
        help="product of planner settings on top of the demorl preset's, e.g. "
        "alpha=0.5,1.0 optim_steps=1,5 (replaces --variants)",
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
    args = parser.parse_args()
    if args.train_policies:
        train_policies(args.tasks)
        return

    variants: dict[str, dict] = {}
    if args.grid:
        keys, values = [], []
        for item in args.grid:
            key, _, vals = item.partition("=")
            keys.append(key)
            values.append([yaml.safe_load(v) for v in vals.split(",")])
        base = preset_planner_settings("demorl")
        for combo in itertools.product(*values):
            delta = dict(zip(keys, combo))
            variants[" ".join(f"{k}={v}" for k, v in delta.items())] = {**base, **delta}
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
                {**base, **DIAGNOSTIC[n]} if n in DIAGNOSTIC else (preset_planner_settings(n))
            )
        variants.setdefault("policy (alpha=0)", {**preset_planner_settings("demorl"), "alpha": 0.0})

    results = []
    for env_id in args.tasks:
        t0 = time.perf_counter()
        world_model, data, fit = fit_world_model(
            env_id, transitions=args.transitions, seed=args.seed, cache=args.cache
        )
        fit_s = time.perf_counter() - t0
        real = TransformedEnv(GymEnv(env_id), DoubleToFloat())
        model_env = EnsembleModelEnv.from_env(real, world_model)
        g = torch.Generator().manual_seed(args.seed + 1)
        idx = torch.randperm(len(data), generator=g)[: args.states]
        observations = data["observation"][idx].float()
        replay = SimulatorReplay(env_id, gamma=0.99, seed=args.seed)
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
        print(f"# {env_id}: model fit {fit_s:.1f} s {fit}", flush=True)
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
