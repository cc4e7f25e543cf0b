"""The acting side of hardware-in-the-loop training: one process at the robot's rate.

The learner (model fits, DMD-MPC imagination, SAC updates) runs in another
process. The two share only

- the :class:`~torchrl_demorl.data.DiskTransitionLog` the acting side appends
  every real transition to as it arrives (the learner reads it), and
- a :class:`SharedPolicyWeights` staging buffer the learner publishes fresh
  policy weights into, which the acting side picks up between two steps.

So a learner stall (a model fit takes seconds) never stalls the robot, and a
crash of either side loses no transition.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torch import multiprocessing as mp
from torch import nn
from torchrl.envs import EnvBase

from torchrl_demorl.data.persistent import LOG_KEYS, DiskTransitionLog

__all__ = ["SharedPolicyWeights", "period_stats", "run_acting_loop"]


class SharedPolicyWeights:
    """Policy weights published by the learner, picked up by the actor without waiting.

    A copy of the policy's parameters in shared memory (the staging buffer) and a
    version counter used as a sequence lock: :meth:`publish` makes the version
    odd, copies, and makes it even again; :meth:`pull` copies the staging buffer
    to a private scratch copy and keeps it only if the version was even and
    unchanged across the copy, so a policy call always sees one complete set of
    weights. Neither side ever blocks the other.

    Why not TorchRL's ``SharedMemWeightSyncScheme(atomic=True)``: it has the same
    staging-buffer semantics, but applies updates from a background thread in the
    receiving process and acknowledges them through queues; in a real-time loop
    that thread competes for the GIL at arbitrary times and the sender may wait on
    acknowledgements. Here the acting loop checks one integer per step and copies
    (a few tens of microseconds for SAC's actor) only when something is new.

    Args:
        module: the learner's policy (its parameters and buffers are mirrored).

    Keyword Args:
        context: multiprocessing context whose shared ``Value`` holds the version.

    Examples:
        >>> learner, actor = nn.Linear(3, 2), nn.Linear(3, 2)
        >>> weights = SharedPolicyWeights(learner)
        >>> weights.pull(actor)  # version 0: nothing published yet
        False
        >>> _ = learner.weight.data.fill_(1.0)
        >>> weights.publish(learner)
        1
        >>> weights.pull(actor), bool((actor.weight == 1).all()), weights.pull(actor)
        (True, True, False)
    """

    def __init__(self, module: nn.Module, *, context=None) -> None:
        context = context or mp.get_context("spawn")
        self.staging = TensorDict.from_module(module).data.clone().share_memory_()
        self._version = context.Value("q", 0, lock=False)
        self._seen = 0
        self._scratch: TensorDict | None = None

    @property
    def version(self) -> int:
        """Number of publications so far."""
        return self._version.value // 2

    def publish(self, module: nn.Module) -> int:
        """Copy ``module``'s current weights to the staging buffer; returns the new version."""
        start = self._version.value
        self._version.value = start + 1  # odd: a copy is in progress
        self.staging.update_(TensorDict.from_module(module).data)
        self._version.value = start + 2
        return (start + 2) // 2

    def pull(self, module: nn.Module) -> bool:
        """Load the newest complete weights into ``module`` if there are new ones."""
        before = self._version.value
        if before == self._seen or before % 2:
            return False
        if self._scratch is None:
            self._scratch = self.staging.clone()
        self._scratch.update_(self.staging)
        if self._version.value != before:  # overwritten while copying: try next step
            return False
        TensorDict.from_module(module).data.update_(self._scratch)
        self._seen = before
        return True


def period_stats(
    starts: np.ndarray, *, period: float, exclude: np.ndarray | None = None
) -> dict[str, float]:
    """Jitter of a loop from its step start times: ``|interval - period|`` percentiles (ms).

    Args:
        starts: loop-iteration start times, seconds.

    Keyword Args:
        period: the intended period, seconds.
        exclude: per interval (``len(starts) - 1``), ``True`` to leave it out (an
            interval that holds an episode reset is not a control period).

    Examples:
        >>> stats = period_stats(np.array([0.0, 0.002, 0.004, 0.0065]), period=0.002)
        >>> stats["periods"], round(stats["jitter_max_ms"], 3), round(stats["interval_max_ms"], 3)
        (3, 0.5, 2.5)
        >>> period_stats(np.array([0.0, 0.002, 0.5]), period=0.002,
        ...              exclude=np.array([False, True]))["jitter_max_ms"]
        0.0
    """
    intervals = np.diff(np.asarray(starts, dtype=np.float64))
    if exclude is not None:
        intervals = intervals[~np.asarray(exclude, dtype=bool)]
    if intervals.size == 0:
        return {"periods": 0}
    jitter = np.abs(intervals - period) * 1e3
    return {
        "periods": int(intervals.size),
        "interval_mean_ms": float(intervals.mean() * 1e3),
        "interval_max_ms": float(intervals.max() * 1e3),
        "jitter_p50_ms": float(np.percentile(jitter, 50)),
        "jitter_p99_ms": float(np.percentile(jitter, 99)),
        "jitter_max_ms": float(jitter.max()),
        "late_fraction": float((intervals > 1.5 * period).mean()),
    }


def _latency_stats(env) -> dict | None:
    """The robot link's round-trip figures, if ``env`` is (a TorchRL wrapper of) one."""
    base = getattr(getattr(env, "base_env", env), "_env", None)
    stats = getattr(getattr(base, "unwrapped", None), "latency_stats", None)
    return stats() if callable(stats) else None


def run_acting_loop(
    env_factory: Callable[[], EnvBase],
    policy: nn.Module | None,
    *,
    log_path: str | Path,
    capacity: int,
    total_steps: int,
    random_steps: int = 0,
    weights: SharedPolicyWeights | None = None,
    stop_event=None,
    result_queue=None,
    max_seconds: float | None = None,
    period: float = 0.002,
    seed: int = 0,
    threads: int | None = None,
    device: torch.device | str = "cpu",
) -> dict:
    """Act on the robot until ``total_steps`` transitions are logged; every one goes to disk.

    The loop is TorchRL's: ``policy(td)`` then ``env.step_and_maybe_reset(td)``;
    each transition is appended to a :class:`~torchrl_demorl.data.DiskTransitionLog`
    before the next action is chosen. Policy weights are pulled from ``weights``
    between steps. The first ``random_steps`` transitions of the log's life (a
    restarted run counts those already logged) use uniformly random actions.

    Args:
        env_factory: builds the TorchRL env (e.g. ``GymEnv`` over the robot link).
        policy: TensorDict policy writing ``"action"`` (``None``: random actions only).

    Keyword Args:
        log_path: directory of the transition log (reopened if it exists).
        capacity: the log's capacity.
        total_steps: stop once the log holds this many transitions.
        random_steps: log size below which actions are uniformly random.
        weights: where the learner publishes the policy's weights.
        stop_event: a ``multiprocessing.Event`` that ends the loop.
        result_queue: receives the returned dict (or ``{"error": ...}``) when the loop ends.
        max_seconds: wall-clock limit of the loop.
        period: the robot's control period, seconds (for the jitter figures).
        seed: seed of the env and of the random actions.
        threads: torch intra-op threads of this process (None: unchanged); an acting
            process wants 1: a small policy gains nothing from more, and spare
            threads would compete with the learner for the cores.
        device: device of the policy.

    Returns:
        ``steps`` (logged by this call), ``committed`` (the log's total), ``weight_updates``,
        ``episodes``, ``round_trip`` (the link's latency figures, where the env has
        them), the loop's period jitter (:func:`period_stats`, intervals that hold a
        reset left out) and ``error`` (the
        message of the exception that ended the loop, if one did: e.g. the robot link's
        timeout; the transitions before it are on disk).

    Examples:
        >>> import tempfile
        >>> from torchrl.envs import GymEnv
        >>> out = run_acting_loop(
        ...     lambda: GymEnv("Pendulum-v1"), None, log_path=tempfile.mkdtemp(),
        ...     capacity=100, total_steps=20, random_steps=20)
        >>> out["steps"], out["committed"], out["error"]
        (20, 20, None)
    """
    torch.manual_seed(seed)
    if threads is not None:
        torch.set_num_threads(threads)
    log = DiskTransitionLog(log_path, capacity=capacity, keys=LOG_KEYS)
    starts: list[float] = []
    resets: list[bool] = []
    result = {"steps": 0, "committed": log.committed, "weight_updates": 0, "episodes": 0}
    error, env = None, None
    began = time.perf_counter()
    try:  # building and seeding the env talk to the robot too (a reset): errors reported
        env = env_factory()
        env.set_seed(seed)
        td = env.reset()
        while log.committed < total_steps:
            if stop_event is not None and stop_event.is_set():
                break
            now = time.perf_counter()
            if max_seconds is not None and now - began > max_seconds:
                break
            starts.append(now)
            if weights is not None and policy is not None and weights.pull(policy):
                result["weight_updates"] += 1
            if policy is None or log.committed < random_steps:
                td.set("action", env.action_spec.rand())
            else:
                with torch.no_grad():
                    td = policy(td.to(device)).to(env.device)
            td, next_root = env.step_and_maybe_reset(td)
            result["committed"] = log.append(td)
            result["steps"] += 1
            done = bool(td["next", "done"].any())
            result["episodes"] += int(done)
            resets.append(done)  # the interval after this step holds a reset
            td = next_root
    except Exception as err:  # the robot stopped answering, ...: report, keep the log
        error = f"{type(err).__name__}: {err}"
        result["traceback"] = traceback.format_exc()
    finally:
        result["round_trip"] = _latency_stats(env) if env is not None else None
        try:
            if env is not None:
                env.close()
        except Exception:
            pass
    exclude = np.asarray(resets[: max(len(starts) - 1, 0)], dtype=bool)
    result.update(period_stats(np.asarray(starts), period=period, exclude=exclude))
    result["error"] = error
    result["committed"] = log.committed
    if result_queue is not None:
        result_queue.put(result)
    return result
