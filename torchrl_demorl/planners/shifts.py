"""DMD-MPC shift models ``Phi_t``: where each planning round starts from.

In DMD-MPC (Wagener et al. 2019) every round first *shifts* the control
distribution, ``mu~_t = Phi_t(mu_{t-1})``, then takes one mirror-descent step
from ``mu~_t``. The shift decides what the optimiser improves on, and it is
the one place where M-DeMoRL departs from classical DMD-MPC: its shift comes
from the outer-loop policy, ``mu~_{t,h} = pi_theta(x_{t,h})`` along the
model rollout of the policy itself (:class:`PolicyShift`), instead of the
previous round's solution moved one step forward (:class:`PreviousMeanShift`).

A shift is a small object the planner takes (``DMDMPCPlanner(shift=...)``) and
owns its knobs; the strings ``"policy"``, ``"previous"`` and ``"zero"`` name
three of the four below with their defaults. Besides the prior, a
shift says how a sequence is *executed* on the model: open loop (the default),
or, for :class:`FeedbackShift`, as offsets around the policy at the state
reached. A stateful shift (:class:`PreviousMeanShift`) keeps its state in the
tensordict, not on the module, so one planner serves parallel envs: every shift is a
:class:`~.carried.CarriedState` (read at the root, written under ``"next"``).
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType

from torchrl_demorl._deprecation import pop_deprecated
from torchrl_demorl.planners.carried import CarriedState
from torchrl_demorl.validation import check_bool, check_choice, check_int

__all__ = [
    "DMDShift",
    "FeedbackShift",
    "PolicyShift",
    "PreviousMeanShift",
    "ZeroShift",
    "make_shift",
]

_PREVIOUS_FILLS = ("repeat", "zero")

#: ``policy(state, exploration) -> action`` (projected on the action bounds)
PolicyFn = Callable[[object, ExplorationType], torch.Tensor]
#: ``project(action) -> action`` on the action bounds
ProjectFn = Callable[[torch.Tensor], torch.Tensor]


def _at_step(actions: torch.Tensor, h: int, action_ndim: int) -> torch.Tensor:
    return actions.select(-1 - action_ndim, h)


class DMDShift(CarriedState, abc.ABC):
    """Base class of the shift ``Phi_t``: the prior mean ``mu~_t`` of a round, and its execution.

    The planner calls :meth:`prior` once per round with the start states, the
    actions of the policy's own closed-loop model rollout (``None`` when the
    planner has no policy or did not roll it out) and a zero sequence already
    projected on the action bounds; after optimising it calls :meth:`write`
    with the new mean (the :class:`~.carried.CarriedState` protocol: a stateless
    shift writes nothing). :attr:`uses_policy` says whether the shift needs the
    policy's rollout, :attr:`exploration` how that rollout acts.

    Candidates are executed open loop (:meth:`candidate_actions`: the sampled
    sequences projected on the bounds, the mean averaging the executed actions);
    :class:`FeedbackShift` overrides the three execution hooks.

    Examples:
        >>> class HalfPolicy(DMDShift):
        ...     uses_policy = True
        ...     def prior(self, td, *, policy_actions, zeros):
        ...         return 0.5 * policy_actions
        >>> HalfPolicy().prior(None, policy_actions=torch.ones(2, 3, 1), zeros=None).sum()
        tensor(3.)
    """

    uses_policy: bool = False
    exploration: ExplorationType = ExplorationType.DETERMINISTIC
    #: extra candidates that follow the policy closed loop (see :class:`PolicyShift`)
    policy_candidates: int = 0

    @abc.abstractmethod
    def prior(
        self,
        td: TensorDictBase,
        *,
        policy_actions: torch.Tensor | None,
        zeros: torch.Tensor,
    ) -> torch.Tensor:
        """The prior mean ``mu~_t``, ``[N, H, *action_shape]`` (``N`` flattened start states)."""

    def candidate_actions(
        self, samples: torch.Tensor, prior: torch.Tensor, *, project: ProjectFn, policy: PolicyFn
    ):
        """The per-step action rule ``(state, h) -> action`` of the candidates ``[n, M, H, *A]``."""
        executed = project(samples)
        ndim = samples.ndim - 3
        return lambda state, h: _at_step(executed, h, ndim)

    def parameters(self, samples: torch.Tensor, executed: torch.Tensor) -> torch.Tensor:
        """What the mean averages: the executed actions (open loop)."""
        return executed

    def controller(
        self, mean: torch.Tensor, prior: torch.Tensor, *, project: ProjectFn, policy: PolicyFn
    ):
        """How the optimised ``mean`` ``[n, H, *A]`` is executed: open loop, ``mu_h``."""
        ndim = mean.ndim - 2
        return lambda state, h: _at_step(mean, h, ndim)


class PolicyShift(DMDShift):
    """M-DeMoRL's shift: ``mu~_{t,h} = pi_theta(x_{t,h})`` along the policy's model rollout.

    The policy acts closed loop on the model from each start state for ``H``
    steps (one nominal rollout per start state); its actions are the prior.

    Args:
        sample: draw the policy's actions (``ExplorationType.RANDOM``) instead of
            taking its mean, the paper's footnote for stochastic policies
            (``mu~_{t,h} ~ pi(x_{t,h})``); with ``alpha = 0`` the planner's
            rollout is then MBPO's stochastic policy rollout.
        policy_candidates: this many candidates *more* than the planner's
            ``num_candidates`` follow the policy closed loop, sampled
            (``ExplorationType.RANDOM``), among the Gaussian ones.

    Examples:
        >>> shift = PolicyShift()
        >>> shift.uses_policy
        True
        >>> shift.prior(None, policy_actions=torch.ones(2, 4, 1), zeros=torch.zeros(2, 4, 1)).shape
        torch.Size([2, 4, 1])
        >>> PolicyShift(sample=True, policy_candidates=4)
        PolicyShift(sample=True, policy_candidates=4)
    """

    uses_policy = True

    def __init__(self, *, sample: bool = False, policy_candidates: int = 0) -> None:
        self.sample = check_bool("sample", sample)  # bool("no") would sample
        self.policy_candidates = check_int("policy_candidates", policy_candidates, 0)
        self.exploration = ExplorationType.RANDOM if self.sample else ExplorationType.DETERMINISTIC

    def prior(self, td, *, policy_actions, zeros):
        if policy_actions is None:
            raise ValueError("PolicyShift needs the policy's rollout: give the planner a policy")
        return policy_actions

    def candidate_actions(self, samples, prior, *, project, policy):
        open_loop = super().candidate_actions(samples, prior, project=project, policy=policy)
        m_open = samples.shape[1]
        if self.policy_candidates == 0:
            return open_loop

        def act(state, h):
            pol = policy(state[:, m_open:], ExplorationType.RANDOM)
            if m_open == 0:
                return pol
            return torch.cat([open_loop(state, h), pol], dim=1)

        return act

    def __repr__(self) -> str:
        return f"{type(self).__name__}(sample={self.sample}, policy_candidates={self.policy_candidates})"


class FeedbackShift(DMDShift):
    """The policy's mean as the prior, plans executed as offsets around the policy.

    The prior is the policy's deterministic closed-loop rollout, as for
    :class:`PolicyShift`; a sequence ``U`` is executed as
    ``u_h = clip(pi(x_h) + U_h - mu~_h)`` at the state ``x_h`` reached (so an
    unchanged sequence reproduces the policy even where the model drifts),
    and the mean averages the sampled sequences themselves. At the start state
    ``u_0 = mu_0``.

    Examples:
        >>> shift = FeedbackShift()
        >>> policy = lambda state, exploration: torch.ones(2, 1)  # pi(x) = 1 at every state
        >>> act = shift.controller(torch.full((2, 3, 1), 0.5), torch.zeros(2, 3, 1),
        ...     project=lambda a: a.clamp(-1, 1), policy=policy)
        >>> act(None, 0).flatten().tolist()  # clip(pi(x) + mu_0 - mu~_0)
        [1.0, 1.0]
    """

    uses_policy = True

    def prior(self, td, *, policy_actions, zeros):
        if policy_actions is None:
            raise ValueError("FeedbackShift needs the policy's rollout: give the planner a policy")
        return policy_actions

    def candidate_actions(self, samples, prior, *, project, policy):
        offset = samples - prior[:, None]
        return self._around_policy(offset, samples.ndim - 3, project=project, policy=policy)

    def _around_policy(self, offset, ndim, *, project, policy):
        def act(state, h):
            action = policy(state, ExplorationType.DETERMINISTIC)
            return project(action + _at_step(offset, h, ndim))

        return act

    def parameters(self, samples, executed):
        return samples

    def controller(self, mean, prior, *, project, policy):
        return self._around_policy(mean - prior, mean.ndim - 2, project=project, policy=policy)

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
    The previous mean travels in the tensordict under ``mean_key`` (as
    TorchRL's ``TdMpc2Planner`` carries its warm start), so the planner keeps
    no state and serves parallel envs and collectors: each round reads it at
    the root of its input and writes the new one under ``("next", mean_key)``,
    where ``step_mdp`` moves it to the next step's root (the
    :class:`~.carried.CarriedState` protocol). The planner's
    ``make_tensordict_primer()`` makes it part of the env's specs (kept by
    collectors and parallel envs, refilled on reset). The prior is zero where
    the tensordict has no previous mean (the first round), where its horizon
    differs, and for entries whose ``is_init`` flag is set (TorchRL's
    ``InitTracker``: a new episode).

    Args:
        fill: ``"repeat"`` or ``"zero"``.
        is_init_key: the reset flag's key in the planner's input.
        mean_key: the key of the carried previous mean ``[*B, H, *action_shape]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> shift = PreviousMeanShift()
        >>> zeros = torch.zeros(1, 3, 1)
        >>> td = TensorDict({}, [1])
        >>> shift.write(td, torch.tensor([[[1.0], [2.0], [3.0]]]))
        >>> shift.prior(td["next"], policy_actions=None, zeros=zeros).flatten().tolist()
        [2.0, 3.0, 3.0]
    """

    key_attrs = {"is_init": "is_init_key", "previous_mean": "mean_key"}

    def __init__(
        self,
        *,
        fill: str = "repeat",
        is_init_key: NestedKey = "is_init",
        mean_key: NestedKey = "_dmd_previous_mean",
    ) -> None:
        check_choice("previous_fill", fill, _PREVIOUS_FILLS)
        self.fill = fill
        self.is_init_key = is_init_key
        self.mean_key = mean_key

    @property
    def carried_keys(self) -> tuple[NestedKey, ...]:
        return (self.mean_key,)

    def prior(self, td, *, policy_actions, zeros):
        prev = td.get(self.mean_key, None)
        if prev is None or prev.shape[td.batch_dims :] != zeros.shape[1:]:
            return zeros
        prev = prev.reshape(zeros.shape).to(zeros)
        tail = prev[:, -1:] if self.fill == "repeat" else zeros[:, -1:]
        return self.where_init(td, torch.cat([prev[:, 1:], tail], dim=1), zeros)

    def write(self, td, mean):
        self.set_next(td, self.mean_key, mean)

    def state_spec(self, horizon, action_shape, **sizes):
        from torchrl.data import Unbounded

        return {self.mean_key: Unbounded(shape=(horizon, *action_shape))}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(fill={self.fill!r})"


_SHIFTS = {
    "policy": PolicyShift,
    "previous": PreviousMeanShift,
    "zero": ZeroShift,
}


def make_shift(shift: str | DMDShift, **deprecated) -> DMDShift:
    """A shift object from its name (``"policy"``, ``"previous"``, ``"zero"``) or as given.

    Args:
        shift: a name or a :class:`DMDShift` (returned as given).
        **deprecated: 0.1's ``previous_fill=`` (until 0.3, with a ``DeprecationWarning``):
            write ``PreviousMeanShift(fill=...)``.

    Examples:
        >>> make_shift("previous")
        PreviousMeanShift(fill='repeat')
        >>> make_shift("bogus")
        Traceback (most recent call last):
        ...
        ValueError: unknown shift 'bogus'; valid choices: 'policy', 'previous', 'zero'
    """
    if deprecated:
        replacement = {"previous_fill": "make_shift(PreviousMeanShift(fill=...))"}
        fill = pop_deprecated("make_shift", deprecated, replacement)["previous_fill"]
        if shift == "previous":
            return PreviousMeanShift(fill=fill)
    if isinstance(shift, DMDShift):
        return shift
    check_choice("shift", shift, _SHIFTS)
    return _SHIFTS[shift]()
