"""Objectives: SAC assembled from TorchRL parts, its gradient step and its soft state value."""

from __future__ import annotations

from torchrl_demorl.objectives.fused_sac import FusedSACLoss
from torchrl_demorl.objectives.sac import make_sac_loss, make_sac_modules
from torchrl_demorl.objectives.update import (
    SAC_LOGS,
    PlannedActionConstraint,
    SACUpdate,
    make_sac_optimizers,
)
from torchrl_demorl.objectives.value import SoftStateValue

__all__ = [
    "SAC_LOGS",
    "FusedSACLoss",
    "PlannedActionConstraint",
    "SACUpdate",
    "SoftStateValue",
    "make_sac_loss",
    "make_sac_modules",
    "make_sac_optimizers",
]
