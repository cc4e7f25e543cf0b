"""``make_*`` factories and helpers of the M-DeMoRL recipe (configs -> library objects).

The library never reads Hydra configs; this file is the only place that does.
"""

from __future__ import annotations

import math
import os
import random
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.envs import DoubleToFloat, GymEnv, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import get_logger

import torchrl_demorl.robots  # noqa: F401  (registers the robot tasks with gymnasium)
from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import MixedReplayBuffer, imagined_capacity, make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import CEMEliteUtility, DMDMPCPlanner, MPPIUtility
from torchrl_demorl.schedules import TruncatedLinearSchedule

PRESETS = ("demorl", "mopac", "mbpo", "sac")
LOGGERS = ("csv", "wandb", "tensorboard", "none")
CONFIG_DIR = Path(__file__).parent / "config"


def available(group: str) -> list[str]:
    """Names of the config files of a Hydra group (the valid choices)."""
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


def validate_config(cfg: DictConfig) -> None:
    """Fail before training with one message naming the valid values."""
    problems = []
    if cfg.preset.name not in PRESETS:
        problems.append(f"preset.name={cfg.preset.name!r}; valid: {', '.join(PRESETS)}")
    if cfg.resume not in (True, False, "auto"):
        problems.append(f"resume={cfg.resume!r}; valid: true, false, auto")
    if cfg.logger.backend not in LOGGERS:
        problems.append(f"logger.backend={cfg.logger.backend!r}; valid: {', '.join(LOGGERS)}")
    for key in ("real_ratio",):
        value = cfg.preset[key]
        values = [value] if isinstance(value, int | float) else list(value)[2:]
        if any(not 0.0 <= float(v) <= 1.0 for v in values):
            problems.append(f"preset.{key}={value} must lie in [0, 1]")
    for key in ("horizon", "num_start_states"):
        try:
            sched = TruncatedLinearSchedule.from_spec(_plain(cfg.task[key]), integer=True)
        except ValueError as err:
            problems.append(f"task.{key}: {err}")
            continue
        if sched.bounds[0] < 1:
            problems.append(f"task.{key}={cfg.task[key]} must be >= 1 at every epoch")
    if cfg.preset.name in ("demorl", "mopac") and not 0.0 <= cfg.preset.alpha <= 1.0:
        problems.append(f"preset.alpha={cfg.preset.alpha} must lie in [0, 1]")
    for key in ("total_steps", "epoch_steps", "utd_ratio", "batch_size"):
        if cfg.task[key] < 1:
            problems.append(f"task.{key}={cfg.task[key]} must be >= 1")
    if cfg.act_with_planner and cfg.preset.name not in ("demorl", "mopac"):
        problems.append("act_with_planner=true needs a planning preset (demorl or mopac)")
    if problems:
        raise ValueError("invalid configuration:\n  " + "\n  ".join(problems))


def _plain(value):
    """OmegaConf list -> python list (schedules), numbers unchanged."""
    return list(value) if not isinstance(value, int | float) else value


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_env(cfg: DictConfig, *, seed: int, device: torch.device) -> TransformedEnv:
    """The real task as a TorchRL env (float32 observations, episode return)."""
    env = GymEnv(cfg.task.env_id, device=device, **dict(cfg.task.get("env_kwargs", {}) or {}))
    env = TransformedEnv(env, DoubleToFloat())
    env.append_transform(StepCounter())
    env.append_transform(RewardSum())
    env.set_seed(seed)
    return env


def make_sac(cfg: DictConfig, env, device: torch.device):
    """Actor, critic, ``SACLoss``, ``SoftUpdate`` and optimisers."""
    obs_dim = env.observation_spec["observation"].shape[-1]
    actor, qvalue = make_sac_modules(
        obs_dim, env.action_spec, hidden_sizes=tuple(cfg.sac.hidden_sizes), device=device
    )
    target_entropy = cfg.task.get("target_entropy", "auto")
    loss, target_updater = make_sac_loss(
        actor,
        qvalue,
        gamma=cfg.sac.gamma,
        polyak=cfg.sac.polyak,
        target_entropy=target_entropy,
    )
    # Fused Adam: one kernel per parameter group instead of a Python loop over tensors.
    fused = {"fused": device.type in ("cpu", "cuda")}
    optimizers = {
        "actor": torch.optim.Adam(
            loss.actor_network_params.values(True, True), lr=cfg.sac.lr, **fused
        ),
        "qvalue": torch.optim.Adam(
            loss.qvalue_network_params.values(True, True), lr=cfg.sac.lr, **fused
        ),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=cfg.sac.alpha_lr, **fused),
    }
    return actor, loss, target_updater, optimizers


def make_sac_update(loss, target_updater, optimizers, *, compile: bool = False):
    """One SAC gradient step on a batch; returns detached losses."""

    def update(batch):
        losses = loss(batch)
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in optimizers.values():
            opt.step()
        target_updater.step()
        return losses.select("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy").detach()

    return torch.compile(update) if compile else update


@dataclass
class ModelBased:
    """The model-based half of the recipe (absent in the ``sac`` preset)."""

    world_model: WorldModel
    trainer: WorldModelTrainer
    model_env: EnsembleModelEnv
    planner: DMDMPCPlanner | None
    collector: ModelRolloutCollector
    imagined_buffer: object


def make_model_based(cfg: DictConfig, env, actor, loss, real_buffer, device) -> ModelBased | None:
    """World model, trainer, model env, planner, rollout collector and ``D_MPC``."""
    if cfg.preset.name == "sac":
        return None
    m = cfg.model
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    ensemble = ProbabilisticEnsemble(
        obs_dim + act_dim,
        obs_dim + 1,
        num_members=m.num_members,
        num_elites=m.num_elites,
        hidden_features=m.hidden_features,
        num_hidden_layers=m.num_hidden_layers,
        device=device,
    )
    if cfg.compile:
        ensemble.compile_layers()
    world_model = WorldModel(
        ensemble,
        observation_dim=obs_dim,
        action_dim=act_dim,
        termination_fn=cfg.task.get("termination", None) or cfg.task.env_id,
        propagation=m.propagation,
    )
    trainer = WorldModelTrainer(
        world_model,
        lr=m.lr,
        batch_size=m.batch_size,
        holdout_ratio=m.holdout_ratio,
        patience=m.patience,
        min_steps_per_epoch=m.min_steps_per_epoch,
        max_epochs=m.max_epochs,
        max_seconds=m.max_seconds,
    )
    model_env = EnsembleModelEnv.from_env(env, world_model)
    horizon = TruncatedLinearSchedule.from_spec(_plain(cfg.task.horizon), integer=True)
    starts = TruncatedLinearSchedule.from_spec(_plain(cfg.task.num_start_states), integer=True)
    planner = None
    if cfg.preset.name in ("demorl", "mopac"):
        p = cfg.preset
        if p.utility == "cem":
            utility = CEMEliteUtility(elite_fraction=p.elite_fraction, weighting=p.weighting)
        else:
            utility = MPPIUtility(temperature=p.temperature)
        value = SoftStateValue.from_sac_loss(loss) if p.terminal_value else None
        planner = DMDMPCPlanner(
            env=model_env,
            policy=actor,
            value=value,
            horizon=horizon(0),
            alpha=p.alpha,
            num_candidates=p.num_candidates,
            utility=utility,
            shift="policy",
            action_std=p.action_std,
            std_source=p.std_source,
            optim_steps=p.optim_steps,
            gamma=cfg.sac.gamma,
            max_batch_elements=p.max_batch_elements,
            sample_shift=p.sample_shift,
            device=device,
        )
    rounds = math.ceil(cfg.task.epoch_steps / cfg.task.model_train_every)
    capacity = imagined_capacity(
        start_states=int(starts.bounds[1]),
        horizon=int(horizon.bounds[1]),
        rounds_per_epoch=rounds,
        retain_epochs=cfg.task.retain_epochs,
    )
    collector = ModelRolloutCollector(
        model_env,
        real_buffer,
        planner=planner,
        policy=actor,
        num_start_states=_plain(cfg.task.num_start_states),
        horizon=_plain(cfg.task.horizon),
    )
    return ModelBased(
        world_model, trainer, model_env, planner, collector, make_transition_buffer(capacity)
    )


def make_mixed_buffer(
    cfg: DictConfig, real_buffer, mb: ModelBased | None
) -> tuple[MixedReplayBuffer, TruncatedLinearSchedule]:
    """SAC's sampler over ``D_ENV`` and ``D_MPC``, and the schedule of its real ratio."""
    real_ratio = TruncatedLinearSchedule.from_spec(_plain(cfg.preset.real_ratio))
    mixed = MixedReplayBuffer(
        real_buffer,
        mb.imagined_buffer if mb is not None else None,
        real_ratio=real_ratio(0),
        batch_size=cfg.task.batch_size,
    )
    return mixed, real_ratio


def make_logger(cfg: DictConfig, run_dir: Path, state_dict: dict | None = None):
    if cfg.logger.backend == "none":
        return None
    kwargs = {}
    if cfg.logger.backend == "wandb":
        kwargs["wandb_kwargs"] = {
            "mode": cfg.logger.wandb_mode,
            "project": cfg.logger.project,
            "dir": str(run_dir),
        }
    return get_logger(
        cfg.logger.backend,
        logger_name=str(run_dir / "logs"),
        experiment_name=f"{cfg.task.name}-{cfg.preset.name}-seed{cfg.seed}",
        state_dict=state_dict,
        **kwargs,
    )


@torch.no_grad()
def evaluate(env, policy, *, episodes: int, max_steps: int) -> float:
    """Mean undiscounted return of the deterministic policy over ``episodes``."""
    returns = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(rollout["next", "reward"].sum()))
    return float(np.mean(returns))


@dataclass
class Progress:
    """Counters that a checkpoint restores (everything but networks and data)."""

    env_steps: int = 0
    epoch: int = 0
    updates: int = 0
    last_model_fit: int = -(10**9)
    eval_steps: list = field(default_factory=list)
    eval_returns: list = field(default_factory=list)
    timers: dict = field(
        default_factory=lambda: {"env": 0.0, "model": 0.0, "imagine": 0.0, "sac": 0.0}
    )

    def state_dict(self) -> dict:
        return asdict(self)


def rng_state() -> dict:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def buffer_state(buffer) -> dict:
    """The filled part of a replay buffer and its write cursor (not the whole capacity)."""
    return {
        "data": buffer[: len(buffer)].clone() if len(buffer) else None,
        "writer": buffer._writer.state_dict(),
    }


def load_buffer_state(buffer, state: dict) -> None:
    if state["data"] is not None:
        buffer.extend(state["data"])
    buffer._writer.load_state_dict(state["writer"])


def save_checkpoint(path: Path, payload: dict) -> None:
    """Write atomically: a kill mid-write leaves the previous checkpoint intact."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict:
    """Load a checkpoint, or fail loudly (never a silent fresh start)."""
    if not path.exists():
        raise FileNotFoundError(
            f"resume=true but no checkpoint at {path}; run without resume to start fresh"
        )
    try:
        return torch.load(path, weights_only=False)
    except Exception as err:  # corrupt or truncated file
        raise RuntimeError(
            f"checkpoint {path} is unreadable ({err}); refusing to start fresh"
        ) from err


def write_eval_csv(path: Path, steps, returns) -> None:
    """The eval curve as ``env_steps,eval_return`` rows (read by ``recipes/plot.py``)."""
    lines = ["env_steps,eval_return"] + [f"{s},{r:.6g}" for s, r in zip(steps, returns)]
    path.write_text("\n".join(lines) + "\n")


def read_eval_csv(path: Path) -> tuple[list[int], list[float]]:
    rows = [line.split(",") for line in path.read_text().splitlines()[1:] if line]
    return [int(r[0]) for r in rows], [float(r[1]) for r in rows]


def plot_learning_curve(steps, returns, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, returns, marker="o")
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval return (deterministic)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
