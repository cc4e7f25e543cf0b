"""The learner both recipes drive: SAC, the model ``f_phi``, ``D_ENV`` and ``D_MPC``.

``recipes/demorl.py`` collects real steps itself; ``recipes/hil.py`` reads them
from the acting process's log. Both build, train and checkpoint the same
objects through :class:`Learner` and open their run directory with
:func:`open_run` (the resume check included), so a rule about either holds for
both recipes.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig
from run_files import (
    CHECKPOINT_FORMAT,
    Progress,
    buffer_state,
    clear_run_dir,
    load_buffer_state,
    load_checkpoint,
    rng_state,
    set_rng_state,
)
from schema import config_differences, migrate_config, plain
from tensordict import TensorDict
from torchrl import timeit
from utils import (
    make_diagnostics_replays,
    make_mixed_buffer,
    make_model_based,
    make_sac,
    make_sac_update,
)

from torchrl_demorl.data import TRANSITION_KEYS, make_transition_buffer
from torchrl_demorl.evaluation import (
    critic_overestimation,
    label_errors,
    newest_transitions,
    reuse_statistics,
)
from torchrl_demorl.models import check_finite

#: ``label_errors``' and ``critic_overestimation``'s results logged as ``data/label_*``,
#: ``data/critic_*`` (``diagnostics=true``).
LABEL_LOGS = ("reward_bias", "reward_bias_stderr", "reward_mae", "next_observation_rmse")
LABEL_LOGS += ("terminated_mismatch",)
CRITIC_LOGS = ("q", "soft_return", "overestimation", "overestimation_stderr")
_CHUNK = 1 << 16


def _terminations(buffer) -> TensorDict:
    """``("next", "terminated")`` of every stored row, read in chunks (not the whole content)."""
    key = ("next", "terminated")
    parts = [buffer[i : i + _CHUNK].get(key) for i in range(0, len(buffer), _CHUNK)]
    if not parts:
        return TensorDict({}, [0])
    terminated = torch.cat(parts)
    return TensorDict({key: terminated}, [terminated.shape[0]])


#: The stages timed with ``timeit`` (seconds, kept across resumes in the checkpoint).
STAGES = ("env", "model", "imagine", "sac")


class Learner:
    """SAC, the world model and its inner loop, ``D_ENV`` and ``D_MPC`` of one run.

    Args:
        cfg: the recipe's (checked) config.
        env: the real env (its specs size the networks).
        device: where the networks and buffers live.
    """

    def __init__(self, cfg: DictConfig, env, device: torch.device) -> None:
        self.cfg, self.device, self.preset = cfg, device, cfg.preset
        self.actor, self.loss, target_updater, self.optimizers = make_sac(cfg, env, device)
        self.sac_update = make_sac_update(
            self.loss,
            target_updater,
            self.optimizers,
            compile=cfg.compile,
            planned_action_weight=cfg.preset.planned_action_weight,
        )
        self.d_env = make_transition_buffer(cfg.task.buffer_size, device=device)
        # f_phi, its trainer, the inner loop (DMD-MPC or the policy's rollouts) and D_MPC
        self.model_based = make_model_based(cfg, env, self.actor, self.loss, device, self.d_env)
        # SAC's batches: D_ENV U D_MPC, a share real_ratio(epoch) from D_ENV
        self.sac_batches, self.real_ratio = make_mixed_buffer(cfg, self.d_env, self.model_based)
        # diagnostics=true: the real simulator for data/label_* and data/critic_* (or None)
        self.diagnostics = make_diagnostics_replays(cfg)
        self.progress = Progress()
        self._timer_offsets = dict(self.progress.timers)
        timeit.erase()

    # --- the two steps of a round ----------------------------------------------------------

    def model_due(self) -> bool:
        """Whether a model round is owed (every ``preset.model_train_every`` real steps)."""
        progress = self.progress
        return (
            self.model_based is not None
            and progress.env_steps >= self.cfg.task.init_random_steps
            and progress.env_steps - progress.last_model_fit >= self.preset.model_train_every
        )

    def model_round(self, epoch: int, *, stop=None) -> dict:
        """Fit ``f_phi`` on ``D_ENV``, then the inner loop fills ``D_MPC``; the metrics to log.

        ``stop`` (e.g. :class:`StopOnSignal`): a stop requested during the fit ends it after
        that epoch and skips the inner loop, so SIGTERM does not wait for the whole round;
        the round stays owed (a resumed run fits again).
        """
        with timeit("model"):
            fit = self.model_based.fit(stop=None if stop is None else lambda: stop.requested)
        if fit["stopped_by"] == "stop":
            return {}
        with timeit("imagine"):
            d_mpc = self.model_based.imagine(epoch)
        self.progress.last_model_fit = self.progress.env_steps
        return {**model_metrics(fit, self.model_based, len(d_mpc)), **self.data_metrics(epoch)}

    def data_metrics(self, epoch: int) -> dict:
        """``data/...`` of the round just imagined (issue 18; ``evaluation.data_quality``).

        Every round: how often SAC will draw each transition of ``D_ENV`` and ``D_MPC``
        before the next round (its updates x each buffer's rows of a batch / its size),
        and ``D_MPC``'s terminal share (its stored ``next/terminated``); the updates of a
        round are ``utd_ratio x model_train_every`` (``recipes/hil.py`` may space its model
        rounds further apart: then it is a lower bound). With
        ``diagnostics=true`` (a task whose simulator state can be set): the stored labels
        of ``diagnostics_states`` of the round's newest imagined transitions against the
        simulator at the same ``(s, a)``, and the critic's ``Q(s, pi(s))`` minus the
        policy's soft Monte-Carlo return from as many real states of ``D_ENV``. The same
        keys every round (``nan`` where a round has nothing to measure). Measurement only:
        the subsamples are evenly spaced (no random draw) and the policy's samples run
        inside ``torch.random.fork_rng``, so the run is the same with and without it.
        """
        d_mpc, preset = self.model_based.d_mpc, self.preset
        self.sac_batches.real_ratio = self.real_ratio(epoch)  # the coming updates' split
        reuse = reuse_statistics(
            len(self.d_env),
            _terminations(d_mpc),
            updates=preset.utd_ratio * preset.model_train_every,
            split=self.sac_batches.split(),
        )
        metrics = {
            "data/real_draws_per_transition": reuse["real_draws_per_transition"],
            "data/imagined_draws_per_transition": reuse["imagined_draws_per_transition"],
            "data/terminal_share": reuse["terminal_share"],
        }
        if self.diagnostics is None:
            return metrics
        label_replay, value_replay = self.diagnostics
        count = self.cfg.diagnostics_states
        added = int(self.model_based.last_stats.get("transitions", 0))
        labels = dict.fromkeys(LABEL_LOGS, float("nan"))
        device = self.device
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            if added and len(d_mpc):
                newest = newest_transitions(d_mpc, min(added, len(d_mpc)), count=count)
                labels.update(label_errors(newest, label_replay))
            states = newest_transitions(self.d_env, len(self.d_env), count=count)
            critic = critic_overestimation(self.loss, states["observation"], value_replay)
        metrics.update({f"data/label_{k}": labels[k] for k in LABEL_LOGS})
        metrics.update({f"data/critic_{k}": critic[k] for k in CRITIC_LOGS})
        return metrics

    def sac_updates(self, updates: int, epoch: int, *, stop=None) -> dict:
        """``updates`` SAC steps on ``D_ENV U D_MPC`` (fewer if ``stop.requested``); losses."""
        self.sac_batches.real_ratio = self.real_ratio(epoch)
        with timeit("sac"):
            for _ in range(updates):
                losses = self.sac_update(self.sac_batches.sample().to(self.device))
                self.progress.updates += 1
                if stop is not None and stop.requested:  # finish this update, then stop
                    break
        check_finite("SAC's losses and weights", {**losses, **dict(self.loss.named_parameters())})
        return {f"train/{k}": v for k, v in losses.items()}

    def add_real(self, data, *, env_steps: int | None = None) -> None:
        """Real transitions into ``D_ENV`` (refused if not finite).

        ``env_steps``: the real-step count after them, where it is not the stored one plus
        these (``recipes/hil.py`` reads its whole log back on a resume).
        """
        check_finite("the real transitions (env output)", dict(data.items(True, True)))
        self.d_env.extend(data.select(*TRANSITION_KEYS).to(self.device))
        self.progress.env_steps = (
            env_steps if env_steps is not None else (self.progress.env_steps + data.numel())
        )

    # --- timing and checkpoints ------------------------------------------------------------

    def timers(self) -> dict:
        """Seconds per stage: the checkpoint's, plus this process's (``timeit``)."""
        now = timeit.todict(percall=False)
        return {k: self._timer_offsets.get(k, 0.0) + now.get(k, 0.0) for k in STAGES}

    def state_dict(self, *, d_env: bool = True) -> dict:
        """The one checkpoint payload (``d_env=False``: ``D_ENV`` has a durable copy elsewhere)."""
        self.progress.timers = self.timers()
        return {
            "format": CHECKPOINT_FORMAT,
            "config": plain(self.cfg),
            "sac": self.loss.state_dict(),
            "optimizers": {name: opt.state_dict() for name, opt in self.optimizers.items()},
            "real_buffer": buffer_state(self.d_env) if d_env else None,  # D_ENV (format 2 key)
            "model_based": self.model_based.state_dict() if self.model_based else None,
            "progress": self.progress.state_dict(),
            "rng": rng_state(),
        }

    def load_state_dict(self, ckpt: dict) -> None:
        self.loss.load_state_dict(ckpt["sac"])
        for name, opt in self.optimizers.items():
            opt.load_state_dict(ckpt["optimizers"][name])
        if ckpt.get("real_buffer") is not None:
            load_buffer_state(self.d_env, ckpt["real_buffer"])
        if self.model_based is not None:
            self.model_based.load_state_dict(ckpt["model_based"])
        self.progress = Progress(**ckpt["progress"])
        if ckpt.get("rng") is not None:
            set_rng_state(ckpt["rng"])
        self._timer_offsets = dict(self.progress.timers)
        timeit.erase()


def open_run(cfg: DictConfig, run_dir: Path, *, also_held: tuple[Path, ...] = ()) -> dict | None:
    """Start, resume or overwrite ``run_dir``; the checkpoint to resume from, checked.

    A run dir holds a run when it has a checkpoint (or one of ``also_held``:
    ``recipes/hil.py``'s transition log). A checkpoint is resumed only with the
    config it was written with, but for budget keys (``schema.BUDGET_KEYS``,
    printed when they change): any other difference (task, preset values, seed,
    networks, model) is refused with the list of differing keys.

    Raises:
        SystemExit: one line saying why the run cannot start, and how to proceed.
    """
    ckpt_path = run_dir / "checkpoint.pt"
    held = ckpt_path.exists() or any(path.exists() for path in also_held)
    # "auto" (for sweeps rerun after a stop): continue where a run exists, else start.
    resume = held if cfg.resume == "auto" else bool(cfg.resume)
    if cfg.overwrite:  # (resume with overwrite is refused by the schema)
        clear_run_dir(run_dir, also=also_held)  # fresh logs, no old rows
        return None
    if held and not resume:
        raise SystemExit(
            f"error: {ckpt_path if ckpt_path.exists() else run_dir} holds a run: pass "
            "resume=true to continue that run, overwrite=true to start over in the same "
            "directory, or another run_dir"
        )
    if not resume or (also_held and not ckpt_path.exists() and held):
        return None  # a fresh start, or a log without networks yet: read it back, fresh nets
    try:
        ckpt = load_checkpoint(ckpt_path)
    except (FileNotFoundError, RuntimeError) as err:
        raise SystemExit(f"error: {err}") from None
    # a run written before a key existed: the key's old behaviour, where it is asked for now
    ckpt["config"], migrated = migrate_config(ckpt["config"], plain(cfg))
    if migrated:
        print(
            f"resuming a run written before {len(migrated)} keys; taken as what it did without "
            "them (recorded in the next checkpoint): " + ", ".join(migrated)
        )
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


def model_metrics(fit: dict, model_based, d_mpc_size: int) -> dict:
    if fit["stopped_by"] == "max_seconds":
        print(f"world-model fit stopped by model.max_seconds after {fit['epochs']} epochs")
    stats = model_based.last_stats
    gap = {}  # true_gain=true: the model's promise over the simulator's (issue 18 target <= 0.1)
    if "predicted_gain" in stats and "true_gain" in stats:
        gap = {"planner/predicted_minus_true_gain": stats["predicted_gain"] - stats["true_gain"]}
    return {
        "model/holdout_mse": fit["elite_holdout_mse"],
        "model/holdout_nll": sum(fit["holdout_nll"]) / len(fit["holdout_nll"]),
        "model/epochs": fit["epochs"],
        "planner/horizon": model_based.horizon,
        "planner/d_mpc_size": d_mpc_size,
        **{f"planner/{k}": v for k, v in stats.items() if k != "d_mpc_size"},
        **gap,
    }
