"""The setup the planner-gain benchmarks share (``planner_gain.py``, ``planner_budget.py``).

Per task an ensemble fitted on random transitions for a fixed number of epochs (cached),
start states drawn from them and the simulator that replays plans from them
(:func:`load_task`); an untrained (seeded) or trained SAC actor (:func:`make_loss`, the
trained ones made by :func:`train_policies`); and a planner made from a preset's planner
block as the recipe composes it (:func:`preset_planner_settings`, :func:`make_planner`).
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from provenance import ROOT
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_demorl.data import random_transitions
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import SimulatorReplay
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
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


def compose_recipe_config(overrides: list[str]):
    """The recipe's config as Hydra composes it (``recipes/config``, ``overrides``)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        return compose("config", overrides=list(overrides))


def preset_planner_settings(name: str, *overrides: str) -> dict:
    """The whole planner block of preset ``name`` as the recipe composes it (a
    :class:`DMDMPCPlannerConfig`'s sections, every setting the recipe's planner reads).

    ``overrides`` are further Hydra overrides, e.g. ``"preset.planner.num_candidates=50"``.
    """
    cfg = compose_recipe_config([f"preset={name}", *overrides])
    return OmegaConf.to_container(cfg.preset.planner, resolve=True)


def merged(base: dict, delta: dict) -> dict:
    """``base`` planner settings with ``delta`` on top, section by section: a section of
    ``delta`` updates the base's keys, or replaces the section where it names another class
    (``proposal: {name: colored_noise, ...}``) or the base's is null.

    Examples:
        >>> base = {"alpha": 0.5, "iterations": {"steps": 5, "population": None}}
        >>> merged(base, {"iterations": {"steps": 3}})
        {'alpha': 0.5, 'iterations': {'steps': 3, 'population': None}}
        >>> merged({"shift": {"name": "policy", "sample": True}}, {"shift": {"name": "feedback"}})
        {'shift': {'name': 'feedback'}}
    """
    out = dict(base)
    for key, value in delta.items():
        old = out.get(key)
        renamed = (
            isinstance(value, dict) and "name" in value and value["name"] != (old or {}).get("name")
        )
        if isinstance(value, dict) and isinstance(old, dict) and not renamed:
            out[key] = merged(old, value)
        else:
            out[key] = value
    return out


def dotted(key: str, value) -> dict:
    """``"iterations.steps", 3`` -> ``{"iterations": {"steps": 3}}`` (a ``--grid`` key)."""
    for part in reversed(key.split(".")):
        value = {part: value}
    return value


def same_planner(a: dict, b: dict) -> bool:
    """Whether two planner settings build the same planner (the same objects, as their reprs
    and the planner's own numbers say): 0.2's flat settings (a cached result's) regrouped, and
    ``max_batch_elements`` and ``max_start_states`` ignored (a cap on a model pass changes no
    result; the start states are the benchmark's)."""
    import warnings

    def built(settings) -> tuple:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            config = DMDMPCPlannerConfig.from_config(settings)
        value = config.value and {"target": False, "num_samples": 1, **config.value}
        parts = (config.make_utility(), config.make_shift(), config.make_proposal())
        parts += (config.make_iterations(), config.make_tail())
        numbers = (config.alpha, config.num_candidates, config.gamma, config.never_worse)
        return (*numbers, *map(repr, parts), value, config.stepper.get("scoring"))

    return built(a) == built(b)


def make_planner(model_env, loss, settings: dict, *, horizon: int, seed: int) -> DMDMPCPlanner:
    """The planner of ``settings`` (a whole planner block) on ``model_env``: the policy and the
    terminal value (:meth:`DMDMPCPlannerConfig.make_value`, as the block says) from ``loss``."""
    config = DMDMPCPlannerConfig.from_config(settings)
    return config.make(
        model_env,
        loss.actor_network,
        config.make_value(loss),
        horizon=horizon,
        generator=torch.Generator().manual_seed(seed),
    )


def fit_world_model(
    env_id: str, *, transitions: int, seed: int, cache: Path, epochs: int = MODEL_EPOCHS
):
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
        trainer = WorldModelTrainer(world_model, lr=3e-3, max_epochs=epochs, patience=epochs)
        metrics = trainer.fit(data)
        cache.mkdir(parents=True, exist_ok=True)
        torch.save(world_model.state_dict(), path)
    return world_model, data, metrics


def load_task(env_id: str, args, *, epochs: int = MODEL_EPOCHS):
    """The fitted model's env, ``args.states`` start states, their replay, a line on the fit.

    ``args`` has ``transitions``, ``seed``, ``cache`` and ``states``.
    """
    t0 = time.perf_counter()
    world_model, data, fit = fit_world_model(
        env_id, transitions=args.transitions, seed=args.seed, cache=args.cache, epochs=epochs
    )
    note = f"# {env_id}: model fit {time.perf_counter() - t0:.1f} s {fit}"
    real = TransformedEnv(GymEnv(env_id), DoubleToFloat())
    model_env = EnsembleModelEnv.from_env(real, world_model)
    g = torch.Generator().manual_seed(args.seed + 1)
    idx = torch.randperm(len(data), generator=g)[: args.states]
    observations = data["observation"][idx].float()
    replay = SimulatorReplay(env_id, gamma=0.99, seed=args.seed)
    return model_env, observations, replay, note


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
