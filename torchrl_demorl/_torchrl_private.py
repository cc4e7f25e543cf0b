"""The private TorchRL / torch helpers the library relies on, imported in this one place.

Each is a small, stable function that TorchRL (or torch) does not export publicly.
Keeping them here means a TorchRL upgrade that moves or changes one of them breaks
one import and one test (``tests/test_torchrl_private.py``), not the planner or the
SAC loss at a distance.

- ``planning_done_keys(env)``: the ``("next", ..., "done")`` keys TorchRL's MPC
  planners mask rewards with (``torchrl.modules.planners.common._planning_done_keys``).
- ``safetanh_noeps(x)``: TanhNormal's clamped tanh, so that the planner's tensor
  actor gives the actor's exact deterministic action
  (``torchrl.modules.distributions.utils.safetanh_noeps``).
- ``standard_normal(shape, dtype, device)``: torch's reparameterised-sample noise
  (``torch.distributions.utils._standard_normal``).
"""

from __future__ import annotations

from torch.distributions.utils import _standard_normal as standard_normal
from torchrl.modules.distributions.utils import safetanh_noeps
from torchrl.modules.planners.common import _planning_done_keys as planning_done_keys

__all__ = ["planning_done_keys", "safetanh_noeps", "standard_normal"]
