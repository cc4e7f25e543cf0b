"""A policy's returns in the real env on fixed initial states, all episodes in lockstep."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.validation import check_int


class SeededEvaluator:
    """Returns of a policy in the real env: episode ``i`` resets with seed ``seed + i``.

    Every call plays the same initial states, so an evaluation curve follows the policy,
    not the draw of states (on Pendulum one solved policy scores -143 to -226 on
    different 10-episode draws; ``benchmarks/results/demo_cpu``). All episodes are stepped
    in lockstep: one batched policy call per step for the episodes still running; an
    episode ends at its first ``terminated`` or ``truncated`` (gymnasium's time limit) or
    after ``max_steps``. The policy's random draws (if any) run inside
    ``torch.random.fork_rng``: an evaluation leaves the caller's random stream as it was.

    Why not a TorchRL env: on a 2-core CPU a ``GymEnv`` step with its transforms costs
    about 2 ms of Python for a 20-microsecond Pendulum step (50 episodes: 33 s per
    evaluation, measured), and TorchRL's batched ``GymEnv(num_envs=n)`` runs gymnasium's
    ``AsyncVectorEnv`` (a process per episode) with auto-reset. Here the gymnasium envs are
    stepped directly; observations are cast to float32 (the recipe's ``DoubleToFloat``).

    Args:
        env_id: a registered gymnasium env id.

    Keyword Args:
        episodes: episodes per evaluation.
        max_steps: steps at most per episode.
        seed: reset seed of the first episode.
        env_kwargs: keyword arguments of ``gymnasium.make`` (e.g. the task's ``env_kwargs``).
        device: where the policy's inputs go (its actions come back to the CPU).
        observation_key: the policy's input key.
        action_key: the policy's output key.
        info_keys: entries of the envs' step ``info`` to average per episode in
            :meth:`rollout` (e.g. Leg2R's ``"tracking_error"``); each must be a number in
            every step's ``info``.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> damping = TensorDictModule(
        ...     lambda o: (-0.5 * o[..., 2:]).clamp(-2, 2), in_keys=["observation"],
        ...     out_keys=["action"])
        >>> evaluator = SeededEvaluator("Pendulum-v1", episodes=3, max_steps=20, seed=0)
        >>> returns = evaluator(damping)
        >>> len(returns), returns == evaluator(damping)  # the same states every call
        (3, True)
        >>> round(evaluator.mean(damping), 3) == round(sum(returns) / 3, 3)
        True
        >>> from torchrl_demorl.robots import LEG2R_ID
        >>> leg = SeededEvaluator(LEG2R_ID, episodes=2, max_steps=5, seed=0,
        ...                       info_keys=["tracking_error"])
        >>> report = leg.rollout(TensorDictModule(
        ...     lambda o: o[..., :2] * 0, in_keys=["observation"], out_keys=["action"]))
        >>> sorted(report), len(report["tracking_error"]), report["steps"]
        (['returns', 'steps', 'tracking_error'], 2, [5, 5])
    """

    def __init__(
        self,
        env_id: str,
        *,
        episodes: int,
        max_steps: int,
        seed: int,
        env_kwargs: dict | None = None,
        device: torch.device | str | None = None,
        observation_key="observation",
        action_key="action",
        info_keys: tuple[str, ...] | list[str] = (),
    ) -> None:
        import gymnasium as gym

        episodes = check_int("episodes", episodes, 1)
        self.max_steps = check_int("max_steps", max_steps, 1)
        seed = check_int("seed", seed, 0)
        if not isinstance(env_id, str) or env_id not in gym.registry:
            raise ValueError(
                f"env_id {env_id!r} is not a registered gymnasium env; registered ids include "
                f"{sorted(k for k in gym.registry if '/' not in k)[:12]} ..."
            )
        self.envs = [gym.make(env_id, **dict(env_kwargs or {})) for _ in range(episodes)]
        self.seed = int(seed)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.observation_key, self.action_key = observation_key, action_key
        if isinstance(info_keys, str) or not all(isinstance(k, str) for k in info_keys):
            raise ValueError(f"info_keys must be a list of strings, got {info_keys!r}")
        self.info_keys = tuple(info_keys)

    def __call__(self, policy) -> list[float]:
        """Each episode's undiscounted return under ``policy`` (deterministic exploration)."""
        return self.rollout(policy)["returns"]

    @torch.no_grad()
    def rollout(self, policy) -> dict[str, list]:
        """Every episode under ``policy``: ``returns``, ``steps`` and each of ``info_keys``'
        per-episode mean over its steps (deterministic exploration).
        """
        n = len(self.envs)
        obs = np.stack([env.reset(seed=self.seed + i)[0] for i, env in enumerate(self.envs)])
        returns = np.zeros(n)
        steps = np.zeros(n, dtype=int)
        info_sums = {key: np.zeros(n) for key in self.info_keys}
        alive = np.ones(n, dtype=bool)
        fork = [self.device] if self.device.type == "cuda" else []
        with (
            torch.random.fork_rng(devices=fork),
            set_exploration_type(ExplorationType.DETERMINISTIC),
        ):
            for _ in range(self.max_steps):
                idx = np.flatnonzero(alive)
                observation = torch.as_tensor(obs[idx], dtype=torch.float32, device=self.device)
                td = TensorDict({self.observation_key: observation}, [len(idx)], device=self.device)
                out = policy(td)
                if self.action_key not in out.keys(True):
                    raise KeyError(
                        f"the policy wrote no {self.action_key!r}; it wrote "
                        f"{sorted(map(str, out.keys(True, True)))} (set action_key=...)"
                    )
                actions = out.get(self.action_key).detach().cpu().numpy()
                expected = (len(idx), *self.envs[0].action_space.shape)
                if actions.shape != expected:  # gymnasium would read a part of each action
                    raise ValueError(
                        f"the policy's {self.action_key!r} has shape {actions.shape}, but "
                        f"{len(idx)} observations of {self.envs[0].spec.id} take actions of "
                        f"shape {expected} (the env's action space "
                        f"{tuple(self.envs[0].action_space.shape)} per observation)"
                    )
                for j, i in enumerate(idx):
                    o, r, terminated, truncated, info = self.envs[i].step(actions[j])
                    obs[i] = o
                    returns[i] += float(r)
                    steps[i] += 1
                    for key, sums in info_sums.items():
                        if key not in info:
                            raise KeyError(
                                f"info_keys: the env's step info has no {key!r}; it has "
                                f"{sorted(info)}"
                            )
                        sums[i] += float(info[key])
                    if terminated or truncated:
                        alive[i] = False
                if not alive.any():
                    break
        report = {"returns": [float(r) for r in returns], "steps": steps.tolist()}
        for key, sums in info_sums.items():
            report[key] = (sums / np.maximum(steps, 1)).tolist()
        return report

    def mean(self, policy) -> float:
        """The mean return of :meth:`__call__`."""
        return float(np.mean(self(policy)))

    def close(self) -> None:
        for env in self.envs:
            env.close()
