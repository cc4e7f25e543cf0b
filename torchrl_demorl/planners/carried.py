"""The state a planner part carries in the tensordict from one round to the next.

A part of the planner that remembers something between rounds (the previous
mean of a :class:`~.shifts.PreviousMeanShift`, the elites of an
:class:`~.budget.EliteCarryOver` with ``across_rounds``) keeps it in the
tensordict, not on the module, so one planner serves parallel envs. Every such
part follows the one protocol of :class:`CarriedState`, the way TorchRL's
``TdMpc2Planner`` carries its warm start:

- it reads its state at the root of the planner's input (``None`` on a first
  round), and ignores it for the entries flagged by ``is_init`` (TorchRL's
  ``InitTracker``: a new episode), :meth:`CarriedState.where_init`;
- it writes the round's new state under ``("next", key)`` (:meth:`CarriedState.write`),
  where ``step_mdp`` (an env's ``rollout``, a collector) moves it to the root of
  the next step;
- it declares its keys (:attr:`CarriedState.carried_keys`, the planner's
  ``in_keys`` and ``out_keys``) and their specs (:meth:`CarriedState.state_spec`,
  the planner's ``make_tensordict_primer()``);
- it names the attributes that hold its keys (:attr:`CarriedState.key_attrs`), so that
  ``planner.set_keys(...)`` renames them in the part too.

As the policy of a TorchRL :class:`~torchrl.collectors.Collector`, the env carries
the state: append the planner's primer (and TorchRL's ``InitTracker``, which
restarts it on a new episode) and the collector has nothing to warn about. Keys
with a leading underscore stay out of a collected batch: rename the carried mean
to find it there (the mean each step read at the root, and wrote under ``"next"``).

Examples:
    >>> import warnings
    >>> import torch
    >>> from torchrl.collectors import Collector
    >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
    >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
    >>> from torchrl_demorl.planners import DMDMPCPlanner, GaussianProposal
    >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=10, alpha=1.0,
    ...     shift="previous", num_candidates=64,
    ...     proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)))
    >>> planner.set_keys(previous_mean="plan_mean")
    >>> env = TransformedEnv(PendulumDynamicsEnv(),
    ...     Compose(InitTracker(), planner.make_tensordict_primer()))
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error")  # quiet: any warning would raise here
    ...     collector = Collector(env, planner, frames_per_batch=4, total_frames=4)
    ...     batch = next(iter(collector))
    >>> collector.shutdown()
    >>> batch["next", "plan_mean"].shape, batch["is_init"].flatten().tolist()
    (torch.Size([4, 10, 1]), [True, False, False, False])
    >>> torch.equal(batch["plan_mean"][1:], batch["next", "plan_mean"][:-1])  # carried on
    True
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase

__all__ = ["CarriedState", "next_key"]


def next_key(key: NestedKey) -> NestedKey:
    """``key`` under ``"next"`` (as given when it already is).

    Examples:
        >>> next_key("mean"), next_key(("a", "b")), next_key(("next", "mean"))
        (('next', 'mean'), ('next', 'a', 'b'), ('next', 'mean'))
    """
    if isinstance(key, tuple):
        return key if key and key[0] == "next" else ("next", *key)
    return ("next", key)


class CarriedState:
    """Base class of a planner part that carries state across rounds in the tensordict.

    Subclasses set :attr:`key_attrs`, hold an ``is_init_key`` attribute, and override
    :attr:`carried_keys` and :meth:`state_spec`; a part without state keeps the defaults.

    Examples:
        >>> from tensordict import TensorDict
        >>> class Counter(CarriedState):
        ...     key_attrs = {"is_init": "is_init_key"}
        ...     carried_keys = ("count",)
        ...     def write(self, td, value):
        ...         self.set_next(td, "count", value)
        >>> td = TensorDict({"is_init": torch.tensor([[True], [False]])}, [2])
        >>> Counter().where_init(td, torch.ones(2, 3), torch.zeros(2, 3)).tolist()
        [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]
        >>> Counter().write(td, torch.ones(2))
        >>> td["next", "count"].tolist()
        [1.0, 1.0]
    """

    #: the planner's key name (``DMDMPCPlanner._AcceptedKeys``) -> the attribute holding it here
    key_attrs: dict[str, str] = {}
    #: the keys read at the root and written under ``"next"`` (none: a stateless part)
    carried_keys: tuple[NestedKey, ...] = ()
    is_init_key: NestedKey = "is_init"

    def state_spec(self, horizon: int, action_shape: torch.Size, **sizes) -> dict:
        """Key -> spec of the carried state (for a primer); ``sizes``: the planner's
        ``num_elites``, for a part whose state is sized by it."""
        return {}

    def write(self, td: TensorDictBase, value: torch.Tensor) -> None:  # noqa: B027
        """Write the round's new state ``value`` ``[*B, ...]`` into ``td`` (:meth:`set_next`);
        a stateless part writes nothing."""

    @staticmethod
    def set_next(td: TensorDictBase, key: NestedKey, value: torch.Tensor) -> None:
        """``value`` under ``("next", key)`` of ``td`` (on ``td``'s device)."""
        td.set(next_key(key), value if td.device is None else value.to(td.device))

    def where_init(
        self, td: TensorDictBase, carried: torch.Tensor, fresh: torch.Tensor
    ) -> torch.Tensor:
        """``carried`` ``[n, ...]`` with ``fresh`` (as broadcast) where ``is_init`` flags a reset."""
        is_init = td.get(self.is_init_key, None)
        if is_init is None:
            return carried
        n = carried.shape[0]
        is_init = is_init.reshape(n, -1).any(-1).to(carried.device)
        return torch.where(is_init.view(n, *([1] * (carried.ndim - 1))), fresh, carried)
