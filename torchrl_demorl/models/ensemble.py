"""Batched probabilistic ensemble: K Gaussian MLPs evaluated in one pass."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchrl_demorl.validation import check_int, check_positive, check_range

#: MBPO / mbrl-lib weight decay per layer (4 hidden layers + output layer).
DEFAULT_WEIGHT_DECAYS = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)


class ProbabilisticEnsemble(nn.Module):
    """K Gaussian MLP members evaluated together, one batched matmul per layer.

    Each member maps an input ``x`` to the mean and log-variance of a
    diagonal Gaussian over ``out_features`` targets. Weights of all members
    are stacked as ``[K, in, out]`` tensors and applied with
    :func:`torch.baddbmm`, so a forward costs ``num_layers`` batched matmuls
    and no Python loop over members. TorchRL's ``MLP``/``EnsembleModule``
    vmap over separate modules and have no learned variance bounds, hence
    this module.

    The log-variance is softly bounded by learned ``max_logvar`` and
    ``min_logvar`` (PETS, Chua et al. 2018): ``logvar = max - softplus(max -
    raw)`` then ``min + softplus(logvar - min)``. :meth:`loss` adds the
    bound regulariser ``0.01 * (sum max_logvar - sum min_logvar)`` that keeps
    the bounds tight. Per-layer weight decay is applied through
    :meth:`param_groups` (an L2 term in the optimiser, as MBPO does).

    A subset of members (e.g. the elites) can be evaluated alone by passing
    ``members``: only their weights are used, so a ``[E, N, in]`` input costs
    E member-forwards of N inputs.

    Args:
        in_features: input size.
        out_features: number of predicted targets (the network outputs twice
            as many numbers: means and log-variances).

    Keyword Args:
        num_members: ensemble size K.
        num_elites: members used for prediction (chosen by holdout loss).
        hidden_features: width of each hidden layer.
        num_hidden_layers: number of hidden layers.
        activation: activation class for hidden layers.
        weight_decays: one L2 coefficient per layer (hidden layers then
            output layer).
        device: where parameters live.
        dtype: parameter dtype.

    Examples:
        >>> import torch
        >>> ens = ProbabilisticEnsemble(4, 3, num_members=5, num_elites=3, hidden_features=32)
        >>> x = torch.randn(10, 4)
        >>> mean, logvar = ens(x)  # broadcast to every member
        >>> mean.shape, logvar.shape
        (torch.Size([5, 10, 3]), torch.Size([5, 10, 3]))
        >>> mean, _ = ens(torch.randn(3, 10, 4), members=ens.elites)  # elites only
        >>> mean.shape
        torch.Size([3, 10, 3])
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        num_members: int = 7,
        num_elites: int = 5,
        hidden_features: int = 200,
        num_hidden_layers: int = 4,
        activation: type[nn.Module] = nn.SiLU,
        weight_decays: Sequence[float] | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        in_features = check_int("in_features", in_features, 1)
        out_features = check_int("out_features", out_features, 1)
        num_members = check_int("num_members", num_members, 1)
        num_elites = check_int("num_elites", num_elites)
        if not 1 <= num_elites <= num_members:
            raise ValueError(
                f"num_elites must be in [1, num_members={num_members}], got {num_elites}"
            )
        num_hidden_layers = check_int("num_hidden_layers", num_hidden_layers, 1)
        hidden_features = check_int("hidden_features", hidden_features, 1)
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating-point torch.dtype; got {dtype!r}")
        if weight_decays is None:
            weight_decays = (
                DEFAULT_WEIGHT_DECAYS
                if num_hidden_layers == 4
                else (DEFAULT_WEIGHT_DECAYS[0],) * num_hidden_layers + (DEFAULT_WEIGHT_DECAYS[-1],)
            )
        weight_decays = tuple(
            check_range(f"weight_decays[{i}]", w, 0, math.inf) for i, w in enumerate(weight_decays)
        )
        if len(weight_decays) != num_hidden_layers + 1:
            raise ValueError(
                f"weight_decays needs one value per layer ({num_hidden_layers + 1}), "
                f"got {len(weight_decays)}"
            )
        self.in_features = in_features
        self.out_features = out_features
        self.num_members = num_members
        self.num_elites = num_elites
        self.weight_decays = weight_decays
        self.activation = activation()
        # Without autograd, hidden activations can be overwritten (saves a copy per layer).
        try:
            self._activation_inplace = activation(inplace=True)
        except TypeError:
            self._activation_inplace = self.activation

        sizes = [in_features] + [hidden_features] * num_hidden_layers + [2 * out_features]
        factory = {"device": device, "dtype": dtype}
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            w = torch.empty(num_members, fan_in, fan_out, **factory)
            # Truncated normal with std 1/(2 sqrt(fan_in)), as in MBPO/mbrl-lib.
            nn.init.trunc_normal_(w, std=1.0 / (2.0 * math.sqrt(fan_in)))
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(num_members, 1, fan_out, **factory)))
        self.max_logvar = nn.Parameter(torch.full((out_features,), 0.5, **factory))
        self.min_logvar = nn.Parameter(torch.full((out_features,), -10.0, **factory))
        self.register_buffer("elites", torch.arange(num_elites, device=device))

    def forward(self, x: Tensor, members: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Means and bounded log-variances.

        Args:
            x: ``[N, in]`` (the same inputs for every selected member) or
                ``[K', N, in]`` with one slice per selected member.
            members: optional indices of the members to evaluate (``K'`` of
                them); all members when ``None``.

        Returns:
            ``(mean, logvar)``, each ``[K', N, out_features]``.
        """
        if members is not None and not isinstance(members, Tensor):
            members = torch.as_tensor(members, device=self.elites.device, dtype=torch.long)
        num = self.num_members if members is None else members.shape[0]
        if x.shape[-1] != self.in_features or x.dim() not in (2, 3):
            raise ValueError(
                f"ProbabilisticEnsemble expects input [N, {self.in_features}] or "
                f"[{num}, N, {self.in_features}], got {tuple(x.shape)}"
            )
        if x.dim() == 2:
            x = x.expand(num, *x.shape)
        elif x.shape[0] != num:
            raise ValueError(f"input has {x.shape[0]} member slices but {num} members are selected")
        dtype = self.max_logvar.dtype
        if x.dtype != dtype:  # e.g. float64 observations of gymnasium: the ensemble's own dtype
            x = x.to(dtype)
        act = self.activation if torch.is_grad_enabled() else self._activation_inplace
        layers = self.__dict__.get("_compiled_layers", _ensemble_layers)
        return layers(x, self._member_params(members), act, self.min_logvar, self.max_logvar)

    def compile_layers(self, **compile_kwargs) -> ProbabilisticEnsemble:
        """``torch.compile`` the layer stack of :meth:`forward` (``dynamic=True`` by default).

        Only the tensor part is compiled: the member selection and the elite
        cache stay in Python, so changing batch sizes and elites do not
        recompile. Measured in ``benchmarks/world_model.py --compile``.
        Returns ``self``.
        """
        compile_kwargs.setdefault("dynamic", True)
        self.__dict__["_compiled_layers"] = torch.compile(_ensemble_layers, **compile_kwargs)
        return self

    def _member_params(self, members: Tensor | None) -> list[tuple[Tensor, Tensor]]:
        """Per-layer ``(weight, bias)`` of the selected members.

        Gathering the elites' weights copies every layer; during imagination
        the same elites are used for thousands of steps, so that gather is
        cached and redone only when a weight or the elite set changes (tracked
        by the tensors' version counters). Gradients never flow through the
        cache: it is only used without autograd.
        """
        # The ParameterLists' own dicts: iterating a ParameterList indexes it by position,
        # ~20 us per layer pair, a fifth of a small planner step's overhead (issue 20).
        weights = self.weights._parameters.values()
        biases = self.biases._parameters.values()
        if members is None:
            return list(zip(weights, biases))
        if members.numel() == 1:
            # One member (online planning from a single state): a slice is a view, no copy.
            m = int(members)
            if torch.is_grad_enabled():
                return [(w[m : m + 1], b[m : m + 1]) for w, b in zip(weights, biases)]
            # Without autograd the views are kept: they follow in-place updates (optimiser
            # steps, load_state_dict); the storages' addresses catch a move (.to(), .data=).
            key = tuple(t.data_ptr() for t in (*weights, *biases))
            cached = self.__dict__.setdefault("_member_views", {}).get(m)
            if cached is None or cached[0] != key:
                views = [(w[m : m + 1], b[m : m + 1]) for w, b in zip(weights, biases)]
                cached = self.__dict__["_member_views"][m] = (key, views)
            return cached[1]
        cacheable = members is self.elites and not torch.is_grad_enabled()
        if cacheable:
            key = (
                self.elites._version,
                *(w._version for w in weights),
                *(b._version for b in biases),
            )
            cache = self.__dict__.get("_elite_cache")
            if cache is not None and cache[0] == key:
                return cache[1]
        params = [(w[members], b[members]) for w, b in zip(weights, biases)]
        if cacheable:
            self.__dict__["_elite_cache"] = (key, params)
        return params

    def loss(self, x: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """Gaussian NLL training loss with the log-variance bound regulariser.

        Args:
            x: ``[K, N, in]`` (one mini-batch per member) or ``[N, in]``.
            target: ``[K, N, out]`` or ``[N, out]`` normalised targets.

        Returns:
            ``(loss, nll_per_member)``: the scalar to minimise (NLL summed over
            members, plus the bound term) and the detached ``[K]`` NLL.
        """
        mean, logvar = self(x)
        if target.shape[-1] != self.out_features or target.shape[-2] != mean.shape[-2]:
            raise ValueError(
                f"target must be [K, N, {self.out_features}] or [N, {self.out_features}] matching "
                f"the input's N={mean.shape[-2]}; got {tuple(target.shape)}"
            )
        nll = gaussian_nll(mean, logvar, target)  # [K]
        bound = 0.01 * (self.max_logvar.sum() - self.min_logvar.sum())
        return nll.sum() + bound, nll.detach()

    def param_groups(self, lr: float) -> list[dict]:
        """Optimiser parameter groups carrying the per-layer weight decay."""
        lr = check_positive("lr", lr)
        groups = [
            {"params": [w, b], "weight_decay": wd, "lr": lr}
            for w, b, wd in zip(self.weights, self.biases, self.weight_decays)
        ]
        groups.append({"params": [self.max_logvar, self.min_logvar], "weight_decay": 0.0, "lr": lr})
        return groups

    def set_elites(self, elites: Tensor | Sequence[int]) -> None:
        """Set the elite members (exactly ``num_elites`` distinct indices)."""
        given = torch.as_tensor(elites, device=self.elites.device)
        if given.is_floating_point() and not bool((given == given.round()).all()):
            raise ValueError(f"elite indices must be integers, got {given.tolist()}")
        elites = given.to(torch.long).flatten()
        if elites.numel() != self.num_elites or elites.unique().numel() != self.num_elites:
            raise ValueError(
                f"expected {self.num_elites} distinct elite indices, got {elites.tolist()}"
            )
        if elites.min() < 0 or elites.max() >= self.num_members:
            raise ValueError(
                f"elite indices must be in [0, {self.num_members}), got {elites.tolist()}"
            )
        self.elites.copy_(elites)

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, out_features={self.out_features}, "
            f"num_members={self.num_members}, num_elites={self.num_elites}"
        )


def _ensemble_layers(
    x: Tensor,
    params: list[tuple[Tensor, Tensor]],
    activation: nn.Module,
    min_logvar: Tensor,
    max_logvar: Tensor,
) -> tuple[Tensor, Tensor]:
    """The stacked layers: one ``baddbmm`` per layer, then the soft log-variance bounds."""
    h = x
    last = len(params) - 1
    for i, (w, b) in enumerate(params):
        h = torch.baddbmm(b, h, w)
        if i < last:
            h = activation(h)
    mean, raw_logvar = h.chunk(2, dim=-1)
    logvar = max_logvar - F.softplus(max_logvar - raw_logvar)
    logvar = min_logvar + F.softplus(logvar - min_logvar)
    return mean, logvar


def gaussian_nll(mean: Tensor, logvar: Tensor, target: Tensor) -> Tensor:
    """Per-member Gaussian negative log-likelihood (constant dropped).

    Averaged over samples and targets, one value per leading member slice.

    Examples:
        >>> import torch
        >>> gaussian_nll(torch.zeros(2, 3, 1), torch.zeros(2, 3, 1), torch.zeros(2, 3, 1))
        tensor([0., 0.])
    """
    inv_var = torch.exp(-logvar)
    per_elem = (mean - target).pow(2) * inv_var + logvar
    return per_elem.flatten(1).mean(-1)
