"""The bare-torch limit that the benchmarks compare the library with.

The TS1 layout of :class:`~torchrl_demorl.models.WorldModel` written as plain
``torch.baddbmm`` calls: inputs already normalised and laid out
``[elites, N / elites, in]``, elite weights gathered once.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from torchrl_demorl.models import ProbabilisticEnsemble


def make_bare_forward(
    ensemble: ProbabilisticEnsemble,
    layout: torch.Tensor,
    *,
    sample: bool,
    members: torch.Tensor | None = None,
):
    """A no-argument function running the elites' MLP on ``layout`` (``[E, n, in]``), or that
    of ``members`` (``layout``'s first dimension theirs)."""
    members = ensemble.elites if members is None else members
    weights = [w[members].detach() for w in ensemble.weights]
    biases = [b[members].detach() for b in ensemble.biases]

    @torch.no_grad()
    def forward() -> torch.Tensor:
        hidden = layout
        for i, (w, b) in enumerate(zip(weights, biases)):
            hidden = torch.baddbmm(b, hidden, w)
            if i < len(weights) - 1:
                hidden = F.silu(hidden)
        if not sample:
            return hidden
        mean, logvar = hidden.chunk(2, -1)
        return mean + torch.randn_like(mean) * torch.exp(0.5 * logvar)

    return forward
