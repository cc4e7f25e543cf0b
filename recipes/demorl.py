"""M-DeMoRL (Algorithm 1 of Mishra et al., ICRA 2022) and its special cases.

    python recipes/demorl.py task=pendulum preset=demorl
    python recipes/demorl.py task=hopper preset=mbpo seed=1
    python recipes/demorl.py task=pendulum preset=demorl scale=tiny    # smoke test
    python recipes/demorl.py ... resume=true                            # continue a stopped run
    python recipes/demorl.py --multirun ... resume=auto                 # sweeps: resume what exists

Outer loop: SAC on the real env, every real transition into ``D_ENV``.
Every ``preset.model_train_every`` real steps the model-based part
(:class:`~torchrl_demorl.model_based.ModelBasedImagination`) fits the ensemble
``f_phi`` on ``D_ENV`` and runs the inner loop on it from start states of
``D_ENV`` (DMD-MPC, or the policy's own rollouts for MBPO) into ``D_MPC``. SAC
trains on batches of ``D_ENV U D_MPC`` with a share ``real ratio`` from
``D_ENV``. Presets are data (``recipes/config/preset``): the loop never asks a
preset's name. Every config value is checked before any work
(``recipes/schema.py``); Ctrl-C / SIGTERM finish the current update, save and
exit; ``resume=true`` continues, refusing a run-shaping config change.
"""

from __future__ import annotations

from pathlib import Path

import cloudpickle
import hydra
import schema
import torch
import utils
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from schema import ConfigError, check_config, config_differences, plain
from torchrl import timeit
from torchrl.checkpoint import StopOnSignal
from torchrl.collectors import Collector
from tqdm import tqdm
from utils import (
    CHECKPOINT_FORMAT,
    Progress,
    buffer_state,
    clear_run_dir,
    evaluate,
    hydra_record_on_acceptance,
    load_buffer_state,
    load_checkpoint,
    logger_state,
    make_env,
    make_logger,
    make_mixed_buffer,
    make_model_based,
    make_sac,
    make_sac_update,
    plot_learning_curve,
    purge_tensorboard_after,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
    truncate_logs,
    write_eval_csv,
)

from torchrl_demorl.data import TRANSITION_KEYS, make_transition_buffer
from torchrl_demorl.models import NonFiniteError, check_finite

# Launchers that pickle ``main`` for other processes (submitit, Ray) must carry recipes/utils.py
# and recipes/schema.py with it: their workers do not have recipes/ on sys.path.
cloudpickle.register_pickle_by_value(schema)
cloudpickle.register_pickle_by_value(utils)


@hydra.main(config_path="config", config_name="config", version_base=None)
def main(cfg: DictConfig) -> float:
    with hydra_record_on_acceptance():  # a refused start keeps the run dir's .hydra/ record
        try:  # the schema (recipes/schema.py): every bad value refused here, before any work
            overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
            check_config(cfg, overrides=overrides)
        except ConfigError as err:
            raise SystemExit(f"error: {err}") from None
        run_dir = Path(cfg.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)  # Hydra only makes it in single-run mode
        ckpt_path = run_dir / "checkpoint.pt"
        ckpt = open_run(cfg, run_dir, ckpt_path)  # the checkpoint to resume, or None
    device = torch.device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    task, preset = cfg.task, cfg.preset

    # --- Initialise SAC and model f_phi, environment, memory buffer D_ENV --------------
    env = make_env(cfg, seed=cfg.seed, device=device)
    eval_env = make_env(cfg, seed=cfg.seed + 10_000, device=device)
    actor, loss, target_updater, optimizers = make_sac(cfg, env, device)
    sac_update = make_sac_update(loss, target_updater, optimizers, compile=cfg.compile)
    d_env = make_transition_buffer(task.buffer_size, device=device)
    model_based = make_model_based(cfg, env, actor, loss, device)  # f_phi, inner loop, D_MPC
    sac_batches, real_ratio = make_mixed_buffer(cfg, d_env, model_based)  # D_ENV U D_MPC
    progress = Progress()

    def state_dict() -> dict:
        progress.timers = {**progress.timers, **timers()}
        return {
            "format": CHECKPOINT_FORMAT,
            "config": plain(cfg),
            "sac": loss.state_dict(),
            "optimizers": {name: opt.state_dict() for name, opt in optimizers.items()},
            "real_buffer": buffer_state(d_env),
            "model_based": model_based.state_dict() if model_based is not None else None,
            "progress": progress.state_dict(),
            "rng": rng_state(),
            "logger": logger_state(logger),
        }

    if ckpt is not None:
        loss.load_state_dict(ckpt["sac"])
        for name, opt in optimizers.items():
            opt.load_state_dict(ckpt["optimizers"][name])
        load_buffer_state(d_env, ckpt["real_buffer"])
        if model_based is not None:
            model_based.load_state_dict(ckpt["model_based"])
        progress = Progress(**ckpt["progress"])
        set_rng_state(ckpt["rng"])
        dropped = truncate_logs(run_dir, progress.env_steps)
        print(
            f"resumed from {ckpt_path} at {progress.env_steps} env steps"
            + (f" ({dropped} log rows after it dropped)" if dropped else "")
        )
    title = f"{task.name} / {preset.name}"
    if progress.env_steps >= task.total_steps:
        plot_learning_curve(
            progress.eval_steps, progress.eval_returns, run_dir / "learning_curve.png", title
        )
        print(f"{run_dir} is complete ({progress.env_steps} env steps); nothing to do")
        return progress.eval_returns[-1] if progress.eval_returns else float("nan")
    logger = make_logger(cfg, run_dir, ckpt.get("logger") if ckpt else None)
    if ckpt is not None and cfg.logger.backend == "tensorboard":
        purge_tensorboard_after(logger, progress.env_steps)
    stage_offsets = dict(progress.timers)
    timeit.erase()

    def timers() -> dict:  # stage seconds: the checkpoint's, plus this process's (timeit)
        now = timeit.todict(percall=False)
        return {k: stage_offsets.get(k, 0.0) + now.get(k, 0.0) for k in stage_offsets}

    def log(metrics: dict) -> None:
        if logger is not None:
            for name, value in metrics.items():
                logger.log_scalar(name, float(value), step=progress.env_steps)

    # The policy that acts in the real env: SAC's actor, or the planner (released-code option).
    behaviour = model_based.planner if cfg.act_with_planner else actor
    collector = Collector(
        env,
        behaviour,
        frames_per_batch=task.frames_per_batch,
        total_frames=task.total_steps - progress.env_steps,
        init_random_frames=max(0, task.init_random_steps - progress.env_steps),
        device=device,
    )
    bar = tqdm(total=task.total_steps, initial=progress.env_steps, desc=title)

    def add_to_d_env(data) -> None:  # real transitions, refused if not finite
        check_finite("the real transitions (env output)", dict(data.items(True, True)))
        d_env.extend(data.select(*TRANSITION_KEYS))
        progress.env_steps += data.numel()
        bar.update(data.numel())
        log_episodes(log, data)

    def end_of_epoch(epoch: int) -> None:  # evaluate, log, checkpoint
        progress.epoch = epoch
        progress.eval_steps.append(progress.env_steps)
        progress.eval_returns.append(
            evaluate(eval_env, actor, episodes=task.eval_episodes, max_steps=task.max_episode_steps)
        )
        log({"eval/return": progress.eval_returns[-1], **prefixed("time", timers())})
        write_eval_csv(run_dir / "eval.csv", progress.eval_steps, progress.eval_returns)
        save_checkpoint(ckpt_path, state_dict())
        bar.set_postfix(eval_return=f"{progress.eval_returns[-1]:.1f}", updates=progress.updates)

    stop = StopOnSignal()  # SIGINT/SIGTERM: finish the current update, save, exit
    run_timer = timeit("run").start()
    try:
        with stop:
            timeit.mark_start("env")
            for data in collector:  # D_ENV <- D_ENV U {x, u, r, x'}, u ~ pi(x)
                timeit.mark_end("env")
                add_to_d_env(data.reshape(-1).select(*TRANSITION_KEYS, ("next", "episode_reward")))
                epoch = progress.env_steps // task.epoch_steps
                learning = progress.env_steps >= task.init_random_steps

                # Train f_phi on D_ENV, then the inner loop on f_phi fills D_MPC: DMD-MPC
                # (MBPO: the policy's rollouts). D_MPC retained or re-initialised: see imagine().
                if model_based is not None and learning and due(progress, preset):
                    with timeit("model"):
                        fit = model_based.fit(d_env)
                    with timeit("imagine"):
                        d_mpc = model_based.imagine(epoch)
                    progress.last_model_fit = progress.env_steps
                    log(model_metrics(fit, model_based, len(d_mpc)))

                # Update SAC on D_ENV U D_MPC, each batch a real ratio from D_ENV.
                if learning:
                    sac_batches.real_ratio = real_ratio(epoch)
                    with timeit("sac"):
                        for _ in range(preset.utd_ratio * data.numel()):
                            losses = sac_update(sac_batches.sample().to(device))
                            progress.updates += 1
                            if stop.requested:  # finish this update, then save and exit
                                break
                    check_finite("SAC's losses and weights", {**losses, **params(loss)})
                    log(prefixed("train", losses))

                if epoch > progress.epoch or progress.env_steps >= task.total_steps:
                    end_of_epoch(epoch)
                out_of_time = cfg.max_run_seconds and run_timer.elapsed() > cfg.max_run_seconds
                if stop.requested or out_of_time or progress.env_steps >= task.total_steps:
                    break
                timeit.mark_start("env")
    except NonFiniteError as err:
        raise SystemExit(
            f"error: {err} at {progress.env_steps} env steps; stopping. The last good "
            f"checkpoint is intact ({ckpt_path}); lower a learning rate or check the env, "
            "then resume=true"
        ) from None
    finally:
        bar.close()
        collector.shutdown()
    if progress.env_steps < task.total_steps:  # stopped by a signal or max_run_seconds
        save_checkpoint(ckpt_path, state_dict())
        reason = stop.signal_name or f"max_run_seconds={cfg.max_run_seconds}"
        print(
            f"stopped by {reason} at {progress.env_steps} env steps; saved {ckpt_path}; "
            "resume=true continues"
        )
        return progress.eval_returns[-1] if progress.eval_returns else float("nan")
    last_eval = progress.eval_returns[-1]
    picture = run_dir / "learning_curve.png"
    plot_learning_curve(progress.eval_steps, progress.eval_returns, picture, title)
    print(f"final eval return {last_eval:.1f} after {progress.env_steps} env steps")
    print(f"learning curve: {picture}")
    return last_eval


def open_run(cfg: DictConfig, run_dir: Path, ckpt_path: Path) -> dict | None:
    """Start, resume or overwrite ``run_dir``; the checkpoint to resume from, checked.

    A checkpoint is resumed only with the config it was written with, but for
    budget keys (``schema.BUDGET_KEYS``, printed when they change): any other
    difference (task, preset values, seed, networks, model) is refused with
    the list of differing keys.
    """
    # "auto" (for sweeps rerun after a stop): continue where a checkpoint exists, else start.
    resume = ckpt_path.exists() if cfg.resume == "auto" else bool(cfg.resume)
    if cfg.overwrite:
        clear_run_dir(run_dir)  # fresh logs, no old rows
        return None
    if ckpt_path.exists() and not resume:
        raise SystemExit(
            f"error: {ckpt_path} exists: pass resume=true to continue that run, overwrite=true "
            "to start over in the same directory, or another run_dir"
        )
    if not resume:
        return None
    try:
        ckpt = load_checkpoint(ckpt_path)
    except (FileNotFoundError, RuntimeError) as err:
        raise SystemExit(f"error: {err}") from None
    shaping, budget = config_differences(ckpt["config"], plain(cfg))
    if shaping:
        raise SystemExit(
            f"error: refusing to resume {ckpt_path}: its run was configured differently "
            "(stored -> now):\n  " + "\n  ".join(shaping) + "\nrerun with the stored values, "
            "or start a new run with another run_dir (or overwrite=true)"
        )
    if budget:
        print("resuming with changed budget keys (stored -> now): " + "; ".join(budget))
    return ckpt


def prefixed(prefix: str, metrics) -> dict:
    return {f"{prefix}/{k}": v for k, v in metrics.items()}


def params(module) -> dict:
    return dict(module.named_parameters())


def due(progress: Progress, preset: DictConfig) -> bool:
    """Whether the model is due for a fit (every ``preset.model_train_every`` real steps)."""
    return progress.env_steps - progress.last_model_fit >= preset.model_train_every


def log_episodes(log, data) -> None:
    done = data["next", "done"].squeeze(-1)
    if done.any():
        log({"train/return": data["next", "episode_reward"][done].mean()})


def model_metrics(fit: dict, model_based, d_mpc_size: int) -> dict:
    if fit["stopped_by"] == "max_seconds":
        print(f"world-model fit stopped by model.max_seconds after {fit['epochs']} epochs")
    return {
        "model/holdout_mse": fit["elite_holdout_mse"],
        "model/holdout_nll": sum(fit["holdout_nll"]) / len(fit["holdout_nll"]),
        "model/epochs": fit["epochs"],
        "planner/horizon": model_based.horizon,
        "planner/d_mpc_size": d_mpc_size,
        **{f"planner/{k}": v for k, v in model_based.last_stats.items() if k != "d_mpc_size"},
    }


if __name__ == "__main__":
    main()
