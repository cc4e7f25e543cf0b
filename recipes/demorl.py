"""M-DeMoRL (Algorithm 1 of Mishra et al., ICRA 2022) and its special cases.

    python recipes/demorl.py task=pendulum preset=demorl
    python recipes/demorl.py task=hopper preset=mbpo seed=1
    python recipes/demorl.py task=pendulum preset=demorl scale=tiny    # smoke test
    python recipes/demorl.py ... resume=true                            # continue a stopped run
    python recipes/demorl.py --multirun ... resume=auto                 # sweeps: resume what exists

Outer loop: SAC on the real env, every real transition into ``D_ENV``.
Every ``model_train_every`` real steps: fit the ensemble on ``D_ENV``, then
the inner loop (DMD-MPC on the model from start states of ``D_ENV``, or the
policy itself for ``mbpo``) fills ``D_MPC``. SAC trains on batches mixed
from both (``real_ratio`` real). Presets: ``demorl`` (CEM elites), ``mopac``
(MPPI), ``mbpo`` (policy rollouts), ``sac`` (no model).
"""

from __future__ import annotations

import time
from pathlib import Path

import cloudpickle
import hydra
import torch
import utils
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from tqdm import tqdm
from utils import (
    Progress,
    buffer_state,
    evaluate,
    load_buffer_state,
    load_checkpoint,
    make_env,
    make_logger,
    make_mixed_buffer,
    make_model_based,
    make_sac,
    make_sac_update,
    plot_learning_curve,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
    validate_config,
    write_eval_csv,
)

from torchrl_demorl.data import TRANSITION_KEYS, make_transition_buffer

# Launchers that pickle ``main`` for other processes (submitit, Ray) must carry recipes/utils.py
# with it: their workers do not have recipes/ on sys.path.
cloudpickle.register_pickle_by_value(utils)


@hydra.main(config_path="config", config_name="config", version_base=None)
def main(cfg: DictConfig) -> float:
    validate_config(cfg)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)  # Hydra only makes it in single-run mode
    ckpt_path = run_dir / "checkpoint.pt"
    # "auto" (for sweeps rerun after a stop): continue where a checkpoint exists, else start.
    resume = ckpt_path.exists() if cfg.resume == "auto" else bool(cfg.resume)
    if ckpt_path.exists() and not (resume or cfg.overwrite):
        raise FileExistsError(
            f"{ckpt_path} exists: pass resume=true to continue that run, overwrite=true to "
            "start over in the same directory, or another run_dir"
        )
    device = torch.device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    task = cfg.task

    # --- Initialise SAC, model, environment, memory buffers ---------------------------
    env = make_env(cfg, seed=cfg.seed, device=device)
    eval_env = make_env(cfg, seed=cfg.seed + 10_000, device=device)
    actor, loss, target_updater, optimizers = make_sac(cfg, env, device)
    sac_update = make_sac_update(loss, target_updater, optimizers, compile=cfg.compile)
    real_buffer = make_transition_buffer(task.buffer_size, device=device)  # D_ENV
    mb = make_model_based(cfg, env, actor, loss, real_buffer, device)
    mixed, real_ratio = make_mixed_buffer(cfg, real_buffer, mb)
    progress = Progress()

    logger_state = None
    if resume:
        ckpt = load_checkpoint(ckpt_path)
        loss.load_state_dict(ckpt["sac"])
        for name, opt in optimizers.items():
            opt.load_state_dict(ckpt["optimizers"][name])
        load_buffer_state(real_buffer, ckpt["real_buffer"])
        if mb is not None:
            mb.world_model.load_state_dict(ckpt["world_model"])
            mb.trainer.load_state_dict(ckpt["trainer"])
            load_buffer_state(mb.imagined_buffer, ckpt["imagined_buffer"])
        progress = Progress(**ckpt["progress"])
        set_rng_state(ckpt["rng"])
        logger_state = ckpt.get("logger")
        print(f"resumed from {ckpt_path} at {progress.env_steps} env steps")
    if progress.env_steps >= task.total_steps:
        print(f"{run_dir} is complete ({progress.env_steps} env steps); nothing to do")
        return progress.eval_returns[-1] if progress.eval_returns else float("nan")
    logger = make_logger(cfg, run_dir, logger_state)

    def log(metrics: dict) -> None:
        if logger is not None:
            for name, value in metrics.items():
                logger.log_scalar(name, float(value), step=progress.env_steps)

    def checkpoint() -> None:
        payload = {
            "sac": loss.state_dict(),
            "optimizers": {name: opt.state_dict() for name, opt in optimizers.items()},
            "real_buffer": buffer_state(real_buffer),
            "progress": progress.state_dict(),
            "rng": rng_state(),
            "logger": logger.state_dict() if hasattr(logger, "state_dict") else None,
            "config": OmegaConf.to_container(cfg),
        }
        if mb is not None:
            payload["world_model"] = mb.world_model.state_dict()
            payload["trainer"] = mb.trainer.state_dict()
            payload["imagined_buffer"] = buffer_state(mb.imagined_buffer)
        save_checkpoint(ckpt_path, payload)

    # The policy that acts in the real env: SAC's actor, or the planner (released-code option).
    behaviour = mb.planner if cfg.act_with_planner else actor
    remaining = task.total_steps - progress.env_steps
    collector = Collector(
        env,
        behaviour,
        frames_per_batch=task.frames_per_batch,
        total_frames=max(remaining, task.frames_per_batch),
        init_random_frames=max(0, task.init_random_steps - progress.env_steps),
        device=device,
    )
    bar = tqdm(
        total=task.total_steps, initial=progress.env_steps, desc=f"{task.name}/{cfg.preset.name}"
    )
    last_eval = progress.eval_returns[-1] if progress.eval_returns else float("nan")
    timers = progress.timers  # checkpointed with the counters
    tick = time.perf_counter()

    for data in collector:  # D_ENV <- D_ENV U {x, u, r, x'}, u ~ pi(x)
        if progress.env_steps >= task.total_steps:
            break
        timers["env"] += time.perf_counter() - tick
        data = data.reshape(-1)
        real_buffer.extend(data.select(*TRANSITION_KEYS))
        progress.env_steps += data.numel()
        done_episodes = data["next", "done"].squeeze(-1)
        if done_episodes.any():
            log({"train/return": data["next", "episode_reward"][done_episodes].mean()})
        epoch = progress.env_steps // task.epoch_steps
        learning = progress.env_steps >= task.init_random_steps

        # --- Train the model on D_ENV, then fill D_MPC with DMD-MPC rollouts ------------
        if (
            mb is not None
            and learning
            and (progress.env_steps - progress.last_model_fit >= task.model_train_every)
        ):
            t0 = time.perf_counter()
            metrics = mb.trainer.fit(real_buffer)
            timers["model"] += time.perf_counter() - t0
            progress.last_model_fit = progress.env_steps
            t0 = time.perf_counter()
            mb.collector.set_epoch(epoch)
            imagined = mb.collector.next_batch()
            mb.imagined_buffer.extend(imagined)
            timers["imagine"] += time.perf_counter() - t0
            log(
                {
                    "model/holdout_mse": metrics["elite_holdout_mse"],
                    "model/holdout_nll": sum(metrics["holdout_nll"]) / len(metrics["holdout_nll"]),
                    "model/epochs": metrics["epochs"],
                    "planner/horizon": mb.collector.horizon,
                    "planner/d_mpc_size": len(mb.imagined_buffer),
                    **{f"planner/{k}": v for k, v in mb.collector.last_stats.items()},
                }
            )

        # --- SAC updates on D_ENV U D_MPC ----------------------------------------------
        if learning:
            t0 = time.perf_counter()
            mixed.real_ratio = real_ratio(epoch)
            for _ in range(task.utd_ratio * data.numel()):
                losses = sac_update(mixed.sample().to(device))
                progress.updates += 1
            timers["sac"] += time.perf_counter() - t0
            log({f"train/{k}": v for k, v in losses.items()})

        # --- End of epoch: evaluate, log, checkpoint ---------------------------------
        if epoch > progress.epoch or progress.env_steps >= task.total_steps:
            progress.epoch = epoch
            last_eval = evaluate(
                eval_env, actor, episodes=task.eval_episodes, max_steps=task.max_episode_steps
            )
            progress.eval_steps.append(progress.env_steps)
            progress.eval_returns.append(last_eval)
            elapsed = sum(timers.values())
            log(
                {
                    "eval/return": last_eval,
                    **{f"time/{k}": v for k, v in timers.items()},
                    "time/env_steps_per_s": progress.env_steps / max(elapsed, 1e-9),
                }
            )
            write_eval_csv(run_dir / "eval.csv", progress.eval_steps, progress.eval_returns)
            checkpoint()
        bar.update(data.numel())
        bar.set_postfix(eval_return=f"{last_eval:.1f}", updates=progress.updates)
        tick = time.perf_counter()

    bar.close()
    collector.shutdown()
    picture = run_dir / "learning_curve.png"
    plot_learning_curve(
        progress.eval_steps, progress.eval_returns, picture, f"{task.name} / {cfg.preset.name}"
    )
    print(f"final eval return {last_eval:.1f} after {progress.env_steps} env steps")
    print(f"learning curve: {picture}")
    return last_eval


if __name__ == "__main__":
    main()
