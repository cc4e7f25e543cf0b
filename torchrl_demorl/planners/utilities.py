"""DMD-MPC utilities: rules that turn candidate returns into weights.

In DMD-MPC (Wagener et al. 2019) the gradient step on the expectation
parameter of a Gaussian control distribution becomes a weighted mean of the
sampled action sequences, ``g_t = sum_i w_i U_i``; the *utility* fixes the
weights ``w_i`` as a function of the candidates' returns ``R_i`` (higher is
better here: TorchRL rewards, not costs). Every utility maps returns of shape
``[*B, M]`` to weights of the same shape that are non-negative and sum to one
over the candidate dimension ``M`` (the last one).

- :class:`CEMEliteUtility`: the paper's choice (M-DeMoRL), CEM with an elite
  fraction ``p``: only the best ``ceil(p M)`` candidates get weight.
- :class:`MPPIUtility`: the exponential utility of MPPI / MoPAC,
  ``softmax(R / temperature)``.

Infinite returns have a limit both rules agree on: a ``+inf`` return beats
every finite one (the ``+inf`` candidates share the weight), a ``-inf`` return
gets none. A candidate set with no usable return (a NaN return anywhere, or
every return ``-inf``) has no weights: that is a
:class:`~torchrl_demorl.validation.NonFiniteError` (one check per call, never
per rollout step).
"""

from __future__ import annotations

import abc
import math

import torch

from torchrl_demorl.validation import NonFiniteError, check_choice, check_positive, check_range

__all__ = ["CEMEliteUtility", "DMDUtility", "MPPIUtility"]


class DMDUtility(abc.ABC):
    """Base class: ``weights = utility(returns)``, normalised over the last dim.

    Examples:
        >>> class Best(DMDUtility):
        ...     def __call__(self, returns):
        ...         return torch.nn.functional.one_hot(returns.argmax(-1), returns.shape[-1]).to(returns)
        >>> Best()(torch.tensor([1.0, 3.0, 2.0]))
        tensor([0., 1., 0.])
    """

    @abc.abstractmethod
    def __call__(self, returns: torch.Tensor) -> torch.Tensor:
        """Weights over the candidates (last dim) of ``returns``, summing to one."""


class CEMEliteUtility(DMDUtility):
    """CEM elite weighting: the top ``ceil(elite_fraction * M)`` candidates share the weight.

    The paper (eq. ``g_t = sum_elites C_i U_i / sum_elites C_i``) weights the
    elites by their raw return, which is ill-defined as soon as returns can be
    negative or change sign (the usual case with rewards such as Pendulum's)
    and depends on an arbitrary reward offset. ``weighting="return"`` therefore
    uses a shift- and scale-invariant version of it: each elite's weight is
    proportional to its margin over the *threshold* ``R_thr`` -- the best
    non-elite return, i.e. the CEM level ``C_{t,max}`` of the paper's
    indicator objective (the worst elite's return when every candidate is an
    elite) -- plus a small floor,

    ``w_i  ∝  (R_i - R_thr) + eps * (R_max - R_thr)``  for elites, ``0`` otherwise.

    Using the threshold rather than the worst elite keeps the weights
    continuous in the returns (a candidate crossing the elite boundary enters
    with weight ~0) and gives the worst elite a non-zero weight; the floor
    ``eps`` (relative to the elite spread, so still scale-invariant) keeps
    every elite in the mean. When all elites tie with the threshold the
    weights fall back to uniform. ``weighting="uniform"`` is textbook CEM: the
    elites' plain mean.

    Args:
        elite_fraction: fraction ``p`` of candidates kept, in ``(0, 1]``
            (paper: ``0.1``).
        weighting: ``"return"`` (margin-weighted, above) or ``"uniform"``.
        eps: relative weight floor of the ``"return"`` weighting, ``>= 0``.

    Examples:
        >>> u = CEMEliteUtility(elite_fraction=0.5, weighting="uniform")
        >>> u(torch.tensor([-3.0, 1.0, -1.0, 0.0]))
        tensor([0.0000, 0.5000, 0.0000, 0.5000])
        >>> u = CEMEliteUtility(elite_fraction=0.5, eps=0.0)
        >>> u(torch.tensor([-3.0, 1.0, -1.0, 0.0]))  # margins over -1: 2 and 1
        tensor([0.0000, 0.6667, 0.0000, 0.3333])
        >>> u.num_elites(100)
        50
    """

    def __init__(
        self, *, elite_fraction: float = 0.1, weighting: str = "return", eps: float = 1e-3
    ) -> None:
        check_range("elite_fraction", elite_fraction, 0, 1, open_low=True)
        check_choice("weighting", weighting, ("return", "uniform"))
        check_range("eps", eps, 0, math.inf)
        self.elite_fraction = float(elite_fraction)
        self.weighting = weighting
        self.eps = float(eps)

    def num_elites(self, num_candidates: int) -> int:
        """``ceil(elite_fraction * num_candidates)``, at least one."""
        # round first so that e.g. 0.1 * 100 does not become 11 by float error
        return max(1, math.ceil(round(self.elite_fraction * num_candidates, 9)))

    def __call__(self, returns: torch.Tensor) -> torch.Tensor:
        _check_returns(returns)
        num_candidates = returns.shape[-1]
        k = self.num_elites(num_candidates)
        # k + 1 best to read the threshold (best non-elite) in the same topk call
        top_vals, top_idx = returns.topk(min(k + 1, num_candidates), dim=-1)
        elite_idx = top_idx[..., :k]
        elite_vals = top_vals[..., :k]
        usable = elite_vals > -math.inf  # a -inf elite (fewer usable candidates) gets no weight
        num_usable = usable.sum(-1, keepdim=True)
        if self.weighting == "uniform":
            elite_w = usable / num_usable
        else:
            threshold = top_vals[..., -1:]  # best non-elite, or the worst elite if k == M
            # a -inf threshold: measure the margins from the worst usable elite instead
            worst_usable = torch.where(usable, elite_vals, math.inf).amin(-1, keepdim=True)
            threshold = torch.where(threshold > -math.inf, threshold, worst_usable)
            margin = torch.where(usable, elite_vals - threshold, 0.0)
            spread = margin[..., :1]  # R_max - R_thr >= 0
            elite_w = torch.where(usable, margin + self.eps * spread, 0.0)
            total = elite_w.sum(-1, keepdim=True)
            elite_w = torch.where(
                total > 0,
                elite_w / total.clamp_min(torch.finfo(total.dtype).tiny),
                usable / num_usable,
            )
            # +inf elites outweigh every finite one: they share the weight
            best = elite_vals == math.inf
            elite_w = torch.where(
                best.any(-1, keepdim=True), best / best.sum(-1, keepdim=True), elite_w
            )
        weights = torch.zeros_like(returns).scatter_(-1, elite_idx, elite_w.to(returns.dtype))
        _check_weights(weights, returns)
        return weights

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(elite_fraction={self.elite_fraction}, "
            f"weighting={self.weighting!r}, eps={self.eps})"
        )


class MPPIUtility(DMDUtility):
    """Exponential (MPPI) weighting ``w = softmax(R / temperature)``.

    The maximum return is subtracted before exponentiating (``torch.softmax``
    does it), so the weights are invariant to a reward offset and do not
    overflow; a tiny temperature puts all the weight on the best candidate.

    Args:
        temperature: ``lambda > 0``, in units of return.

    Examples:
        >>> MPPIUtility(temperature=1.0)(torch.tensor([0.0, 0.0, math.log(2.0)]))
        tensor([0.2500, 0.2500, 0.5000])
        >>> MPPIUtility(temperature=1e-6)(torch.tensor([-1000.0, -999.0]))
        tensor([0., 1.])
    """

    def __init__(self, *, temperature: float) -> None:
        check_positive("temperature", temperature)
        self.temperature = float(temperature)

    def __call__(self, returns: torch.Tensor) -> torch.Tensor:
        _check_returns(returns)
        weights = torch.softmax(returns / self.temperature, dim=-1)
        # softmax of +inf is NaN: the +inf candidates share the weight (the limit), -inf get none
        best = returns == math.inf
        weights = torch.where(
            best.any(-1, keepdim=True), best / best.sum(-1, keepdim=True), weights
        )
        weights = weights.to(returns.dtype)
        _check_weights(weights, returns)
        return weights

    def __repr__(self) -> str:
        return f"{type(self).__name__}(temperature={self.temperature})"


def _check_returns(returns: torch.Tensor) -> None:
    """Refuse what is not a floating ``[*B, M]`` tensor of returns with ``M >= 1``."""
    if not isinstance(returns, torch.Tensor) or not returns.is_floating_point():
        what = returns.dtype if isinstance(returns, torch.Tensor) else type(returns).__name__
        raise TypeError(f"returns must be a floating-point tensor [*B, M]; got {what}")
    if returns.ndim == 0 or returns.shape[-1] == 0:
        raise ValueError(
            f"returns must be [*B, M] with M >= 1 candidates; got shape {tuple(returns.shape)}"
        )


def _check_weights(weights: torch.Tensor, returns: torch.Tensor) -> None:
    """One check per call (a host sync on CUDA): NaN returns, or rows of only ``-inf`` returns."""
    if bool(torch.isfinite(weights).all() & ~torch.isnan(returns).any()):  # one sync
        return
    nan_rows = torch.isnan(returns).any(-1)
    lost_rows = (returns == -math.inf).all(-1)
    raise NonFiniteError(
        f"the candidates' returns give no weights: of {nan_rows.numel()} candidate sets, "
        f"{int(nan_rows.sum())} hold a NaN return and {int(lost_rows.sum())} only -inf returns "
        "(a set needs no NaN and at least one return above -inf)"
    )
