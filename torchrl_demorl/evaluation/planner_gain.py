"""The planner's true gain: its sequences and the policy's, replayed in the real simulator.

A planner on a learned model is judged by what its action sequences earn in
the real system, not by its score on the model. For simulated tasks whose
state can be set from an observation, :class:`SimulatorReplay` starts the
real simulator at the start states of a planning round and replays, from
each, the plan (open loop, or around the policy, as the planner executes it)
and the policy's own closed-loop actions; :func:`true_gain_of_round` turns
the two into the true gain per start state, beside the model's prediction of
it.

Supported ids (:data:`SIMULATOR_STATE_FROM_OBSERVATION`): gymnasium's
``HalfCheetah``, ``Hopper``, ``Walker2d``, ``Ant``, ``Humanoid``,
``InvertedPendulum``, ``InvertedDoublePendulum`` (v4 and v5) and
``Pendulum-v1``. The observation misses what the reward does not need (the
torso's ``x``, ``y``: set to 0) and, for ``Hopper``/``Walker2d``/
``InvertedDoublePendulum``, velocities beyond the observation's clip at
``+-10`` (restored at the clip value; :attr:`SimulatorReplay.last_reconstruction_error`
reports the largest mismatch of the rebuilt observation).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_demorl._utils import check_choice
from torchrl_demorl.validation import check_finite, check_int, check_keys, check_range

# the per-state gains every summary reads (the tail and score gains are optional)
_PER_STATE_KEYS = (
    "true_gain",
    "predicted_gain",
    "true_data_gain",
    "true_policy_return",
    "true_plan_return",
    "used_plan",
)

__all__ = [
    "SIMULATOR_STATE_FROM_OBSERVATION",
    "SimulatorReplay",
    "gain_summary",
    "measure_planner_gain",
    "true_gain_of_round",
]

StateFromObservation = Callable[[np.ndarray, int, int], tuple[np.ndarray, np.ndarray]]


def _positions_then_velocities(skip: int) -> StateFromObservation:
    """Observation ``[qpos[skip:], qvel, ...]`` (gymnasium's locomotion tasks)."""

    def state(obs: np.ndarray, nq: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
        qpos = np.zeros(nq)
        qpos[skip:] = obs[: nq - skip]
        qvel = np.asarray(obs[nq - skip : nq - skip + nv], dtype=np.float64)
        return qpos, qvel.copy()

    return state


def _inverted_double_pendulum(obs: np.ndarray, nq: int, nv: int):
    """``[x, sin(th1), sin(th2), cos(th1), cos(th2), qvel (3), constraint force]``."""
    qpos = np.array([obs[0], math.atan2(obs[1], obs[3]), math.atan2(obs[2], obs[4])])
    return qpos, np.asarray(obs[5:8], dtype=np.float64).copy()


#: An env that rebuilds its own physics state: ``env.state_from_observation(obs) -> (qpos,
#: qvel, time)`` and ``env.set_state(qpos, qvel, time=)`` (the robot tasks: Leg2R's path
#: clock is part of its state).
FROM_ENV = "env.state_from_observation"

SIMULATOR_STATE_FROM_OBSERVATION: dict[str, StateFromObservation | str | None] = {
    **{f"HalfCheetah-v{v}": _positions_then_velocities(1) for v in (4, 5)},
    **{f"Hopper-v{v}": _positions_then_velocities(1) for v in (4, 5)},
    **{f"Walker2d-v{v}": _positions_then_velocities(1) for v in (4, 5)},
    **{f"Ant-v{v}": _positions_then_velocities(2) for v in (4, 5)},
    **{f"Humanoid-v{v}": _positions_then_velocities(2) for v in (4, 5)},
    **{f"InvertedPendulum-v{v}": _positions_then_velocities(0) for v in (4, 5)},
    **{f"InvertedDoublePendulum-v{v}": _inverted_double_pendulum for v in (4, 5)},
    "Pendulum-v1": None,  # classic control: the state is (theta, thetadot), set directly
    **{f"torchrl_demorl/Leg2R-v{v}": FROM_ENV for v in (0, 1)},
}


class ReplayResult(NamedTuple):
    """What :meth:`SimulatorReplay.returns` gives back, per start state."""

    returns: torch.Tensor
    steps: torch.Tensor
    final_observation: torch.Tensor
    terminated: torch.Tensor


class SimulatorReplay:
    """Runs action rules from given observations in a real gymnasium simulator.

    One simulator serves every start state: the physics state of each
    trajectory is saved after its step and restored before the next
    (``mujoco.mj_getState``/``mj_setState`` with ``mjSTATE_FULLPHYSICS``), so
    ``N`` start states advance in lockstep and the action rule is called once
    per step on all of them (a batched policy call). Rewards are discounted
    by ``gamma`` and stop at the simulator's own termination (the step that
    terminates still counts); time limits do not apply (the unwrapped env).

    Args:
        env_id: a key of :data:`SIMULATOR_STATE_FROM_OBSERVATION`.

    Keyword Args:
        gamma: discount of the returns.
        seed: seed of the simulator's reset (the start state is then overwritten).
        env_kwargs: extra ``gymnasium.make`` arguments (e.g. the task's reward weights);
            the observation layout must stay the default one.

    Examples:
        >>> import torch
        >>> replay = SimulatorReplay("Pendulum-v1", gamma=1.0)
        >>> obs = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # upright, horizontal
        >>> returns, steps, final, terminated = replay.returns(
        ...     obs, lambda x, h: torch.zeros(2, 1), horizon=3)
        >>> returns.shape, steps.tolist(), bool(returns[0] > returns[1]), final.shape
        (torch.Size([2]), [3, 3], True, torch.Size([2, 3]))
    """

    def __init__(
        self,
        env_id: str,
        *,
        gamma: float = 0.99,
        seed: int = 0,
        env_kwargs: dict | None = None,
    ) -> None:
        check_choice("simulator id", env_id, SIMULATOR_STATE_FROM_OBSERVATION)
        check_range("gamma", gamma, 0, 1, open_low=True)
        check_int("seed", seed, 0)  # gymnasium's own message names no argument
        import gymnasium as gym  # the simulators are optional at import time

        if env_id.startswith("torchrl_demorl/"):
            import torchrl_demorl.robots  # noqa: F401  (registers the robot tasks)

        self.env_id = env_id
        self.gamma = float(gamma)
        self.env = gym.make(env_id, **(env_kwargs or {})).unwrapped
        self.env.reset(seed=seed)
        self._state_from_obs = SIMULATOR_STATE_FROM_OBSERVATION[env_id]
        self._mujoco = self._state_from_obs is not None
        self.last_reconstruction_error = 0.0
        if self._mujoco:
            import mujoco

            self._mj = mujoco
            self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
            self._state_size = mujoco.mj_stateSize(self.env.model, self._spec)

    @staticmethod
    def supports(env_id: str | None) -> bool:
        """Whether ``env_id``'s simulator state can be set from an observation.

        Examples:
            >>> SimulatorReplay.supports("Hopper-v5"), SimulatorReplay.supports("Leg2R-v0")
            (True, False)
            >>> SimulatorReplay.supports("torchrl_demorl/Leg2R-v1")
            True
        """
        return env_id in SIMULATOR_STATE_FROM_OBSERVATION

    # -- one trajectory's physics state --------------------------------------------------
    def _set_from_observation(self, obs: np.ndarray) -> np.ndarray:
        env = self.env
        if not self._mujoco:
            env.state = np.array([math.atan2(obs[1], obs[0]), obs[2]], dtype=np.float64)
            return env.state.copy()
        if self._state_from_obs == FROM_ENV:
            qpos, qvel, time = env.state_from_observation(obs)
            env.set_state(qpos, qvel, time=time)
        else:
            qpos, qvel = self._state_from_obs(obs, env.model.nq, env.model.nv)
            env.set_state(qpos, qvel)
        rebuilt = env._get_obs()
        n = min(rebuilt.shape[0], obs.shape[0])
        self._error = max(self._error, float(np.abs(rebuilt[:n] - obs[:n]).max()))
        return self._save()

    def _save(self) -> np.ndarray:
        state = np.empty(self._state_size)
        self._mj.mj_getState(self.env.model, self.env.data, state, self._spec)
        return state

    def _restore(self, state: np.ndarray) -> None:
        if not self._mujoco:
            self.env.state = state.copy()
            return
        self._mj.mj_setState(self.env.model, self.env.data, state, self._spec)
        self._mj.mj_forward(self.env.model, self.env.data)

    def returns(
        self,
        observations: torch.Tensor,
        action_fn: Callable[[torch.Tensor, int], torch.Tensor],
        *,
        horizon: int,
    ) -> ReplayResult:
        """Discounted ``horizon``-step true returns of ``action_fn`` from each observation.

        Args:
            observations: ``[N, obs_dim]`` start observations.
            action_fn: ``(observation [N, obs_dim], h) -> action [N, act_dim]``,
                called once per step with every trajectory's current real
                observation (terminated ones keep their last one).
            horizon: number of steps.

        Returns:
            ``ReplayResult(returns, steps, final_observation, terminated)``: the
            discounted reward sum ``[N]`` up to and including the terminating
            step, the number of steps taken ``[N]``, the last real observation
            ``[N, obs_dim]`` and whether the trajectory terminated ``[N]``.
        """
        horizon = check_int("horizon", horizon, 1)
        obs_dim = self.env.observation_space.shape[0]
        if not isinstance(observations, torch.Tensor) or observations.ndim != 2:
            what = (
                tuple(observations.shape)
                if isinstance(observations, torch.Tensor)
                else observations
            )
            raise ValueError(f"observations must be a [N, {obs_dim}] tensor, got {what!r}")
        if observations.shape[0] == 0 or observations.shape[1] != obs_dim:
            raise ValueError(
                f"observations must be [N, {obs_dim}] with N >= 1 ({self.env_id}), got "
                f"{tuple(observations.shape)}"
            )
        check_finite("the start observations of SimulatorReplay", {"observation": observations})
        act_shape = self.env.action_space.shape
        obs_np = observations.detach().cpu().double().numpy()
        n = obs_np.shape[0]
        self._error = 0.0
        states = [self._set_from_observation(o) for o in obs_np]
        self.last_reconstruction_error = self._error
        current = obs_np.copy()
        returns = np.zeros(n)
        steps = np.zeros(n, dtype=np.int64)
        alive = np.ones(n, dtype=bool)
        for h in range(horizon):
            cur = torch.as_tensor(current, dtype=observations.dtype, device=observations.device)
            actions = action_fn(cur, h)
            if tuple(actions.shape) != (n, *act_shape):
                raise ValueError(
                    f"action_fn must return [N, {', '.join(map(str, act_shape))}] actions for "
                    f"{self.env_id}, got {tuple(actions.shape)} at step {h}"
                )
            check_finite(f"the actions of action_fn at step {h}", {"action": actions})
            actions = actions.detach().cpu().double().numpy().reshape(n, -1)
            for i in np.flatnonzero(alive):
                self._restore(states[i])
                obs, reward, terminated, _, _ = self.env.step(actions[i])
                returns[i] += self.gamma**h * float(reward)
                steps[i] += 1
                current[i] = obs
                states[i] = self._save() if self._mujoco else self.env.state.copy()
                if terminated:
                    alive[i] = False
            if not alive.any():
                break
        return ReplayResult(
            torch.as_tensor(returns),
            torch.as_tensor(steps),
            torch.as_tensor(current, dtype=observations.dtype, device=observations.device),
            torch.as_tensor(~alive),
        )


def true_gain_of_round(
    planner,
    observations: torch.Tensor,
    stats: TensorDictBase,
    replay: SimulatorReplay,
    *,
    value=None,
    tail_steps: int = 0,
) -> TensorDict:
    """True gain per start state of a planning round already made (``plan_rollout`` stats).

    The plan is replayed as the planner executes it
    (:meth:`~torchrl_demorl.planners.DMDMPCPlanner.plan_controller`: the
    sequence open loop, or its offsets around the policy), the policy closed
    loop (:meth:`~torchrl_demorl.planners.DMDMPCPlanner.policy_controller`),
    both from the same real states and for the planner's horizon.

    Args:
        planner: the :class:`~torchrl_demorl.planners.DMDMPCPlanner` that made the round.
        observations: ``[N, obs_dim]`` start states of the round.
        stats: the round's statistics ``[N]`` (``plan_rollout(..., return_stats=True)``).
        replay: the real simulator.
        value: the state value for ``"true_score_gain"`` (default: the planner's own
            terminal value; pass one to score a planner that has none the same way).
        tail_steps: with ``> 0``, also replay plan-then-policy: the ``H`` planned steps
            followed by ``tail_steps`` steps of the policy, against the policy for all
            ``H + tail_steps`` (``"true_tail_gain"``): whether the states the plans reach
            are better for the policy afterwards, with no critic involved.

    Returns:
        A tensordict ``[N]``: ``"true_plan_return"``, ``"true_policy_return"``,
        ``"true_gain"`` (plan minus policy), ``"true_data_gain"`` (the gain of
        what went into ``D_MPC``: the plan's where it was used, 0 where the
        policy's rollout was kept), ``"predicted_gain"`` (the model's
        reward-only ``H``-step gain of the plan, comparable with the true one)
        and ``"used_plan"``; with a value also ``"true_score_gain"`` (true
        ``H``-step rewards plus ``gamma^H V`` at the real final state, plan minus
        policy) and, if the planner scores with it, ``"predicted_score_gain"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.planners import DMDMPCPlanner, GaussianProposal
        >>> from tensordict.nn import TensorDictModule
        >>> damping = TensorDictModule(lambda o: (-0.5 * o[..., 2:]).clamp(-2, 2),
        ...     in_keys=["observation"], out_keys=["action"])
        >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), policy=damping, horizon=5,
        ...     alpha=1.0, proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)))
        >>> obs = PendulumDynamicsEnv().reset(TensorDict({}, [8]))["observation"]
        >>> _, stats = planner.plan_rollout(TensorDict({"observation": obs}, [8]),
        ...     return_stats=True)
        >>> gain = true_gain_of_round(planner, obs, stats, SimulatorReplay("Pendulum-v1"))
        >>> # the model is the true dynamics: predicted and true gains agree
        >>> torch.allclose(gain["predicted_gain"], gain["true_gain"], atol=1e-3)
        True
    """
    observations = observations.reshape(-1, observations.shape[-1])
    stats = stats.reshape(-1)
    horizon = stats["plan_actions"].shape[1]
    plan = replay.returns(observations, planner.plan_controller(stats), horizon=horizon)
    policy = replay.returns(observations, planner.policy_controller(), horizon=horizon)
    used = stats["used_plan"].cpu()
    gain = (plan.returns - policy.returns).float()
    predicted = (stats["plan_reward_return"] - stats["policy_reward_return"]).float().cpu()
    out = {
        "true_plan_return": plan.returns.float(),
        "true_policy_return": policy.returns.float(),
        "true_gain": gain,
        "true_data_gain": torch.where(used, gain, torch.zeros_like(gain)),
        "predicted_gain": predicted,
        "used_plan": used,
    }
    if tail_steps > 0:
        plan_then_policy = _plan_then_policy(planner, stats, horizon)
        total = horizon + tail_steps
        tail_plan = replay.returns(observations, plan_then_policy, horizon=total)
        tail_policy = replay.returns(observations, planner.policy_controller(), horizon=total)
        out["true_tail_gain"] = (tail_plan.returns - tail_policy.returns).float()
    value = planner.value if value is None else value
    if value is not None:
        # The planner's own objective, evaluated for real: the true H-step rewards plus
        # gamma^H V(x_H) at the *real* final state (0 once terminated), beside its model score.
        def score(result):
            v = value(
                TensorDict({"observation": result.final_observation.float()}, [len(result.steps)])
            ).get(planner.tensor_keys.state_value)
            tail = (planner.gamma**horizon) * v.reshape(len(result.steps)).cpu().double()
            return result.returns + torch.where(result.terminated, 0.0, tail)

        out["true_score_gain"] = (score(plan) - score(policy)).float()
        if planner.value is not None:
            predicted_score = stats["plan_return"] - stats["policy_return"]
            out["predicted_score_gain"] = predicted_score.float().cpu()
    return TensorDict(out, [observations.shape[0]])


def _plan_then_policy(planner, stats: TensorDictBase, horizon: int):
    plan, policy = planner.plan_controller(stats), planner.policy_controller()
    return lambda obs, h: plan(obs, h) if h < horizon else policy(obs, h)


def measure_planner_gain(
    planner,
    observations: torch.Tensor,
    replay: SimulatorReplay,
    *,
    value=None,
    tail_steps: int = 0,
) -> tuple[TensorDict, dict[str, float]]:
    """Plan from ``observations`` and measure the true gain: per-state table and summary.

    ``value`` and ``tail_steps`` as in :func:`true_gain_of_round`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.planners import DMDMPCPlanner, GaussianProposal
        >>> from tensordict.nn import TensorDictModule
        >>> damping = TensorDictModule(lambda o: (-0.5 * o[..., 2:]).clamp(-2, 2),
        ...     in_keys=["observation"], out_keys=["action"])
        >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), policy=damping, horizon=5,
        ...     alpha=1.0, proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)))
        >>> obs = PendulumDynamicsEnv().reset(TensorDict({}, [16]))["observation"]
        >>> per_state, summary = measure_planner_gain(planner, obs, SimulatorReplay("Pendulum-v1"))
        >>> summary["states"], summary["mean_true_data_gain"] >= 0
        (16, True)
    """
    observations = observations.reshape(-1, observations.shape[-1])
    start = TensorDict({"observation": observations}, [observations.shape[0]])
    _, stats = planner.plan_rollout(start, return_stats=True)
    per_state = true_gain_of_round(
        planner, observations, stats, replay, value=value, tail_steps=tail_steps
    )
    return per_state, gain_summary(per_state, reconstruction_error=replay.last_reconstruction_error)


def gain_summary(
    per_state: TensorDictBase, *, tie_tolerance: float = 1e-6, **extra: float
) -> dict[str, float]:
    """Mean true gain, its standard error, fraction improved, predicted gain and sign agreement.

    ``fraction_improved`` counts states whose true gain exceeds ``tie_tolerance``;
    ``win_rate`` and ``sign_agreement`` (of the predicted and the true gain) are
    taken over the ``states_changed`` whose true gain is not a tie.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"true_gain": torch.tensor([1.0, 2.0, -1.0]),
        ...     "true_data_gain": torch.tensor([1.0, 2.0, 0.0]),
        ...     "predicted_gain": torch.tensor([0.5, 1.0, 0.5]),
        ...     "true_plan_return": torch.zeros(3), "true_policy_return": torch.zeros(3),
        ...     "used_plan": torch.tensor([True, True, False])}, [3])
        >>> s = gain_summary(td)
        >>> [round(s[k], 3) for k in ("mean_true_gain", "sign_agreement", "plan_used_fraction")]
        [0.667, 0.667, 0.667]
        >>> s["fraction_improved"], s["states_changed"], round(s["win_rate"], 3)
        (0.6666666666666666, 3, 0.667)
    """
    if not isinstance(per_state, TensorDictBase):
        raise TypeError(
            "gain_summary takes the per-state tensordict of measure_planner_gain or "
            f"true_gain_of_round; got {type(per_state).__name__}"
        )
    check_keys("gain_summary's per-state gains", per_state, _PER_STATE_KEYS)
    gain = per_state["true_gain"].double()
    n = gain.numel()
    stderr = float(gain.std() / math.sqrt(n)) if n > 1 else float("nan")
    predicted = per_state["predicted_gain"].double()
    # States where plan and policy earn the same (e.g. both survive the whole horizon of a
    # balancing task) carry no sign: agreement and win rate are over the others.
    changed = gain.abs() > tie_tolerance
    agree = (torch.sign(predicted) == torch.sign(gain))[changed]
    summary = {
        "states": n,
        "mean_true_gain": float(gain.mean()),
        "stderr_true_gain": stderr,
        "fraction_improved": float((gain > tie_tolerance).double().mean()),
        "fraction_not_worse": float((gain >= -tie_tolerance).double().mean()),
        "states_changed": int(changed.sum()),
        "win_rate": float((gain[changed] > 0).double().mean()) if changed.any() else float("nan"),
        "mean_true_data_gain": float(per_state["true_data_gain"].double().mean()),
        "mean_predicted_gain": float(predicted.mean()),
        "sign_agreement": float(agree.double().mean()) if changed.any() else float("nan"),
        "mean_true_policy_return": float(per_state["true_policy_return"].double().mean()),
        "mean_true_plan_return": float(per_state["true_plan_return"].double().mean()),
        "plan_used_fraction": float(per_state["used_plan"].double().mean()),
        **{k: float(v) for k, v in extra.items()},
    }
    if "true_tail_gain" in per_state.keys():
        tail = per_state["true_tail_gain"].double()
        summary["mean_true_tail_gain"] = float(tail.mean())
        summary["stderr_true_tail_gain"] = float(tail.std() / math.sqrt(n)) if n > 1 else math.nan
    if "true_score_gain" in per_state.keys():
        score = per_state["true_score_gain"].double()
        summary["mean_true_score_gain"] = float(score.mean())
        summary["stderr_true_score_gain"] = float(score.std() / math.sqrt(n)) if n > 1 else math.nan
        if "predicted_score_gain" in per_state.keys():
            predicted_score = per_state["predicted_score_gain"].double()
            summary["mean_predicted_score_gain"] = float(predicted_score.mean())
    return summary
