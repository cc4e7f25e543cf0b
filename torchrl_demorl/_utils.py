"""Small shared helpers. Validation lives in :mod:`torchrl_demorl.validation`."""

from __future__ import annotations

import torch

from torchrl_demorl.validation import check_choice  # noqa: F401  (re-exported)


def valid_until_done(done: torch.Tensor) -> torch.Tensor:
    """``[*b, H]`` mask of the steps up to and including the first ``done`` along ``H``.

    What follows a (predicted) termination is not a real transition: planners
    ignore it and imagined-data collectors drop it.

    Examples:
        >>> valid_until_done(torch.tensor([[False, True, False], [False, False, False]]))
        tensor([[ True,  True, False],
                [ True,  True,  True]])
    """
    done = done.to(torch.int64)
    return done.cumsum(-1) <= done
