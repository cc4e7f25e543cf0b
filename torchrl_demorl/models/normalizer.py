"""Feature normalisation fitted on data, kept in ``state_dict``."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from torchrl_demorl.validation import check_finite, check_int, check_range


class Normalizer(nn.Module):
    """Per-feature affine normalisation ``(x - mean) / std`` fitted on data.

    The statistics are buffers, so they travel with ``state_dict`` and
    ``.to(device)``. Before :meth:`fit` the normaliser is the identity.
    Features whose standard deviation is below ``min_std`` (constant
    features, e.g. a fixed joint) are divided by 1 instead of ~0 so that
    they cannot blow up.

    Args:
        num_features: size of the last dimension.

    Keyword Args:
        min_std: floor for the standard deviation.
        device: where the statistics live.
        dtype: dtype of the statistics.

    Examples:
        >>> import torch
        >>> norm = Normalizer(2)
        >>> x = torch.tensor([[0.0, 10.0], [1.0, 20.0], [2.0, 30.0]])
        >>> norm.fit(x)
        >>> norm.normalize(x)
        tensor([[-1., -1.],
                [ 0.,  0.],
                [ 1.,  1.]])
        >>> torch.allclose(norm.denormalize(norm.normalize(x)), x)
        True
    """

    def __init__(
        self,
        num_features: int,
        *,
        min_std: float = 1e-6,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        num_features = check_int("num_features", num_features, 1)
        self.num_features = num_features
        self.min_std = check_range("min_std", min_std, 0, math.inf)
        self.register_buffer("mean", torch.zeros(num_features, device=device, dtype=dtype))
        self.register_buffer("std", torch.ones(num_features, device=device, dtype=dtype))

    def _check(self, x: Tensor) -> None:
        if not isinstance(x, Tensor):
            raise TypeError(f"Normalizer expects a tensor, got {type(x).__name__}")
        if x.ndim == 0 or x.shape[-1] != self.num_features:
            raise ValueError(
                f"Normalizer expects {self.num_features} features in the last dimension, "
                f"got shape {tuple(x.shape)}"
            )

    @torch.no_grad()
    def fit(self, x: Tensor) -> None:
        """Set the statistics from ``x`` (all leading dimensions are samples; NaN/inf refused)."""
        self._check(x)
        flat = x.reshape(-1, self.num_features).to(self.mean)
        if flat.shape[0] < 2:
            raise ValueError("Normalizer.fit needs at least 2 samples")
        check_finite("the data given to Normalizer.fit", {"x": flat})
        self.mean.copy_(flat.mean(0))
        std = flat.std(0)
        self.std.copy_(torch.where(std < self.min_std, torch.ones_like(std), std))

    def normalize(self, x: Tensor) -> Tensor:
        """Map ``x`` to normalised units."""
        self._check(x)
        return (x - self.mean) / self.std

    def denormalize(self, x: Tensor) -> Tensor:
        """Map normalised values back to data units."""
        self._check(x)
        return x * self.std + self.mean

    def extra_repr(self) -> str:
        return f"num_features={self.num_features}"
