"""Cost-aware DMD-MPC options: how many candidates each iteration, which are kept, when to stop.

Each is a small object the planner composes (``DMDMPCPlanner(population=...,
elite_carry=..., early_stop=...)``), off when not given, and works with any
proposal (:class:`~.proposals.GaussianProposal`,
:class:`~.proposals.ColoredNoiseProposal`). They are the sample-saving
strategies of iCEM (Pinneri et al., "Sample-efficient Cross-Entropy Method for
Real-time Planning", CoRL 2020, Sec. 3), cast as DMD-MPC choices:

- :class:`PopulationDecay`: fewer candidates at each later iteration;
- :class:`EliteCarryOver`: the best candidates of an iteration are evaluated
  again in the next one, and those of a round (shifted by one step) in the
  next round;
- :class:`MeanChangeStop`: stop iterating once the mean stops moving, so that
  ``optim_steps`` is an upper bound.

The planner reports what a round spent, counted rather than timed, in the
statistics of :meth:`~.dmd_mpc.DMDMPCPlanner.plan_rollout` (``"iterations"``,
``"model_steps"``), the x axis of a cost/benefit benchmark.
"""

from __future__ import annotations

import math

import torch

from torchrl_demorl.validation import check_range

__all__ = ["EliteCarryOver", "MeanChangeStop", "PopulationDecay"]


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
        decayed = int(num_candidates * self.rate**-iteration)
        return min(num_candidates, max(decayed, 2 * num_elites))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(rate={self.rate})"


class EliteCarryOver:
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
    sampled ones. Across rounds they travel in the tensordict (the planner's
    ``carried_elites`` key, part of its :meth:`~.dmd_mpc.DMDMPCPlanner.make_tensordict_primer`),
    so one planner still serves parallel envs; entries flagged ``is_init``
    evaluate the prior instead. What is carried is what the mean averages
    (the shift's ``parameters``: the executed actions open loop; for a
    :class:`~.shifts.FeedbackShift` the sampled sequences, executed in the next
    round as offsets around that round's prior).

    Args:
        fraction: fraction of the elites kept, in ``[0, 1]`` (iCEM: 0.3).
        across_rounds: also carry the last iteration's elites into the next round.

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

    def __init__(self, *, fraction: float, across_rounds: bool = True) -> None:
        self.fraction = check_range("elite carry fraction", fraction, 0.0, 1.0)
        self.across_rounds = bool(across_rounds)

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
    so ``optim_steps`` becomes an upper bound. The test is over the whole
    batch of start states, which the planner iterates together.

    Args:
        tolerance: ``> 0``, in the action's units.

    Examples:
        >>> stop = MeanChangeStop(tolerance=0.01)
        >>> stop(torch.zeros(2, 3, 1), torch.full((2, 3, 1), 0.005))
        True
        >>> stop(torch.zeros(2, 3, 1), torch.full((2, 3, 1), 0.02))
        False
    """

    def __init__(self, *, tolerance: float) -> None:
        self.tolerance = check_range("early stop tolerance", tolerance, 0.0, math.inf)
        if self.tolerance == 0:
            raise ValueError("early stop tolerance must be > 0 (None: no early stop); got 0")

    def __call__(self, old_mean: torch.Tensor, new_mean: torch.Tensor) -> bool:
        """Whether the mean moved less than ``tolerance`` everywhere."""
        return bool((new_mean - old_mean).abs().amax() < self.tolerance)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(tolerance={self.tolerance})"
