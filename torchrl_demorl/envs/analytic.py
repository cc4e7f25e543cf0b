"""Model environments over *known* dynamics.

These are :class:`~torchrl.envs.model_based.ModelBasedEnvBase` subclasses whose
``world_model`` is a plain torch module computing the true dynamics. They obey
the same conventions as the library's learned (ensemble) model env, so tests,
tutorials and benchmarks can swap one for the other:

- batch-unlocked: ``env.reset(td)`` accepts a ``td`` of any batch shape holding
  ``"observation"`` and starts every trajectory from those states; without an
  observation, random start states are drawn (``env.set_seed`` seeds them);
- keys ``"observation"`` ``[..., obs_dim]``, ``"action"`` ``[..., act_dim]``
  (a :class:`~torchrl.data.Bounded` spec), ``("next", "observation")``,
  ``("next", "reward")`` ``[..., 1]``, ``("next", "terminated")`` and
  ``("next", "done")`` (bool ``[..., 1]``, always ``False`` here: neither task
  terminates; time limits belong to the caller).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

__all__ = [
    "LinearQuadraticDynamics",
    "LinearQuadraticEnv",
    "PendulumDynamics",
    "PendulumDynamicsEnv",
]


class PendulumDynamics(nn.Module):
    """Gymnasium ``Pendulum-v1`` dynamics and reward on ``[cos, sin, thetadot]``.

    A line-by-line port of ``gymnasium.envs.classic_control.PendulumEnv.step``
    that works on observations instead of the hidden ``(theta, thetadot)``
    state: ``theta = atan2(sin, cos)``, which is also the angle normalisation
    gymnasium applies in its cost. The torque is clipped to ``max_torque``
    before it enters both the cost and the dynamics, as in gymnasium.

    Args:
        g: gravity (``Pendulum-v1`` default ``10.0``).
        m: mass.
        length: pole length.
        dt: integration step.
        max_speed: angular velocity clip.
        max_torque: torque bound.

    Examples:
        >>> dyn = PendulumDynamics()
        >>> obs = torch.tensor([[1.0, 0.0, 0.0]])  # upright, at rest
        >>> next_obs, reward = dyn(obs, torch.zeros(1, 1))
        >>> next_obs, reward
        (tensor([[1., 0., 0.]]), tensor([[-0.]]))
    """

    def __init__(
        self,
        g: float = 10.0,
        m: float = 1.0,
        length: float = 1.0,
        dt: float = 0.05,
        max_speed: float = 8.0,
        max_torque: float = 2.0,
    ) -> None:
        super().__init__()
        self.g, self.m, self.length, self.dt = g, m, length, dt
        self.max_speed, self.max_torque = max_speed, max_torque

    def forward(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        cos, sin, thdot = observation.unbind(-1)
        th = torch.atan2(sin, cos)
        u = action[..., 0].clamp(-self.max_torque, self.max_torque)
        cost = th.pow(2) + 0.1 * thdot.pow(2) + 0.001 * u.pow(2)
        newthdot = (
            thdot
            + (3 * self.g / (2 * self.length) * torch.sin(th) + 3.0 / (self.m * self.length**2) * u)
            * self.dt
        )
        newthdot = newthdot.clamp(-self.max_speed, self.max_speed)
        newth = th + newthdot * self.dt
        next_obs = torch.stack([torch.cos(newth), torch.sin(newth), newthdot], -1)
        return next_obs, (-cost).unsqueeze(-1)


class LinearQuadraticDynamics(nn.Module):
    """``x' = A x + B u`` with reward ``-(x^T Q x + u^T R u)`` (cost on the current state).

    Args:
        A: ``[n, n]`` state matrix.
        B: ``[n, m]`` input matrix.
        Q: ``[n, n]`` state cost (symmetric PSD).
        R: ``[m, m]`` input cost (symmetric PD).

    Examples:
        >>> dyn = LinearQuadraticDynamics(torch.eye(2), torch.ones(2, 1), torch.eye(2), torch.eye(1))
        >>> dyn(torch.tensor([1.0, 2.0]), torch.tensor([0.5]))
        (tensor([1.5000, 2.5000]), tensor([-5.2500]))
    """

    def __init__(self, A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor):
        super().__init__()
        A, B, Q, R = (torch.as_tensor(t, dtype=torch.get_default_dtype()) for t in (A, B, Q, R))
        n, m = B.shape
        if A.shape != (n, n) or Q.shape != (n, n) or R.shape != (m, m):
            raise ValueError(
                f"expected A [n, n], B [n, m], Q [n, n], R [m, m]; got A {tuple(A.shape)}, "
                f"B {tuple(B.shape)}, Q {tuple(Q.shape)}, R {tuple(R.shape)}"
            )
        # buffers so that ``.to(device)`` moves them with the env
        self.register_buffer("A", A)
        self.register_buffer("B", B)
        self.register_buffer("Q", Q)
        self.register_buffer("R", R)

    def forward(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        next_obs = observation @ self.A.T + action @ self.B.T
        cost = ((observation @ self.Q) * observation).sum(-1) + ((action @ self.R) * action).sum(-1)
        return next_obs, (-cost).unsqueeze(-1)


class _KnownDynamicsEnv(ModelBasedEnvBase):
    """Shared reset/spec logic of the analytic model envs."""

    def __init__(self, dynamics: nn.Module, *, device=None, batch_size=None) -> None:
        world_model = TensorDictModule(
            dynamics, in_keys=["observation", "action"], out_keys=["observation", "reward"]
        )
        super().__init__(
            world_model,
            device=torch.device("cpu") if device is None else device,
            batch_size=torch.Size([]) if batch_size is None else torch.Size(batch_size),
        )
        self._generator: torch.Generator | None = None

    def _set_done_and_reward_specs(self) -> None:
        bs = self.batch_size
        self.reward_spec = Unbounded(shape=(*bs, 1), device=self.device)
        self.full_done_spec = Composite(
            done=Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=self.device),
            terminated=Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=self.device),
            shape=bs,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = super()._step(tensordict)
        # The true dynamics never terminate; write the flags explicitly rather than
        # leaving them to EnvBase's fill-in, so that ``_step`` is self-describing.
        done = torch.zeros((*out.batch_size, 1), dtype=torch.bool, device=out.device)
        out.set("terminated", done)
        out.set("done", done.clone())
        return out

    def _rand(self, shape: torch.Size) -> torch.Tensor:
        return torch.rand(shape, generator=self._generator, device=self.device)

    def _sample_start(self, batch_size: torch.Size) -> torch.Tensor:
        raise NotImplementedError

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch_size = self.batch_size if tensordict is None else tensordict.batch_size
        obs = None if tensordict is None else tensordict.get("observation", None)
        if obs is None:
            obs = self._sample_start(batch_size)
        else:
            # a fresh tensor: EnvBase requires _reset to be out-of-place
            obs = obs.to(self.device).clone()
        return TensorDict({"observation": obs}, batch_size=batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        # only the random start states are random: seed them with a private generator
        if seed is None:
            self._generator = None
            return
        self._generator = torch.Generator(device=self.device)
        self._generator.manual_seed(seed)


class PendulumDynamicsEnv(_KnownDynamicsEnv):
    """Model env with exactly gymnasium ``Pendulum-v1``'s dynamics and reward.

    Observation ``[cos(theta), sin(theta), thetadot]`` (``Bounded`` in
    ``[-1, -1, -8]..[1, 1, 8]`` as gymnasium's space), action ``[torque]`` in
    ``[-2, 2]``. Random resets draw ``theta ~ U(-pi, pi)``, ``thetadot ~ U(-1, 1)``
    as gymnasium does. Step for step it matches ``gymnasium.make("Pendulum-v1")``
    up to float32 rounding (gymnasium integrates in float64); it has no time limit.

    Args:
        g: gravity (``10.0`` for ``Pendulum-v1``).
        device: torch device of the env and its dynamics.
        batch_size: default batch size for random resets; the env accepts any
            batch shape at step and at ``reset(td)`` time.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = PendulumDynamicsEnv()
        >>> check_env_specs(env, seed=0)
        >>> td = env.reset(TensorDict({"observation": torch.tensor([[1.0, 0.0, 0.0]] * 4)}, [4]))
        >>> env.rollout(5, auto_reset=False, tensordict=td).batch_size
        torch.Size([4, 5])
    """

    def __init__(self, *, g: float = 10.0, device=None, batch_size=None) -> None:
        dynamics = PendulumDynamics(g=g)
        super().__init__(dynamics, device=device, batch_size=batch_size)
        bs = self.batch_size
        high = torch.tensor([1.0, 1.0, dynamics.max_speed], device=self.device)
        self.observation_spec = Composite(
            observation=Bounded(-high.expand(*bs, 3), high.expand(*bs, 3), device=self.device),
            shape=bs,
            device=self.device,
        )
        self.action_spec = Bounded(
            -dynamics.max_torque,
            dynamics.max_torque,
            shape=(*bs, 1),
            device=self.device,
        )
        self._set_done_and_reward_specs()

    def _sample_start(self, batch_size: torch.Size) -> torch.Tensor:
        u = self._rand((*batch_size, 2))
        th = (2 * u[..., 0] - 1) * math.pi
        thdot = 2 * u[..., 1] - 1
        return torch.stack([torch.cos(th), torch.sin(th), thdot], -1)


class LinearQuadraticEnv(_KnownDynamicsEnv):
    """Model env of a linear system with quadratic cost.

    ``x' = A x + B u`` and ``reward = -(x^T Q x + u^T R u)`` (cost of the current
    state and action). The action spec is ``Bounded`` in
    ``[-action_bound, action_bound]``; keep the bound loose when comparing with
    an unconstrained LQR solution. Random resets draw ``x ~ U(-1, 1)^n``.

    Args:
        A: ``[n, n]`` state matrix.
        B: ``[n, m]`` input matrix.
        Q: ``[n, n]`` state cost.
        R: ``[m, m]`` input cost.
        action_bound: symmetric bound of every action dimension.
        device: torch device of the env and its dynamics.
        batch_size: default batch size for random resets.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = LinearQuadraticEnv(
        ...     torch.tensor([[1.0, 0.1], [0.0, 1.0]]), torch.tensor([[0.0], [0.1]]),
        ...     torch.eye(2), 0.1 * torch.eye(1))
        >>> check_env_specs(env, seed=0)
        >>> env.rollout(3).batch_size
        torch.Size([3])
    """

    def __init__(
        self,
        A: torch.Tensor,
        B: torch.Tensor,
        Q: torch.Tensor,
        R: torch.Tensor,
        *,
        action_bound: float = 10.0,
        device=None,
        batch_size=None,
    ) -> None:
        dynamics = LinearQuadraticDynamics(A, B, Q, R)
        super().__init__(dynamics, device=device, batch_size=batch_size)
        n, m = dynamics.B.shape
        bs = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*bs, n), device=self.device), shape=bs, device=self.device
        )
        self.action_spec = Bounded(-action_bound, action_bound, shape=(*bs, m), device=self.device)
        self._set_done_and_reward_specs()

    @property
    def dynamics(self) -> LinearQuadraticDynamics:
        """The :class:`LinearQuadraticDynamics` module (holds ``A``, ``B``, ``Q``, ``R``)."""
        return self.world_model.module

    def _sample_start(self, batch_size: torch.Size) -> torch.Tensor:
        n = self.dynamics.A.shape[0]
        return 2 * self._rand((*batch_size, n)) - 1
