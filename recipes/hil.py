"""Hardware-in-the-loop M-DeMoRL: acting at the robot's rate in one process, learning in this one.

    python recipes/hil.py task=leg2r_link preset=demorl             # spawns the reference server
    python recipes/hil.py task=leg2r_link preset=demorl scale=tiny  # smoke test
    python recipes/hil.py task=leg2r_link task.link.spawn_server=false \\
        task.env_kwargs.host=192.168.0.7 task.env_kwargs.port=5600  # a robot's controller
    python recipes/hil.py ... resume=true                           # continue a stopped run

The acting process (``torchrl_demorl.robots.link.acting.run_acting_loop``) steps
the robot through TorchRL's ``GymEnv`` over the UDP link and appends every real
transition to a memory-mapped log in ``<run_dir>/real_transitions`` as it arrives.
This process reads the log into ``D_ENV``, fits the world model, fills ``D_MPC``
with DMD-MPC rollouts and runs SAC updates, exactly as ``recipes/demorl.py`` (same
factories from ``utils``), and publishes the actor's weights every
``link.weight_sync_seconds``; the acting side picks them up between two steps,
never waiting. A crash of either side loses no transition: ``resume=true``
reopens the log (the acting side appends after it, this side reads it all back)
and the networks' last checkpoint.
"""

from __future__ import annotations

import copy
import functools
import os
import shutil
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from schema import ConfigError, check_config, plain
from torch import multiprocessing as mp
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from utils import (
    CHECKPOINT_FORMAT,
    Progress,
    hydra_record_on_acceptance,
    load_checkpoint,
    make_env,
    make_logger,
    make_mixed_buffer,
    make_model_based,
    make_sac,
    make_sac_update,
    save_checkpoint,
    seed_everything,
)

from torchrl_demorl.data import TRANSITION_KEYS, DiskTransitionReader, make_transition_buffer
from torchrl_demorl.robots.link import start_server_process
from torchrl_demorl.robots.link.acting import SharedPolicyWeights, run_acting_loop

LINK_TASKS = ("leg2r_link",)


def spec_env(cfg: DictConfig, env_kwargs: dict, device: torch.device) -> TransformedEnv:
    """The task's specs without talking to the robot (no reset: a second client would
    take the robot's session from the acting process)."""
    return TransformedEnv(GymEnv(cfg.task.env_id, device=device, **env_kwargs), DoubleToFloat())


class Learner:
    """The learning side of the hil recipe, one round per :meth:`step`.

    A round reads the transitions the acting process logged since the last one
    into ``D_ENV``; runs a model round (fit, then DMD-MPC imagination into
    ``D_MPC``) when ``preset.model_train_every`` new real steps arrived since the
    last one; runs up to ``task.link.updates_per_round`` SAC updates while fewer
    than ``utd_ratio`` per learning step were made; and publishes the actor's
    weights every ``task.link.weight_sync_seconds``.

    Why a time share: the robot does not wait for the learner, so on a slow
    machine a model round is owed again as soon as one ends, and SAC would never
    update. A model round starts only while model rounds have taken at most
    ``task.link.model_time_share`` of the learner's time (the first one always).
    """

    def __init__(
        self,
        cfg: DictConfig,
        *,
        reader,
        real_buffer,
        mb,
        mixed,
        real_ratio,
        sac_update,
        actor,
        weights: SharedPolicyWeights,
        progress: Progress,
        device: torch.device,
        log=None,
    ) -> None:
        self.task, self.link, self.preset = cfg.task, cfg.task.link, cfg.preset
        share = float(self.link.model_time_share)
        if not 0.0 < share < 1.0:
            raise ValueError(f"task.link.model_time_share={share} must lie in (0, 1)")
        self.share = share
        self.reader, self.real_buffer, self.mb = reader, real_buffer, mb
        self.mixed, self.real_ratio, self.sac_update = mixed, real_ratio, sac_update
        self.actor, self.weights, self.progress = actor, weights, progress
        self.device, self.log = device, log or (lambda metrics: None)
        self.timers = progress.timers
        self.returns: list[tuple[int, float]] = []
        self._episode_return = 0.0
        self._last_publish = time.monotonic()
        self.model_rounds = 0

    def owed_updates(self) -> int:
        learning_steps = max(0, self.progress.env_steps - self.task.init_random_steps)
        return self.preset.utd_ratio * learning_steps - self.progress.updates

    def caught_up(self) -> bool:
        """Everything logged is read and every owed SAC update is made."""
        return self.reader.committed <= self.reader.position and self.owed_updates() <= 0

    def _read(self) -> int:
        new = self.reader.read_new()
        if not len(new):
            return 0
        self.real_buffer.extend(new.select(*TRANSITION_KEYS).to(self.device))
        self.progress.env_steps = self.reader.position
        rewards = new["next", "reward"].view(-1).tolist()
        for reward, done in zip(rewards, new["next", "done"].view(-1).tolist()):
            self._episode_return += reward
            if done:
                self.returns.append((self.progress.env_steps, self._episode_return))
                self.log({"train/return": self._episode_return})
                self._episode_return = 0.0
        return len(new)

    def step(self) -> bool:
        """One round; returns whether it did anything."""
        progress, timers, task = self.progress, self.timers, self.task
        worked = self._read() > 0
        learning = progress.env_steps >= task.init_random_steps
        epoch = progress.env_steps // task.epoch_steps
        model_time = timers["model"] + timers["imagine"]
        owes_model = (
            self.mb is not None
            and learning
            and progress.env_steps - progress.last_model_fit >= self.preset.model_train_every
            and (self.model_rounds == 0 or model_time <= self.share * (model_time + timers["sac"]))
        )
        if owes_model:
            t0 = time.perf_counter()
            metrics = self.mb.fit(self.real_buffer)  # f_phi on D_ENV
            timers["model"] += time.perf_counter() - t0
            progress.last_model_fit = progress.env_steps
            t0 = time.perf_counter()
            self.mb.imagine(epoch)  # the inner loop fills D_MPC
            timers["imagine"] += time.perf_counter() - t0
            self.model_rounds += 1
            self.log({"model/holdout_mse": metrics["elite_holdout_mse"]})
            worked = True
        owed = self.owed_updates()
        if learning and owed > 0:
            t0 = time.perf_counter()
            self.mixed.real_ratio = self.real_ratio(epoch)
            for _ in range(min(self.link.updates_per_round, owed)):
                losses = self.sac_update(self.mixed.sample().to(self.device))
                progress.updates += 1
            timers["sac"] += time.perf_counter() - t0
            self.log({f"train/{k}": v for k, v in losses.items()})
            worked = True
        if time.monotonic() - self._last_publish > self.link.weight_sync_seconds:
            self.weights.publish(self.actor)
            self._last_publish = time.monotonic()
        return worked


@hydra.main(config_path="config", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    with hydra_record_on_acceptance():  # a refused start keeps the run dir's .hydra/
        try:  # the schema (recipes/schema.py): every bad value refused before any work
            check_config(cfg, overrides=list(HydraConfig.get().overrides.task))
        except ConfigError as err:
            raise SystemExit(f"error: {err}") from None
        if "link" not in cfg.task:
            raise SystemExit(
                f"error: task={cfg.task.name!r} has no robot link; valid tasks for "
                "recipes/hil.py: " + ", ".join(LINK_TASKS)
            )
        task, link = cfg.task, cfg.task.link
        run_dir = Path(cfg.run_dir)
        log_path = run_dir / "real_transitions"
        ckpt_path = run_dir / "checkpoint.pt"
        resume = (log_path.exists() or ckpt_path.exists()) if cfg.resume == "auto" else cfg.resume
        if (log_path.exists() or ckpt_path.exists()) and not resume:
            if not cfg.overwrite:
                raise SystemExit(
                    f"error: {run_dir} holds a run: pass resume=true to continue it, "
                    "overwrite=true to start over in the same directory, or another run_dir"
                )
            shutil.rmtree(log_path, ignore_errors=True)
            ckpt_path.unlink(missing_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    device = torch.device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)

    server = None
    env_kwargs = dict(task.get("env_kwargs", {}) or {})
    if link.spawn_server:
        server = start_server_process(
            host=env_kwargs.get("host", "127.0.0.1"),
            port=int(env_kwargs.get("port", 0)),
            watchdog=link.watchdog,
            max_torque=link.max_torque,
            idle_exit=max(30.0, 10 * float(env_kwargs.get("timeout", 0.1))),
            seed=cfg.seed,
        )
        env_kwargs["port"] = server.port
        print(f"reference robot server on {server.host}:{server.port}")
    env_kwargs["max_episode_steps"] = task.max_episode_steps
    acting_cfg = OmegaConf.to_container(cfg, resolve=True)
    acting_cfg["task"]["env_kwargs"] = env_kwargs
    acting_cfg = OmegaConf.create(acting_cfg)

    # --- Initialise SAC, model and buffers (the same factories as recipes/demorl.py) ---
    env = spec_env(cfg, env_kwargs, device)
    actor, loss, target_updater, optimizers = make_sac(cfg, env, device)
    sac_update = make_sac_update(loss, target_updater, optimizers, compile=cfg.compile)
    real_buffer = make_transition_buffer(task.buffer_size, device=device)  # D_ENV
    mb = make_model_based(cfg, env, actor, loss, device)
    mixed, real_ratio = make_mixed_buffer(cfg, real_buffer, mb)
    progress = Progress()
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path)
        loss.load_state_dict(ckpt["sac"])
        for name, opt in optimizers.items():
            opt.load_state_dict(ckpt["optimizers"][name])
        if mb is not None:
            mb.load_state_dict(ckpt["model_based"])
        progress = Progress(**ckpt["progress"])
        print(f"resumed networks from {ckpt_path} ({progress.updates} updates)")
    logger = make_logger(cfg, run_dir)

    def log(metrics: dict) -> None:
        if logger is not None:
            for name, value in metrics.items():
                logger.log_scalar(name, float(value), step=progress.env_steps)

    def checkpoint() -> None:
        payload = {
            "format": CHECKPOINT_FORMAT,
            "sac": loss.state_dict(),
            "optimizers": {name: opt.state_dict() for name, opt in optimizers.items()},
            "progress": progress.state_dict(),
            "config": plain(cfg),
            "model_based": mb.state_dict() if mb is not None else None,
        }  # D_ENV is not in it: the transition log on disk is D_ENV's durable copy
        save_checkpoint(ckpt_path, payload)

    # --- The acting process ------------------------------------------------------------
    ctx = mp.get_context("spawn")
    acting_policy = copy.deepcopy(actor).cpu()
    weights = SharedPolicyWeights(acting_policy, context=ctx)
    weights.publish(actor)
    stop, results = ctx.Event(), ctx.Queue()
    acting = ctx.Process(
        target=run_acting_loop,
        args=(functools.partial(make_env, acting_cfg, seed=cfg.seed, device="cpu"), acting_policy),
        kwargs=dict(
            log_path=log_path,
            capacity=link.log_capacity,
            total_steps=task.total_steps,
            random_steps=task.init_random_steps,
            weights=weights,
            stop_event=stop,
            result_queue=results,
            period=link.control_period,
            seed=cfg.seed,
            threads=1,
        ),
        daemon=True,
    )
    acting.start()
    if link.learner_nice:
        # The server and the acting process keep their priority; this one yields to them.
        os.nice(int(link.learner_nice))

    # --- The learner: D_ENV from the log, model, imagination, SAC ------------------------
    learner = Learner(
        cfg,
        reader=DiskTransitionReader(log_path),
        real_buffer=real_buffer,
        mb=mb,
        mixed=mixed,
        real_ratio=real_ratio,
        sac_update=sac_update,
        actor=actor,
        weights=weights,
        progress=progress,
        device=device,
        log=log,
    )
    acting_result = None
    try:
        while True:
            worked = learner.step()
            if not worked:
                if not acting.is_alive() and learner.caught_up():
                    break
                time.sleep(0.005)  # nothing to learn from yet
            if progress.env_steps // task.epoch_steps > progress.epoch:
                progress.epoch = progress.env_steps // task.epoch_steps
                checkpoint()
                log({"train/updates_per_real_step": progress.updates / max(progress.env_steps, 1)})
    finally:
        stop.set()
        try:
            acting_result = results.get(timeout=link.acting_timeout)
        except Exception:
            acting_result = None
        acting.join(timeout=10)
        if acting.is_alive():
            acting.kill()
        if server is not None:
            server_stats = server.stop()
            print(f"robot server counters: {server_stats}")
    checkpoint()
    lines = ["env_steps,train_return"] + [f"{s},{r:.6g}" for s, r in learner.returns]
    (run_dir / "train_returns.csv").write_text("\n".join(lines) + "\n")
    summary = {
        "env_steps": progress.env_steps,
        "updates": progress.updates,
        "episodes": len(learner.returns),
        "acting": {k: v for k, v in (acting_result or {}).items() if k != "traceback"},
    }
    print(f"hil run: {summary}")
    if acting_result and acting_result.get("error"):
        raise RuntimeError(f"the acting process stopped: {acting_result['error']}")
    return summary


if __name__ == "__main__":
    main()
