"""``make_*`` factories and helpers of the M-DeMoRL recipe (configs -> library objects).

The library never reads Hydra configs; this file (and `schema.py`, which checks them) are
the only places that do. What a run writes in its run dir (checkpoint, logs, eval curve) is
made in `run_files.py`.
"""

from __future__ import annotations

import importlib
import math
import os
import random
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.envs import DoubleToFloat, GymEnv, RewardSum, StepCounter, TransformedEnv

import torchrl_demorl.robots  # noqa: F401  (registers the robot tasks with gymnasium)
from torchrl_demorl.collectors import ModelRolloutCollector, make_labels, make_stored_actions
from torchrl_demorl.data import MixedReplayBuffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import SeededEvaluator, SimulatorReplay
from torchrl_demorl.model_based import ModelBasedImagination
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.models.termination import known_termination_ids
from torchrl_demorl.objectives import (
    PlannedActionConstraint,
    SACUpdate,
    make_sac_loss,
    make_sac_modules,
)
from torchrl_demorl.planners import DMDMPCPlannerConfig
from torchrl_demorl.schedules import TruncatedLinearSchedule

CONFIG_DIR = Path(__file__).parent / "config"


def available(group: str) -> list[str]:
    """Names of the config files of a Hydra group (the valid choices)."""
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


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


#: Where SAC's batches mark their ``D_MPC`` rows (``preset.planned_action_weight > 0``).
IMAGINED_KEY = "imagined"


def make_sac_update(
    loss, target_updater, optimizers, *, compile: bool = False, planned_action_weight: float = 0.0
):
    """One SAC gradient step on a batch (the library's ``SACUpdate``); returns detached losses.

    ``planned_action_weight > 0`` (``preset.planned_action_weight``) adds TD3+BC's term toward
    the stored actions of the batch's imagined rows (:class:`PlannedActionConstraint`).
    """
    constraint = None
    if planned_action_weight > 0:
        constraint = PlannedActionConstraint(planned_action_weight, imagined_key=IMAGINED_KEY)
    return SACUpdate(loss, target_updater, optimizers, compile=compile, constraint=constraint)


def make_model_based(
    cfg: DictConfig, env, actor, loss, device, d_env
) -> ModelBasedImagination | None:
    """World model, trainer, model env and inner loop (planner or policy) with its ``D_MPC``.

    Built from the preset's values only: ``preset.inner_loop`` says whether
    there is a model (``none``: no) and what fills ``D_MPC`` (``planner``:
    DMD-MPC with the ``preset.planner`` block; ``policy``: the policy's own
    rollouts, MBPO). ``d_env`` is ``D_ENV``: the rollout collector draws its start
    states from it and the world model is fitted on it. The horizon and start-state
    schedules are parsed once, here, and owned by the collector, whose ``set_epoch``
    writes the planner's horizon.
    """
    p = cfg.preset
    if p.inner_loop == "none":
        make_true_gain_replay(cfg)  # true_gain=true: says why it is not logged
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
        termination_fn=termination_for(cfg, env),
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
    horizon = TruncatedLinearSchedule.from_spec(_plain(p.horizon), integer=True)
    start_states = TruncatedLinearSchedule.from_spec(_plain(p.start_states), integer=True)
    planner = None
    if p.inner_loop == "planner":
        if p.planner.max_start_states is not None:  # a compute budget on the planner's rounds
            start_states = start_states.capped(p.planner.max_start_states)
        planner_config = DMDMPCPlannerConfig.from_config(p.planner, gamma=cfg.sac.gamma)
        # the value section's SoftStateValue (None where it is null): its critics and samples
        value = planner_config.make_value(loss)
        # built at the first epoch's horizon; the collector's set_epoch moves it from then on
        planner = planner_config.make(model_env, actor, value, horizon=horizon(0), device=device)
    collector = ModelRolloutCollector(
        model_env,
        d_env,
        planner=planner,
        policy=actor,
        num_start_states=start_states,
        horizon=horizon,
        true_gain=make_true_gain_replay(cfg),
        true_gain_states=cfg.true_gain_states,
        labels=make_labels(p.labels, penalty=p.label_penalty),
        stored_actions=make_stored_actions(p.stored_actions),  # the policy: the planner's
        store_steps=p.store_steps,
    )
    t = cfg.task
    return ModelBasedImagination(
        trainer,
        collector,
        retain_epochs=p.retain_epochs,
        rounds_per_epoch=math.ceil(t.epoch_steps / p.model_train_every),
        last_epoch=t.total_steps // t.epoch_steps,
        reinitialize=p.reinit_d_mpc,
        device=device,
    )


def resolve_termination(spec: str):
    """``task.termination`` -> the termination function (or ``None``: never terminates).

    ``spec`` is an env id with a known termination function
    (``torchrl_demorl.models.termination``), ``none``, or a dotted path
    ``package.module.function`` to a function
    ``(observation, action, next_observation) -> bool [..., 1]``.

    Examples:
        >>> resolve_termination("none") is None
        True
        >>> resolve_termination("Hopper-v5").__name__
        'hopper_termination'
        >>> resolve_termination("torchrl_demorl.models.termination.no_termination").__name__
        'no_termination'
    """
    from torchrl_demorl.models.termination import _REGISTRY

    if spec == "none":
        return None
    if spec in _REGISTRY:
        return _REGISTRY[spec]
    if "." in spec and "-" not in spec:
        module, _, name = spec.rpartition(".")
        try:
            fn = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"cannot import {spec!r} ({err})") from err
        if not callable(fn):
            raise ValueError(f"{spec!r} is not callable")
        return fn
    raise ValueError(
        "allowed: an env id with a known termination rule ("
        + ", ".join(known_termination_ids())
        + "), none (the model never predicts termination), or a dotted path "
        "package.module.function to (observation, action, next_observation) -> bool [..., 1]; "
        "set it as termination: in the task's yaml (recipes/config/task/<name>.yaml) or "
        "task.termination=... on the command line"
    )


#: ``gymnasium.make``'s own keyword arguments (besides the env constructor's).
MAKE_KWARGS = ("render_mode", "max_episode_steps", "disable_env_checker")


def env_kwarg_names(env_id: str) -> list[str] | None:
    """The keyword arguments ``gymnasium.make(env_id, ...)`` accepts (``None``: any).

    The entry point's parameters; where it passes ``**kwargs`` on (MuJoCo envs to
    ``MujocoEnv``), its base classes' ``__init__`` parameters too.

    Examples:
        >>> env_kwarg_names("Pendulum-v1")
        ['disable_env_checker', 'g', 'max_episode_steps', 'render_mode']
    """
    import inspect

    import gymnasium

    entry = gymnasium.spec(env_id).entry_point
    if isinstance(entry, str):
        entry = gymnasium.envs.registration.load_env_creator(entry)
    if isinstance(entry, type):  # object.__init__ last: it takes no keyword arguments
        chain = [c.__init__ for c in entry.__mro__ if "__init__" in vars(c) and c is not object]
    else:
        chain = [entry]
    names = set(MAKE_KWARGS)
    for function in chain:
        parameters = inspect.signature(function).parameters.values()
        names |= {
            p.name
            for p in parameters
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"
        }
        if not any(p.kind is p.VAR_KEYWORD for p in parameters):
            return sorted(names)
    return sorted(names) if isinstance(entry, type) else None  # a function's **kwargs: any


def env_kwargs_problem(env_id: str, env_kwargs: dict | None) -> list[str]:
    """``task.env_kwargs``' keys that the env's constructor does not take (gymnasium's
    ``TypeError`` at the first ``make``, otherwise), with the ones it takes."""
    names = env_kwarg_names(env_id)
    unknown = sorted(set(env_kwargs or {}) - set(names or ())) if names is not None else []
    if not unknown:
        return []
    return [
        f"task.env_kwargs.{key}: unknown keyword argument of {env_id}; allowed: " + ", ".join(names)
        for key in unknown
    ]


def wandb_key_problem(logger: dict) -> list[str]:
    """``logger.backend=wandb`` online without an API key (wandb's prompt or traceback at the
    logger's creation, after the env and networks are built, otherwise)."""
    if logger["backend"] != "wandb" or logger["wandb_mode"] != "online":
        return []
    if os.environ.get("WANDB_API_KEY"):
        return []
    import netrc
    from urllib.parse import urlparse

    host = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).hostname
    try:
        if netrc.netrc(os.environ.get("NETRC")).authenticators(host):  # wandb login's record
            return []
    except (OSError, netrc.NetrcParseError):
        pass
    return [
        f"logger.wandb_mode=online: no W&B API key (WANDB_API_KEY is unset and ~/.netrc has no "
        f"entry for {host}); allowed: export WANDB_API_KEY=... (or run wandb login), or "
        "logger.wandb_mode=offline (sync later with wandb sync) or logger.backend=csv"
    ]


def termination_problem(spec: str, env_id: str) -> list[str]:
    """``task.termination``'s problem, if any: unknown, or another env's rule than ``env_id``'s."""
    try:
        resolve_termination(spec)
    except ValueError as err:
        return [f"task.termination={spec!r}: {err}"]
    if spec in known_termination_ids() and spec != env_id:
        # another env's rule reads another observation layout: wrong, or a late crash
        return [
            f"task.termination={spec!r}: {spec}'s rule, but the task's env is "
            f"task.env_id={env_id!r}; allowed: {env_id} (the env's own rule, what a task's "
            "termination defaults to), none, or a dotted path package.module.function (a "
            "deliberate other rule)"
        ]
    return []


def termination_for(cfg: DictConfig, env):
    """``task.termination``'s function, tried on one transition of the env's shape.

    A rule written for another observation layout (a dotted path's function, say)
    is refused here, before any work, not at the first model rollout.
    """
    fn = resolve_termination(cfg.task.termination)
    if fn is None:
        return None
    obs = env.observation_spec["observation"].zero().unsqueeze(0)
    action = env.action_spec.zero().unsqueeze(0)
    try:
        fn(obs, action, obs)
    except Exception as err:
        raise SystemExit(
            f"error: task.termination={cfg.task.termination!r} does not fit "
            f"task.env_id={cfg.task.env_id!r} (observation {tuple(obs.shape[1:])}, action "
            f"{tuple(action.shape[1:])}): {err}; allowed: the env's own rule "
            f"(task.termination={cfg.task.env_id}), none, or a function for this env"
        ) from None
    return fn


def make_true_gain_replay(cfg: DictConfig) -> SimulatorReplay | None:
    """The real simulator for ``planner/true_gain`` (``true_gain=true``), where the task has one
    and the preset plans (``None`` otherwise, said so)."""
    if not cfg.true_gain:
        return None
    inner = cfg.preset.inner_loop
    if inner != "planner":
        print(
            f"true_gain: preset {cfg.preset.name} has no planner (preset.inner_loop={inner}); "
            "planner/true_gain* replay DMD-MPC's plans (preset.inner_loop=planner: "
            "preset=demorl or preset=mopac): not logged"
        )
        return None
    env_id = cfg.task.env_id
    if not SimulatorReplay.supports(env_id):
        print(f"true_gain: {env_id} has no simulator state to set from an observation; not logged")
        return None
    kwargs = dict(cfg.task.get("env_kwargs", {}) or {})
    return SimulatorReplay(env_id, gamma=cfg.sac.gamma, seed=cfg.seed, env_kwargs=kwargs)


def make_diagnostics_replays(cfg: DictConfig) -> tuple[SimulatorReplay, SimulatorReplay] | None:
    """The real simulators of ``diagnostics=true`` (one-step labels, soft returns), or ``None``.

    Their own simulators (not ``true_gain``'s): measuring never moves another replay's state.
    """
    if not cfg.diagnostics:
        return None
    if cfg.preset.inner_loop == "none":
        print(
            f"diagnostics: preset {cfg.preset.name} has no world model (preset.inner_loop=none); "
            "data/label_* and data/critic_* are measured each model round (preset=mbpo, "
            "demorl or mopac): not logged"
        )
        return None
    env_id = cfg.task.env_id
    if not SimulatorReplay.supports(env_id):
        print(
            f"diagnostics: {env_id} has no simulator state to set from an observation; not logged"
        )
        return None
    kwargs = dict(cfg.task.get("env_kwargs", {}) or {})
    return (
        SimulatorReplay(env_id, gamma=1.0, seed=cfg.seed, env_kwargs=kwargs),
        SimulatorReplay(env_id, gamma=cfg.sac.gamma, seed=cfg.seed, env_kwargs=kwargs),
    )


def make_mixed_buffer(
    cfg: DictConfig, real_buffer, mb: ModelBasedImagination | None
) -> tuple[MixedReplayBuffer, TruncatedLinearSchedule]:
    """SAC's sampler over ``D_ENV`` and ``D_MPC``, and the schedule of its real ratio."""
    real_ratio = TruncatedLinearSchedule.from_spec(_plain(cfg.preset.real_ratio))
    mixed = MixedReplayBuffer(
        real_buffer,
        mb.d_mpc if mb is not None else None,
        real_ratio=real_ratio(0),
        batch_size=cfg.task.batch_size,
        # the batch marks its D_MPC rows where the planned-action term reads them
        imagined_key=IMAGINED_KEY if cfg.preset.planned_action_weight > 0 else None,
    )
    for bound in real_ratio.bounds:  # a schedule's every value lies between its bounds:
        mixed.real_ratio = bound  # refused now, not at the epoch that reaches it
    mixed.real_ratio = real_ratio(0)
    return mixed, real_ratio


def make_evaluator(cfg: DictConfig, *, seed: int, device: torch.device) -> SeededEvaluator:
    """The run's evaluation: ``task.eval_episodes`` episodes of the deterministic policy,
    episode ``i`` reset with seed ``seed + i`` in every evaluation (the same initial states
    each time: the learning curve follows the policy, not the draw of states), all stepped
    in lockstep (:class:`~torchrl_demorl.evaluation.SeededEvaluator`; 50 Pendulum episodes:
    under a second, against 33 s one episode after another through TorchRL's ``GymEnv``).
    """
    return SeededEvaluator(
        cfg.task.env_id,
        episodes=cfg.task.eval_episodes,
        max_steps=cfg.task.max_episode_steps,
        seed=seed,
        env_kwargs=dict(cfg.task.get("env_kwargs", {}) or {}),
        device=device,
        info_keys=list(cfg.task.get("eval_info") or ()),
    )
