"""DMD-MPC shift models ``Phi_t``: where each planning round starts from.

In DMD-MPC (Wagener et al. 2019) every round first *shifts* the control
distribution, ``mu~_t = Phi_t(mu_{t-1})``, then takes one mirror-descent step
from ``mu~_t``. The shift decides what the optimiser improves on, and it is
the one place where M-DeMoRL departs from classical DMD-MPC: its shift comes
from the outer-loop policy, ``mu~_{t,h} = pi_theta(x_{t,h})`` along the
model rollout of the policy itself (:class:`PolicyShift`), instead of the
previous round's solution moved one step forward (:class:`PreviousMeanShift`).

A shift is a small object the planner takes (``DMDMPCPlanner(shift=...)``);
the strings ``"policy"``, ``"previous"`` and ``"zero"`` name the three below.
"""

from __future__ import annotations

import abc

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_demorl._utils import check_choice

__all__ = ["DMDShift", "PolicyShift", "PreviousMeanShift", "ZeroShift", "make_shift"]

_PREVIOUS_FILLS = ("repeat", "zero")


class DMDShift(abc.ABC):
    """Base class of the shift ``Phi_t``: gives the prior mean ``mu~_t`` of a round.

    The planner calls :meth:`prior` once per round with the start states, the
    actions of the policy's own closed-loop model rollout (``None`` when the
    planner has no policy or did not roll it out) and a zero sequence already
    projected on the action bounds; after optimising it calls :meth:`observe`
    with the new mean. :attr:`uses_policy` says whether the shift needs the
    policy's rollout.

    Examples:
        >>> class HalfPolicy(DMDShift):
        ...     uses_policy = True
        ...     def prior(self, td, *, policy_actions, zeros):
        ...         return 0.5 * policy_actions
        >>> HalfPolicy().prior(None, policy_actions=torch.ones(2, 3, 1), zeros=None).sum()
        tensor(3.)
    """

    uses_policy: bool = False

    @abc.abstractmethod
    def prior(
        self,
        td: TensorDictBase,
        *,
        policy_actions: torch.Tensor | None,
        zeros: torch.Tensor,
    ) -> torch.Tensor:
        """The prior mean ``mu~_t``, ``[N, H, *action_shape]`` (``N`` flattened start states)."""

    def observe(self, mean: torch.Tensor, batch_size: torch.Size) -> None:  # noqa: B027
        """Called with the round's optimised mean (stateful shifts keep it)."""

    def reset(self) -> None:  # noqa: B027
        """Forget any state (e.g. at an episode start)."""


class PolicyShift(DMDShift):
    """M-DeMoRL's shift: ``mu~_{t,h} = pi_theta(x_{t,h})`` along the policy's model rollout.

    The policy acts closed loop on the model from each start state for ``H``
    steps (one nominal rollout per start state); its actions are the prior.
    Whether the policy's mean or a sample is taken is the planner's
    ``sample_shift`` option (the paper's footnote: ``mu~ ~ pi(x)`` for a
    stochastic policy).

    Examples:
        >>> shift = PolicyShift()
        >>> shift.uses_policy
        True
        >>> shift.prior(None, policy_actions=torch.ones(2, 4, 1), zeros=torch.zeros(2, 4, 1)).shape
        torch.Size([2, 4, 1])
    """

    uses_policy = True

    def prior(self, td, *, policy_actions, zeros):
        if policy_actions is None:
            raise ValueError("PolicyShift needs the policy's rollout: give the planner a policy")
        return policy_actions

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class ZeroShift(DMDShift):
    """``mu~_t = 0`` (projected on the action bounds): every round starts from scratch.

    Examples:
        >>> ZeroShift().prior(None, policy_actions=None, zeros=torch.zeros(1, 3, 1)).shape
        torch.Size([1, 3, 1])
    """

    def prior(self, td, *, policy_actions, zeros):
        return zeros

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class PreviousMeanShift(DMDShift):
    """Classical DMD-MPC shift: the previous round's mean moved one step forward.

    The last step is repeated (``fill="repeat"``) or zero (``fill="zero"``).
    The prior is zero on the first round, after :meth:`reset`, when the batch
    shape of the start states changes, and for entries whose ``is_init`` flag
    is set (TorchRL's ``InitTracker``: a new episode). Every planner call is
    one round.

    Args:
        fill: ``"repeat"`` or ``"zero"``.
        is_init_key: the flag's key in the planner's input.

    Examples:
        >>> shift = PreviousMeanShift()
        >>> zeros = torch.zeros(1, 3, 1)
        >>> shift.observe(torch.tensor([[[1.0], [2.0], [3.0]]]), torch.Size([1]))
        >>> from tensordict import TensorDict
        >>> td = TensorDict({}, [1])
        >>> shift.prior(td, policy_actions=None, zeros=zeros).flatten().tolist()
        [2.0, 3.0, 3.0]
    """

    def __init__(self, *, fill: str = "repeat", is_init_key: NestedKey = "is_init") -> None:
        check_choice("previous_fill", fill, _PREVIOUS_FILLS)
        self.fill = fill
        self.is_init_key = is_init_key
        self.mean: torch.Tensor | None = None
        self.batch_size: torch.Size | None = None

    def prior(self, td, *, policy_actions, zeros):
        prev = self.mean
        if prev is None or self.batch_size != td.batch_size or prev.shape != zeros.shape:
            return zeros
        tail = prev[:, -1:] if self.fill == "repeat" else zeros[:, -1:]
        shifted = torch.cat([prev[:, 1:], tail], dim=1)
        is_init = td.get(self.is_init_key, None)
        if is_init is not None:
            n = shifted.shape[0]
            is_init = is_init.reshape(n, -1).any(-1).to(shifted.device)
            shifted = torch.where(is_init.view(n, *([1] * (shifted.ndim - 1))), zeros, shifted)
        return shifted

    def observe(self, mean, batch_size):
        self.mean = mean
        self.batch_size = batch_size

    def reset(self) -> None:
        self.mean = None
        self.batch_size = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(fill={self.fill!r})"


_SHIFTS = {"policy": PolicyShift, "previous": PreviousMeanShift, "zero": ZeroShift}


def make_shift(shift: str | DMDShift, *, previous_fill: str = "repeat") -> DMDShift:
    """A shift object from its name (``"policy"``, ``"previous"``, ``"zero"``) or as given.

    Examples:
        >>> make_shift("previous", previous_fill="zero")
        PreviousMeanShift(fill='zero')
        >>> make_shift("bogus")
        Traceback (most recent call last):
        ...
        ValueError: unknown shift 'bogus'; valid choices: 'policy', 'previous', 'zero'
    """
    if isinstance(shift, DMDShift):
        return shift
    check_choice("shift", shift, _SHIFTS)
    if shift == "previous":
        return PreviousMeanShift(fill=previous_fill)
    return _SHIFTS[shift]()
