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
with DMD-MPC rollouts and runs SAC updates, exactly as ``recipes/demorl.py`` (the
same ``recipes/learner.py``: ``Learner`` and ``open_run``), and publishes the actor's weights every
``link.weight_sync_seconds``; the acting side picks them up between two steps,
never waiting. A crash of either side loses no transition: ``resume=true``
reopens the log (the acting side appends after it, this side reads it all back)
and the networks' last checkpoint, refusing a run-shaping config change as
``recipes/demorl.py`` does; the logger continues where the checkpoint left it. SIGINT or
SIGTERM (``StopOnSignal``, as ``recipes/demorl.py``) ends the current round, stops the acting
side and saves: ``resume=true`` continues.
"""

from __future__ import annotations

import copy
import functools
import json
import os
import queue
import sys
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from learner import Learner, open_run
from omegaconf import DictConfig, OmegaConf
from run_files import (
    check_run_dir_argument,
    hydra_record_on_acceptance,
    logger_state,
    make_logger,
    purge_tensorboard_after,
    resumed_logger_state,
    save_checkpoint,
    truncate_logs,
)
from schema import ConfigError, check_config
from torch import multiprocessing as mp
from torchrl.checkpoint import StopOnSignal
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from utils import make_env, seed_everything

from torchrl_demorl.data import DiskTransitionReader, TransitionsLostError
from torchrl_demorl.models import NonFiniteError
from torchrl_demorl.robots.link import link_task_kwargs, resolve_host, start_server_process
from torchrl_demorl.robots.link.acting import SharedPolicyWeights, run_acting_loop
from torchrl_demorl.robots.registration import LINK_SERVER_TASKS

LINK_TASKS = ("leg2r_link",)


def spec_env(cfg: DictConfig, env_kwargs: dict, device: torch.device) -> TransformedEnv:
    """The task's specs without talking to the robot (no reset: a second client would
    take the robot's session from the acting process)."""
    return TransformedEnv(GymEnv(cfg.task.env_id, device=device, **env_kwargs), DoubleToFloat())


class LinkRounds:
    """The learning side of the hil recipe, one round per :meth:`step`, on a :class:`Learner`.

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
        self, cfg: DictConfig, learner: Learner, *, reader, weights, log, stop=None
    ) -> None:
        self.task, self.link, self.preset = cfg.task, cfg.task.link, cfg.preset
        self.learner, self.reader, self.weights, self.log = learner, reader, weights, log
        self.stop = stop  # a StopOnSignal: a requested stop ends the round's fit and updates
        self.returns: list[tuple[int, float]] = []
        self._episode_return = 0.0
        self._last_publish = time.monotonic()
        self.model_rounds = 0

    def owed_updates(self) -> int:
        progress = self.learner.progress
        learning_steps = max(0, progress.env_steps - self.task.init_random_steps)
        return self.preset.utd_ratio * learning_steps - progress.updates

    def caught_up(self) -> bool:
        """Everything logged is read and every owed SAC update is made."""
        return self.reader.committed <= self.reader.position and self.owed_updates() <= 0

    def _read(self) -> int:
        new = self.reader.read_new()
        if not len(new):
            return 0
        self.learner.add_real(new, env_steps=self.reader.position)  # the whole log, on resume
        rewards = new["next", "reward"].view(-1).tolist()
        for reward, done in zip(rewards, new["next", "done"].view(-1).tolist()):
            self._episode_return += reward
            if done:
                self.returns.append((self.learner.progress.env_steps, self._episode_return))
                self.log({"train/return": self._episode_return})
                self._episode_return = 0.0
        return len(new)

    def step(self) -> bool:
        """One round; returns whether it did anything."""
        learner, task = self.learner, self.task
        worked = self._read() > 0
        epoch = learner.progress.env_steps // task.epoch_steps
        timers = learner.timers()
        model_time = timers["model"] + timers["imagine"]
        within_share = model_time <= self.link.model_time_share * (model_time + timers["sac"])
        if learner.model_due() and (self.model_rounds == 0 or within_share):
            self.log(learner.model_round(epoch, stop=self.stop))
            self.model_rounds += 1
            worked = True
        owed = self.owed_updates()
        if learner.progress.env_steps >= task.init_random_steps and owed > 0:
            updates = min(self.link.updates_per_round, owed)
            self.log(learner.sac_updates(updates, epoch, stop=self.stop))
            worked = True
        if time.monotonic() - self._last_publish > self.link.weight_sync_seconds:
            self.weights.publish(learner.actor)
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
        host = (task.get("env_kwargs") or {}).get("host", "127.0.0.1")
        try:  # a name that does not resolve: refused here, not as the client's socket error
            resolve_host(host)
        except ValueError as err:
            raise SystemExit(f"error: task.env_kwargs.host={host!r}: {err}") from None
        run_dir = Path(cfg.run_dir)
        log_path = run_dir / "real_transitions"  # D_ENV's durable copy: a run too
        ckpt_path = run_dir / "checkpoint.pt"
        ckpt = open_run(cfg, run_dir, also_held=(log_path,))  # config checked on resume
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
            **reference_server_kwargs(task.env_id, env_kwargs),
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

    # --- Initialise SAC, model and buffers (the same Learner as recipes/demorl.py) ------
    env = spec_env(cfg, env_kwargs, device)
    learner = Learner(cfg, env, device)
    if ckpt is not None:
        learner.load_state_dict(ckpt)
        dropped = truncate_logs(run_dir, learner.progress.env_steps)
        print(
            f"resumed networks from {ckpt_path} ({learner.progress.updates} updates)"
            + (f" ({dropped} log rows after it dropped)" if dropped else "")
        )
    progress = learner.progress
    logger = make_logger(cfg, run_dir, resumed_logger_state(cfg, ckpt, run_dir))
    if ckpt is not None and cfg.logger.backend == "tensorboard":
        purge_tensorboard_after(logger, progress.env_steps)

    def log(metrics: dict) -> None:
        if logger is not None:
            for name, value in metrics.items():
                logger.log_scalar(name, float(value), step=progress.env_steps)

    def checkpoint() -> None:  # D_ENV is not in it: the transition log is its durable copy
        save_checkpoint(
            ckpt_path, {**learner.state_dict(d_env=False), "logger": logger_state(logger)}
        )

    # --- The acting process ------------------------------------------------------------
    ctx = mp.get_context("spawn")
    acting_policy = copy.deepcopy(learner.actor).cpu()
    weights = SharedPolicyWeights(acting_policy, context=ctx)
    weights.publish(learner.actor)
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
    signals = StopOnSignal()  # SIGINT/SIGTERM: finish the current round, save, exit
    reader = DiskTransitionReader(log_path)
    rounds = LinkRounds(cfg, learner, reader=reader, weights=weights, log=log, stop=signals)
    acting_result = None
    at_acting_end = None  # the learner's progress when the robot's last step was logged
    try:
        with signals:
            while not signals.requested:
                if at_acting_end is None and not acting.is_alive():
                    at_acting_end = {"env_steps": progress.env_steps, "updates": progress.updates}
                worked = rounds.step()
                if not worked:
                    if not acting.is_alive() and rounds.caught_up():
                        break
                    time.sleep(0.005)  # nothing to learn from yet
                if progress.env_steps // task.epoch_steps > progress.epoch:
                    progress.epoch = progress.env_steps // task.epoch_steps
                    checkpoint()
                    per_step = progress.updates / max(progress.env_steps, 1)
                    log({"train/updates_per_real_step": per_step})
    except NonFiniteError as err:
        raise SystemExit(
            f"error: {err} at {progress.env_steps} env steps; stopping. The last good "
            f"checkpoint is intact ({ckpt_path}); lower a learning rate, then resume=true"
        ) from None
    except TransitionsLostError as err:  # refused by the schema; a log reused elsewhere
        raise SystemExit(f"error: {err}") from None
    finally:
        stop.set()
        acting_result = wait_for_acting(acting, results, timeout=link.acting_timeout)
        acting.join(timeout=10)
        if acting.is_alive():
            acting.kill()
        server_stats = None
        if server is not None:
            server_stats = server.stop()
            print(f"robot server counters: {server_stats}")
    checkpoint()
    lines = ["env_steps,train_return"] + [f"{s},{r:.6g}" for s, r in rounds.returns]
    (run_dir / "train_returns.csv").write_text("\n".join(lines) + "\n")
    summary = {
        "env_steps": progress.env_steps,
        "updates": progress.updates,
        "episodes": len(rounds.returns),
        "train_returns": [round(r, 2) for _, r in rounds.returns],
        "at_acting_end": at_acting_end,
        "link": link_report(acting_result, server_stats, period=link.control_period),
        "acting": {k: v for k, v in (acting_result or {}).items() if k != "traceback"},
    }
    (run_dir / "hil_summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"hil run: {summary}")
    if signals.requested:  # the acting side stopped too (an interrupt may have ended it)
        print(
            f"stopped by {signals.signal_name} at {progress.env_steps} env steps; saved "
            f"{ckpt_path}; resume=true continues"
        )
        return summary
    if acting_result is None:
        raise SystemExit(
            f"error: the acting process sent no result within task.link.acting_timeout="
            f"{link.acting_timeout} s; the transitions it logged are in {log_path}"
        )
    if acting_result.get("error"):
        raise SystemExit(
            f"error: the acting process stopped after {progress.env_steps} logged env steps "
            f"(of task.total_steps={task.total_steps}): {acting_result['error']}; the logged "
            f"transitions and the checkpoint are kept: fix the link, then resume=true"
        )
    return summary


def reference_server_kwargs(env_id: str, env_kwargs: dict) -> dict:
    """The spawned reference server's model and staleness bound for the link task ``env_id``.

    The server simulates the task the client's id names (``registration.LINK_SERVER_TASKS``:
    ``Leg2RLink-v1`` -> Leg2R-v1's model, a state every 5 ticks of its 500 Hz loop), so the
    two sides cannot disagree on the observation; both sides drop packets older than the
    same bound (the client's ``max_age``: ``task.env_kwargs.max_age`` or the id's default).
    The watchdog and the torque clamp are ``task.link``'s (the caller's).
    """
    if env_id not in LINK_SERVER_TASKS:
        raise SystemExit(
            f"error: task.env_id={env_id!r} has no reference robot server; valid ids with "
            f"task.link.spawn_server=true: {', '.join(LINK_SERVER_TASKS)}"
        )
    import gymnasium as gym

    out = link_task_kwargs(LINK_SERVER_TASKS[env_id])
    out.pop("watchdog")
    default_age = gym.spec(env_id).kwargs.get("max_age", out["max_age"])
    out["max_age"] = float(env_kwargs.get("max_age") or default_age)
    return out


def link_report(acting: dict | None, server: dict | None, *, period: float) -> dict:
    """The link's figures of a run: the control rate the acting side held, late and dropped
    packets, from the acting process's result and the reference server's counters.

    ``rate_hz``: steps per second over the acting loop's intervals (resets left out), against
    ``target_hz`` (``1 / task.link.control_period``); ``late_fraction``: intervals longer than
    1.5 periods; ``late_commands``: commands the robot applied after their window's first
    tick; ``missed_windows``: policy periods with no command; ``resent``: commands sent again
    (unanswered within ``resend_every``); ``dropped_by_robot`` / ``dropped_by_client``:
    packets each side's filter rejected (stale, malformed, duplicate, ...), per reason in
    ``*_by``; ``server_overruns``: torque-loop ticks later than one tick (of ``server_ticks``).

    Examples:
        >>> acting = {"interval_mean_ms": 10.5, "late_fraction": 0.01, "jitter_p99_ms": 4.0,
        ...           "round_trip": {"p50_ms": 9.0, "p99_ms": 18.0, "resent": 2,
        ...                          "late_commands": 40, "dropped": 0, "dropped_by": {}}}
        >>> server = {"accepted": 1000, "stale": 3, "late_commands": 41, "missed_windows": 5,
        ...           "overruns": 7, "watchdog_trips": 0}
        >>> r = link_report(acting, server, period=0.01)
        >>> round(r["rate_hz"], 1), r["dropped_by_robot"], r["late_commands"]
        (95.2, 3, 41)
    """
    from torchrl_demorl.robots.link.protocol import PacketFilter

    acting, server = acting or {}, server or {}
    trip = acting.get("round_trip") or {}
    mean_ms = acting.get("interval_mean_ms")
    robot_by = {k: server[k] for k in PacketFilter.REASONS[1:] if server.get(k)}
    return {
        "target_hz": 1.0 / period,
        "rate_hz": 1e3 / mean_ms if mean_ms else None,
        "late_fraction": acting.get("late_fraction"),
        "jitter_p99_ms": acting.get("jitter_p99_ms"),
        "round_trip_p50_ms": trip.get("p50_ms"),
        "round_trip_p99_ms": trip.get("p99_ms"),
        "late_commands": server.get("late_commands", trip.get("late_commands")),
        "missed_windows": server.get("missed_windows"),
        "resent": trip.get("resent"),
        "dropped_by_robot": int(sum(robot_by.values())) if server else None,
        "dropped_by_robot_by": robot_by,
        "dropped_by_client": trip.get("dropped"),
        "dropped_by_client_by": trip.get("dropped_by"),
        "server_overruns": server.get("overruns"),
        "server_ticks": server.get("ticks"),
        "watchdog_trips": server.get("watchdog_trips"),
    }


def wait_for_acting(acting, results, *, timeout: float) -> dict | None:
    """The acting process's result; ``{"error": ...}`` as soon as it died without one, or
    ``None`` after ``timeout`` seconds of a process still running without one."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return results.get(timeout=0.2)
        except queue.Empty:
            pass
        if not acting.is_alive():
            try:  # its last put may still be in the pipe
                return results.get(timeout=1.0)
            except queue.Empty:
                return {
                    "error": f"the acting process exited with code {acting.exitcode} "
                    "without a result (its traceback is above)"
                }
        if time.monotonic() > deadline:
            return None


if __name__ == "__main__":
    check_run_dir_argument(sys.argv[1:])  # before Hydra makes it
    main()
