"""DMD-MPC proposals: the sampling distribution of a round's candidate sequences.

A proposal owns everything about *how candidates are drawn* around the current
mean: the std, where it comes from (fixed, or the policy's own scale), how it
is updated between DMD iterations, and the noise itself. The planner's loop is

.. code-block:: text

    state = proposal.begin(std, policy_scale)         # once per round
    for i in range(iterations.steps):
        U = proposal.sample(state, mean, M, i)         # [N, M, H, *A]
        w = utility(score(U))
        mean = (1 - alpha) mu + alpha sum_i w_i U_i    # the DMD step (the planner's)
        state = proposal.update(state, U, w, mean)
        if proposal.converged(old_mean, mean): break

so that a proposal may change its population per iteration (``M``) or stop
early by overriding one hook. iCEM's (Pinneri et al., CoRL 2020) colored
noise is a proposal (:class:`ColoredNoiseProposal`); its other cost-saving
strategies (population decay, elites kept across iterations and rounds, an
early stop) are objects of :mod:`.budget` that the planner's iteration budget
(:class:`~.budget.DMDIterations`) composes with any proposal.
:class:`GaussianProposal` is DMD-MPC's diagonal Gaussian (Wagener et al. 2019);
:class:`ColoredNoiseProposal` is iCEM's colored-noise Gaussian.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import torch

from torchrl_demorl.validation import check_choice, check_range

__all__ = ["ColoredNoiseProposal", "GaussianProposal", "ProposalState", "check_std_shape"]

_STD_SOURCES = ("fixed", "policy")


def check_std_shape(action_std: torch.Tensor, horizon: int, action_shape: torch.Size) -> None:
    """Raise one ``ValueError`` unless ``action_std`` broadcasts to ``[horizon, *action_shape]``.

    Examples:
        >>> check_std_shape(torch.ones(3, 1), 5, torch.Size([1]))
        Traceback (most recent call last):
        ...
        ValueError: action_std must broadcast to [horizon, *action_shape] = [5, 1]; got shape [3, 1]
    """
    target = torch.Size([horizon, *action_shape])
    try:
        ok = torch.broadcast_shapes(action_std.shape, target) == target
    except RuntimeError:
        ok = False
    if not ok:
        raise ValueError(
            f"action_std must broadcast to [horizon, *action_shape] = {list(target)}; "
            f"got shape {list(action_std.shape)}"
        )


@dataclass
class ProposalState:
    """The proposal's per-round state: the variance ``[N, H, *A]`` (subclasses add fields)."""

    variance: torch.Tensor


class GaussianProposal:
    r"""Diagonal Gaussian candidates ``U_i = mu + sigma * eps_i``, ``eps_i ~ N(0, I)``.

    Args:
        action_std: std of the sampling distribution, a float or a tensor broadcastable
            to ``[H, *action_shape]``; ``None``: a quarter of the action range
            (1 where unbounded), or 1 with ``std_source="policy"``.
        std_source: ``"fixed"`` (``action_std`` itself) or ``"policy"`` (``action_std`` times the
            policy's ``"scale"`` output along its nominal rollout; for
            tanh-squashed actors the pre-squash scale, an approximation).
        covariance_step: step ``beta`` in ``[0, 1]`` of the variance update
            ``sigma^2 <- (1 - beta) sigma^2 + beta sum_i w_i (U_i - g)^2``
            (``0``: fixed within the round). The std restarts every round.
        generator: ``torch.Generator`` (on the planner's device) the noise is drawn from
            (``None``: torch's global one); the proposal's, so that whoever samples owns
            the randomness (reseed with ``proposal.generator.manual_seed(...)``).

    The noise is one ``randn((N, M, H, *action_shape), generator=generator)`` per
    iteration, drawn whole before the planner splits the start states.

    Examples:
        >>> proposal = GaussianProposal(action_std=0.5, generator=torch.Generator().manual_seed(0))
        >>> std = proposal.default_std(low=-torch.ones(1), high=torch.ones(1))
        >>> state = proposal.begin(std.expand(2, 4, 1), policy_scale=None)
        >>> proposal.sample(state, torch.zeros(2, 4, 1), 8, 0).shape
        torch.Size([2, 8, 4, 1])
        >>> GaussianProposal(std_source="bad")
        Traceback (most recent call last):
        ...
        ValueError: unknown std_source 'bad'; valid choices: 'fixed', 'policy'
    """

    def __init__(
        self,
        *,
        action_std: float | torch.Tensor | None = None,
        std_source: str = "fixed",
        covariance_step: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> None:
        check_choice("std_source", std_source, _STD_SOURCES)
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None; got {generator!r}")
        self.generator = generator
        self.covariance_step = check_range("covariance_step", covariance_step, 0.0, 1.0)
        if action_std is not None:
            if isinstance(action_std, bool) or (
                not isinstance(action_std, torch.Tensor | numbers.Real | list | tuple)
            ):
                raise TypeError(
                    f"action_std must be a number or a tensor (None: a quarter of the action "
                    f"range); got {type(action_std).__name__}"
                )
            action_std = torch.as_tensor(action_std, dtype=torch.get_default_dtype()).clone()
            if not bool(torch.isfinite(action_std).all()) or (action_std <= 0).any():
                raise ValueError(
                    f"action_std must be finite and > 0 everywhere; got {action_std.tolist()}"
                )
        self.action_std = action_std
        self.std_source = std_source

    @property
    def uses_policy(self) -> bool:
        """Whether the std is read from the policy (then the planner needs a policy)."""
        return self.std_source == "policy"

    def default_std(self, *, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        """``action_std`` as given, else a quarter of the action range (1 where unbounded or scaled)."""
        if self.action_std is not None:
            return self.action_std.to(low)
        default = (high - low) / 4
        if self.std_source == "policy":
            return torch.ones_like(default)
        return torch.where(torch.isfinite(default), default, torch.ones_like(default))

    def begin(self, std: torch.Tensor, policy_scale: torch.Tensor | None) -> ProposalState:
        """The round's starting state from the base std ``[N, H, *A]`` and the policy's scale."""
        if self.std_source == "policy":
            if policy_scale is None:
                raise ValueError(
                    "std_source='policy' needs the policy to write its 'scale' "
                    "(e.g. a ProbabilisticActor's; rename with planner.set_keys(scale=...))"
                )
            std = std * policy_scale
        return ProposalState(variance=std.pow(2))

    def noise(self, shape: tuple, *, like: torch.Tensor) -> torch.Tensor:
        """Standard-normal noise ``shape = (N, M, H, *A)`` (white along the horizon)."""
        return torch.randn(shape, generator=self.generator, device=like.device, dtype=like.dtype)

    def sample(
        self, state: ProposalState, mean: torch.Tensor, m: int, iteration: int
    ) -> torch.Tensor:
        """``m`` candidate sequences per start state, ``[N, m, H, *A]`` (not projected)."""
        eps = self.noise((mean.shape[0], m, *mean.shape[1:]), like=mean)
        std = state.variance.sqrt()
        return mean[:, None] + std[:, None] * eps

    def update(
        self,
        state: ProposalState,
        params: torch.Tensor,
        weights: torch.Tensor,
        weighted_mean: torch.Tensor,
    ) -> ProposalState:
        """After one DMD step: the variance update (``covariance_step > 0``).

        ``params`` ``[N, M, H, *A]`` are the candidates as the mean sees them,
        ``weights`` broadcast over them and ``weighted_mean = sum_i w_i U_i``.
        """
        if self.covariance_step == 0:
            return state
        spread = (weights * (params - weighted_mean.unsqueeze(1)).pow(2)).sum(1)
        beta = self.covariance_step
        return ProposalState(variance=(1 - beta) * state.variance + beta * spread)

    def converged(self, old_mean: torch.Tensor, new_mean: torch.Tensor) -> bool:
        """Whether to stop iterating early (never, here; an early-stop rule overrides it)."""
        return False

    def __repr__(self) -> str:
        std = None if self.action_std is None else self.action_std.tolist()
        return (
            f"{type(self).__name__}(action_std={std}, std_source={self.std_source!r}, "
            f"covariance_step={self.covariance_step})"
        )


class ColoredNoiseProposal(GaussianProposal):
    r"""Gaussian candidates with colored (power-law) noise along the horizon: iCEM's proposal.

    Pinneri et al., "Sample-efficient Cross-Entropy Method for Real-time
    Planning", CoRL 2020 (iCEM), Sec. 3.1: noise whose power spectral density
    falls as ``1 / f^beta`` along the time axis; ``beta = 0`` is white noise,
    ``beta = 2`` Brownian-like, smoother action sequences that explore further
    with fewer samples. The noise is scaled as the ``colorednoise`` package
    that iCEM uses scales it (unit variance without the DC term), so the std
    keeps about its :class:`GaussianProposal` meaning.

    Args:
        beta: the exponent ``>= 0`` (iCEM uses 2-4 for locomotion, 0.5-2 for manipulation).
        action_std, std_source, covariance_step, generator: as for :class:`GaussianProposal`.

    Examples:
        >>> proposal = ColoredNoiseProposal(beta=2.0, action_std=1.0,
        ...     generator=torch.Generator().manual_seed(0))
        >>> eps = proposal.noise((200, 16, 10, 1), like=torch.zeros(1))
        >>> eps.shape
        torch.Size([200, 16, 10, 1])
        >>> lag1 = (eps[:, :, 1:] * eps[:, :, :-1]).mean() / eps.pow(2).mean()
        >>> bool(lag1 > 0.5)  # correlated along the horizon (white noise: ~0)
        True
    """

    MAX_BETA = 10.0  # beyond iCEM's range; the spectrum is then all DC-adjacent

    def __init__(self, *, beta: float, **kwargs) -> None:
        super().__init__(**kwargs)
        self.beta = check_range("beta", beta, 0.0, self.MAX_BETA)

    def noise(self, shape, *, like):
        if len(shape) < 3:  # the horizon is the axis coloured: it must be there
            raise ValueError(
                f"colored noise needs shape (N, M, H, *A) with a horizon axis; got {tuple(shape)}"
            )
        n, m, horizon, *rest = shape
        if horizon <= 1 or self.beta == 0:  # no spectrum to colour (0: an empty draw)
            return super().noise(shape, like=like)
        # the colorednoise package's construction (Timmer & Koenig 1995), as iCEM uses it:
        # white noise in the frequency domain scaled by f^(-beta/2), back to time
        freqs = torch.fft.rfftfreq(horizon, device=like.device, dtype=torch.float64)
        freqs = freqs.clamp_min(1.0 / horizon)
        scale = freqs.pow(-self.beta / 2)
        w = scale[1:].clone()
        w[-1] *= (1 + horizon % 2) / 2
        sigma = 2 * w.pow(2).sum().sqrt() / horizon
        spectral = (n, m, freqs.numel(), *rest)
        view = (1, 1, -1) + (1,) * len(rest)
        real, imag = (
            torch.randn(spectral, generator=self.generator, device=like.device, dtype=torch.float64)
            * scale.view(view)
            for _ in range(2)
        )
        imag[:, :, 0] = 0  # the DC term is real
        real[:, :, 0] *= 2**0.5
        if horizon % 2 == 0:  # so is the Nyquist term
            imag[:, :, -1] = 0
            real[:, :, -1] *= 2**0.5
        eps = torch.fft.irfft(torch.complex(real, imag), n=horizon, dim=2) / sigma
        return eps.to(like.dtype)

    def __repr__(self) -> str:
        return super().__repr__()[:-1] + f", beta={self.beta})"
