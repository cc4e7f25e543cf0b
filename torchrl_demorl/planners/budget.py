"""The DMD-MPC iteration budget: how many iterations, how many candidates each, which are kept,
when to stop.

:class:`DMDIterations` is the one object the planner takes for it
(``DMDMPCPlanner(iterations=DMDIterations(steps=..., population=...,
elite_carry=..., early_stop=...))``, as mbrl-lib's trajectory optimiser owns its
iteration count); the cost-aware options it composes are off when not given, and work with any
proposal (:class:`~.proposals.GaussianProposal`,
:class:`~.proposals.ColoredNoiseProposal`). They are the sample-saving
strategies of iCEM (Pinneri et al., "Sample-efficient Cross-Entropy Method for
Real-time Planning", CoRL 2020, Sec. 3), cast as DMD-MPC choices:

- :class:`PopulationDecay`: fewer candidates at each later iteration;
- :class:`EliteCarryOver`: the best candidates of an iteration are evaluated
  again in the next one, and those of a round (shifted by one step) in the
  next round;
- :class:`MeanChangeStop`: stop iterating once the mean stops moving, so that
  ``steps`` is an upper bound.

The planner reports what a round spent, counted rather than timed, in the
statistics of :meth:`~.dmd_mpc.DMDMPCPlanner.plan_rollout` (``"iterations"``,
``"model_steps"``), the x axis of a cost/benefit benchmark.
"""

from __future__ import annotations

import math

import torch
from tensordict import NestedKey, TensorDictBase

from torchrl_demorl.planners.carried import CarriedState
from torchrl_demorl.validation import check_bool, check_int, check_range

__all__ = ["DMDIterations", "EliteCarryOver", "MeanChangeStop", "PopulationDecay"]


class PopulationDecay:
    r"""Population shrinking per iteration: ``N_i = max(N * rate^-i, 2 K)``, iCEM's decay.

    Pinneri et al., CoRL 2020 (iCEM), Sec. 3.3, "decay of population size":
    ``N_i = max(N * gamma^-i, 2 K)`` with ``K`` the number of elites (here the
    utility's, :meth:`~.utilities.CEMEliteUtility.num_elites` of ``N``; one for
    a utility without elites such as MPPI), never more than ``N``. Later
    iterations refine a narrower distribution and need fewer samples.

    Args:
        rate: ``gamma >= 1`` (``1``: every iteration samples ``N``; iCEM uses 1.25).

    Examples:
        >>> decay = PopulationDecay(rate=2.0)
        >>> [decay.size(100, i, num_elites=10) for i in range(4)]
        [100, 50, 25, 20]
        >>> PopulationDecay(rate=0.5)
        Traceback (most recent call last):
        ...
        ValueError: population decay rate must lie in [1.0, inf]; got 0.5
    """

    def __init__(self, *, rate: float) -> None:
        self.rate = check_range("population decay rate", rate, 1.0, math.inf)

    def size(self, num_candidates: int, iteration: int, *, num_elites: int) -> int:
        """``N_i``, the sampled candidates at ``iteration`` (``0``: ``num_candidates``)."""
        if iteration < 0:
            raise ValueError(f"iteration must be >= 0 (0: the first); got {iteration}")
        decayed = int(num_candidates * self.rate**-iteration)
        return min(num_candidates, max(decayed, 2 * num_elites))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(rate={self.rate})"


class EliteCarryOver(CarriedState):
    r"""The best candidates of an iteration evaluated again in the next: iCEM's elite keeping.

    Pinneri et al., CoRL 2020 (iCEM), Sec. 3.2, "keep elites": a fraction of
    the elites of iteration ``i`` joins the samples of iteration ``i + 1``
    (evaluated again with them, and selected again if still among the best),
    and, with ``across_rounds``, the elites of a round's last iteration
    join the first iteration of the next round, shifted one step forward (the
    last step repeated), as iCEM does between time steps. Then the best
    candidate score can only grow with the iterations of a round (on a
    deterministic model).

    ``ceil(fraction * K)`` sequences are kept, ``K`` the utility's elites of
    ``num_candidates`` (one without elites); they are added on top of the
    sampled ones. Across rounds they travel in the tensordict under ``key`` (the
    planner's ``carried_elites``, part of its
    :meth:`~.dmd_mpc.DMDMPCPlanner.make_tensordict_primer`) as the shift's
    previous mean does (the :class:`~.carried.CarriedState` protocol: read at the
    root, written under ``"next"``), so one planner still serves parallel envs;
    entries flagged ``is_init_key`` evaluate the prior instead. What is carried is what the mean averages
    (the shift's ``parameters``: the executed actions open loop; for a
    :class:`~.shifts.FeedbackShift` the sampled sequences, executed in the next
    round as offsets around that round's prior).

    Args:
        fraction: fraction of the elites kept, in ``[0, 1]`` (iCEM: 0.3).
        across_rounds: also carry the last iteration's elites into the next round.
        key: where the elites ``[*B, k, H, *A]`` are carried across rounds.
        is_init_key: the reset flag's key in the planner's input.

    Examples:
        >>> carry = EliteCarryOver(fraction=0.3)
        >>> carry.count(num_elites=10)
        3
        >>> seqs = torch.arange(4.0).view(1, 4, 1, 1).expand(1, 4, 3, 1)  # [n, M, H, A]
        >>> carry.select(seqs, torch.tensor([[0.0, 3.0, 1.0, 2.0]]), 2)[0, :, 0, 0].tolist()
        [1.0, 3.0]
        >>> carry.shift(torch.tensor([[[[1.0], [2.0], [3.0]]]]))[0, 0, :, 0].tolist()
        [2.0, 3.0, 3.0]
    """

    key_attrs = {"is_init": "is_init_key", "carried_elites": "key"}

    def __init__(
        self,
        *,
        fraction: float,
        across_rounds: bool = True,
        key: NestedKey = "_dmd_carried_elites",
        is_init_key: NestedKey = "is_init",
    ) -> None:
        self.fraction = check_range("elite carry fraction", fraction, 0.0, 1.0)
        self.across_rounds = check_bool("across_rounds", across_rounds)
        self.key, self.is_init_key = key, is_init_key

    @property
    def carried_keys(self) -> tuple[NestedKey, ...]:
        return (self.key,) if self.across_rounds else ()

    def state_spec(self, horizon: int, action_shape: torch.Size, *, num_elites: int, **sizes):
        """``{key: [count, H, *A]}`` with ``across_rounds`` (else nothing carried)."""
        from torchrl.data import Unbounded

        if not self.across_rounds:
            return {}
        count = self.count(num_elites=num_elites)
        return {self.key: Unbounded(shape=(count, horizon, *action_shape))}

    def count(self, *, num_elites: int) -> int:
        """How many sequences are carried: ``ceil(fraction * num_elites)``."""
        return math.ceil(round(self.fraction * num_elites, 9))

    def select(self, sequences: torch.Tensor, scores: torch.Tensor, k: int) -> torch.Tensor:
        """The ``k`` best-scoring ``sequences`` ``[n, M, H, *A]`` by ``scores`` ``[n, M]``."""
        idx = scores.topk(min(k, scores.shape[1]), dim=1).indices
        idx = idx.view(*idx.shape, *([1] * (sequences.ndim - 2)))
        return sequences.gather(1, idx.expand(-1, -1, *sequences.shape[2:]))

    def shift(self, elites: torch.Tensor) -> torch.Tensor:
        """``[n, k, H, *A]`` moved one step forward for the next round, the last step repeated."""
        return torch.cat([elites[:, :, 1:], elites[:, :, -1:]], dim=2)

    def read(self, td: TensorDictBase, prior: torch.Tensor, k: int) -> torch.Tensor | None:
        """The previous round's ``k`` elites ``[n, k, H, *A]`` carried in ``td`` under ``key``.

        ``None`` without ``across_rounds`` or on a first round (nothing under ``key``, or
        another horizon or count); the ``prior`` ``[n, H, *A]`` where ``td``'s
        ``is_init_key`` flags a reset.
        """
        carried = td.get(self.key, None) if self.across_rounds else None
        n, shape = prior.shape[0], prior.shape[1:]
        if carried is None or carried.shape[td.batch_dims :] != (k, *shape):
            return None
        carried = carried.reshape(n, k, *shape).to(prior)
        return self.where_init(td, carried, prior[:, None].expand_as(carried))

    def write(self, td: TensorDictBase, elites: torch.Tensor) -> None:
        """The round's last elites ``[*B, k, H, *A]`` (:meth:`shift`-ed) under ``("next", key)``
        with ``across_rounds``."""
        if self.across_rounds:
            self.set_next(td, self.key, elites)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(fraction={self.fraction}, across_rounds={self.across_rounds})"
        )


class MeanChangeStop:
    r"""Stop the DMD iterations once ``max |mu_new - mu_old| < tolerance`` (action units).

    The convergence test of iterative sampling planners (e.g. the CEM of
    Botev et al., "The Cross-Entropy Method for Optimization", 2013, and the
    early exit of iCEM's implementation, Pinneri et al., CoRL 2020): once the
    DMD step moves the mean less than ``tolerance`` in every action
    dimension, horizon step and start state of the batch, the round ends,
    so :class:`DMDIterations`' ``steps`` becomes an upper bound. The test is over the whole
    batch of start states, which the planner iterates together.

    Args:
        tolerance: ``> 0``, finite (``inf`` would stop every round after one iteration),
            in the action's units.

    Examples:
        >>> stop = MeanChangeStop(tolerance=0.01)
        >>> stop(torch.zeros(2, 3, 1), torch.full((2, 3, 1), 0.005))
        True
        >>> stop(torch.zeros(2, 3, 1), torch.full((2, 3, 1), 0.02))
        False
    """

    def __init__(self, *, tolerance: float) -> None:
        self.tolerance = check_range(
            "early stop tolerance", tolerance, 0.0, math.inf, open_high=True
        )
        if self.tolerance == 0:
            raise ValueError("early stop tolerance must be > 0 (None: no early stop); got 0")

    def __call__(self, old_mean: torch.Tensor, new_mean: torch.Tensor) -> bool:
        """Whether the mean moved less than ``tolerance`` everywhere."""
        if old_mean.shape != new_mean.shape:
            raise ValueError(
                "MeanChangeStop compares two means of one shape [N, H, *A]; got "
                f"{tuple(old_mean.shape)} and {tuple(new_mean.shape)}"
            )
        return bool((new_mean - old_mean).abs().amax() < self.tolerance)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(tolerance={self.tolerance})"


class DMDIterations:
    r"""The iteration budget of one planning round: iterations, their candidates, kept elites, stop.

    Steps 2-4 of a DMD-MPC round (sample, score, mirror-descent step) run
    ``steps`` times, each re-centred on the new mean; ``population`` sets how
    many candidates each iteration samples, ``elite_carry`` which are
    evaluated again, and ``early_stop`` (or the proposal) may end the round
    earlier. The default is one iteration of ``num_candidates``, none kept.

    Args:
        steps: DMD iterations per round, ``>= 1`` (an upper bound with ``early_stop``).
        population: a :class:`PopulationDecay`; ``None``: ``num_candidates`` every iteration.
        elite_carry: an :class:`EliteCarryOver`; ``None``: none carried.
        early_stop: a :class:`MeanChangeStop`; ``None``: ``steps`` iterations.

    Examples:
        >>> iterations = DMDIterations(steps=3, population=PopulationDecay(rate=2.0))
        >>> [iterations.size(40, i, num_elites=4) for i in range(iterations.steps)]
        [40, 20, 10]
        >>> DMDIterations(elite_carry=EliteCarryOver(fraction=0.5)).carried(num_elites=4)
        2
        >>> DMDIterations(early_stop=0.1)
        Traceback (most recent call last):
        ...
        ValueError: early_stop must be a MeanChangeStop or None; got 0.1
    """

    def __init__(
        self,
        *,
        steps: int = 1,
        population: PopulationDecay | None = None,
        elite_carry: EliteCarryOver | None = None,
        early_stop: MeanChangeStop | None = None,
    ) -> None:
        self.steps = check_int("steps", steps, 1)
        for name, value, cls in [
            ("population", population, PopulationDecay),
            ("elite_carry", elite_carry, EliteCarryOver),
            ("early_stop", early_stop, MeanChangeStop),
        ]:
            if value is not None and not isinstance(value, cls):
                raise ValueError(f"{name} must be a {cls.__name__} or None; got {value!r}")
        self.population, self.elite_carry, self.early_stop = population, elite_carry, early_stop

    def size(self, num_candidates: int, iteration: int, *, num_elites: int) -> int:
        """The candidates sampled at ``iteration``: ``num_candidates`` without a population decay."""
        if self.population is None:
            return num_candidates
        return self.population.size(num_candidates, iteration, num_elites=num_elites)

    def carried(self, *, num_elites: int, across_rounds: bool = False) -> int:
        """How many elites go to the next iteration (``across_rounds``: to the next round)."""
        carry = self.elite_carry
        if carry is None or (across_rounds and not carry.across_rounds):
            return 0
        return carry.count(num_elites=num_elites)

    def stop(self, old_mean: torch.Tensor, new_mean: torch.Tensor) -> bool:
        """Whether ``early_stop`` ends the round after this iteration (never without one)."""
        return self.early_stop is not None and self.early_stop(old_mean, new_mean)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(steps={self.steps}, population={self.population!r}, "
            f"elite_carry={self.elite_carry!r}, early_stop={self.early_stop!r})"
        )
