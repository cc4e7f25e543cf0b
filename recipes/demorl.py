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

import logging
import os
import sys
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from learner import Learner, open_run
from omegaconf import DictConfig
from run_files import (
    check_run_dir_argument,
    hydra_record_on_acceptance,
    logger_state,
    make_logger,
    plot_learning_curve,
    purge_tensorboard_after,
    resumed_logger_state,
    save_checkpoint,
    truncate_logs,
    write_eval_csv,
)
from schema import ConfigError, check_config, check_planner_override_keys
from torchrl import timeit
from torchrl.checkpoint import StopOnSignal
from torchrl.collectors import Collector
from tqdm import tqdm
from utils import make_env, make_evaluator, seed_everything

from torchrl_demorl.data import TRANSITION_KEYS
from torchrl_demorl.models import NonFiniteError

# torchrl logs each buffer's allocation at INFO, between the progress bar's updates; a run
# shows them again with RL_LOGGING_LEVEL=INFO
if "RL_LOGGING_LEVEL" not in os.environ:
    logging.getLogger("torchrl").setLevel(logging.WARNING)

# Launchers that pickle ``main`` for other processes (joblib, submitit, Ray) refer to
# recipes/utils.py, schema.py and learner.py by module name: their workers import them from
# recipes/, put on the PYTHONPATH they inherit (a cluster needs the same path on a shared
# filesystem). Pickling these modules by value is not an option: pydantic's models (schema.py)
# do not survive it.
os.environ["PYTHONPATH"] = os.pathsep.join(
    p for p in (str(Path(__file__).resolve().parent), os.environ.get("PYTHONPATH")) if p
)


@hydra.main(config_path="config", config_name="config", version_base=None)
def main(cfg: DictConfig) -> float:
    with hydra_record_on_acceptance():  # a refused start keeps the run dir's .hydra/ record
        try:  # the schema (recipes/schema.py): every bad value refused here, before any work
            overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
            check_config(cfg, overrides=overrides)
        except ConfigError as err:
            raise SystemExit(f"error: {err}") from None
        if cfg.task.get("link") is not None:  # its env talks to a robot that acts on its own
            raise SystemExit(
                f"error: task={cfg.task.name} runs over the robot link: train it with "
                f"recipes/hil.py (python recipes/hil.py task={cfg.task.name} ...); "
                "recipes/demorl.py runs the simulated tasks (e.g. task=leg2r, the same robot "
                "simulated)"
            )
        run_dir = Path(cfg.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)  # Hydra only makes it in single-run mode
        ckpt_path = run_dir / "checkpoint.pt"
        ckpt = open_run(cfg, run_dir)  # the checkpoint to resume (config checked), or None
    device = torch.device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    task, preset = cfg.task, cfg.preset

    # --- Initialise SAC and model f_phi, environment, memory buffer D_ENV --------------
    env = make_env(cfg, seed=cfg.seed, device=device)
    # every evaluation of the run: the same initial states (seeds disjoint between run seeds)
    evaluator = make_evaluator(cfg, seed=10_000 + 1_000 * cfg.seed, device=device)
    learner = Learner(cfg, env, device)  # SAC, f_phi and its inner loop, D_ENV, D_MPC
    if ckpt is not None:
        learner.load_state_dict(ckpt)
        dropped = truncate_logs(run_dir, learner.progress.env_steps)
        print(
            f"resumed from {ckpt_path} at {learner.progress.env_steps} env steps"
            + (f" ({dropped} log rows after it dropped)" if dropped else "")
        )
    progress = learner.progress
    title = f"{task.name} / {preset.name}"
    if progress.env_steps >= task.total_steps:
        plot_learning_curve(
            progress.eval_steps, progress.eval_returns, run_dir / "learning_curve.png", title
        )
        print(f"{run_dir} is complete ({progress.env_steps} env steps); nothing to do")
        return progress.eval_returns[-1] if progress.eval_returns else float("nan")
    logger = make_logger(cfg, run_dir, resumed_logger_state(cfg, ckpt, run_dir))
    if ckpt is not None and cfg.logger.backend == "tensorboard":
        purge_tensorboard_after(logger, progress.env_steps)

    def log(metrics: dict) -> None:
        if logger is not None:
            for name, value in metrics.items():
                logger.log_scalar(name, float(value), step=progress.env_steps)

    def save() -> None:
        save_checkpoint(ckpt_path, {**learner.state_dict(), "logger": logger_state(logger)})

    # The policy that acts in the real env: SAC's actor, or the planner (released-code option).
    behaviour = learner.model_based.planner if cfg.act_with_planner else learner.actor
    collector = Collector(
        env,
        behaviour,
        frames_per_batch=task.frames_per_batch,
        total_frames=task.total_steps - progress.env_steps,
        init_random_frames=max(0, task.init_random_steps - progress.env_steps),
        device=device,
        # the actor and the recipe's planner (policy shift) read only the observation: no env
        # transform to add (and no FutureWarning for a newcomer's first run)
        auto_register_policy_transforms=False,
    )
    bar = tqdm(total=task.total_steps, initial=progress.env_steps, desc=title)

    def scored(policy, prefix: str) -> dict:  # the episodes' mean return and info entries
        episodes = evaluator.rollout(policy)
        means = {k: sum(v) / len(v) for k, v in episodes.items() if k != "steps"}
        return {f"{prefix}/{'return' if k == 'returns' else k}": v for k, v in means.items()}

    def end_of_epoch(epoch: int) -> None:  # evaluate, log, checkpoint
        progress.epoch = epoch
        progress.eval_steps.append(progress.env_steps)
        actor = scored(learner.actor, "eval")
        progress.eval_returns.append(actor["eval/return"])
        # the acting controller too (LOOP scores both), at the end: a plan per step is costly
        done = progress.env_steps >= task.total_steps
        controller = scored(behaviour, "eval/controller") if cfg.act_with_planner and done else {}
        log({**actor, **controller, **prefixed("time", learner.timers())})
        write_eval_csv(run_dir / "eval.csv", progress.eval_steps, progress.eval_returns)
        save()
        bar.set_postfix(eval_return=f"{progress.eval_returns[-1]:.1f}", updates=progress.updates)

    stop = StopOnSignal()  # SIGINT/SIGTERM: finish the current update, save, exit
    run_timer = timeit("run").start()
    try:
        with stop:
            timeit.mark_start("env")
            for data in collector:  # D_ENV <- D_ENV U {x, u, r, x'}, u ~ pi(x)
                timeit.mark_end("env")
                data = data.reshape(-1).select(*TRANSITION_KEYS, ("next", "episode_reward"))
                learner.add_real(data)
                bar.update(data.numel())
                log_episodes(log, data)
                epoch = progress.env_steps // task.epoch_steps

                # Train f_phi on D_ENV, then the inner loop on f_phi fills D_MPC: DMD-MPC
                # (MBPO: the policy's rollouts). D_MPC retained or re-initialised: see imagine().
                if learner.model_due():
                    log(learner.model_round(epoch, stop=stop))

                # Update SAC on D_ENV U D_MPC, each batch a real ratio from D_ENV.
                if progress.env_steps >= task.init_random_steps:
                    updates = preset.utd_ratio * data.numel()
                    log(learner.sac_updates(updates, epoch, stop=stop))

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
        save()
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


def prefixed(prefix: str, metrics) -> dict:
    return {f"{prefix}/{k}": v for k, v in metrics.items()}


def log_episodes(log, data) -> None:
    done = data["next", "done"].squeeze(-1)
    if done.any():
        log({"train/return": data["next", "episode_reward"][done].mean()})


if __name__ == "__main__":
    check_run_dir_argument(sys.argv[1:])  # before Hydra makes it
    check_planner_override_keys(sys.argv[1:])  # 0.2's flat planner keys: the new ones named
    main()
