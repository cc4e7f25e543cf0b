"""Objectives: SAC assembled from TorchRL parts, and its soft state value."""

from __future__ import annotations

from torchrl_demorl.objectives.sac import make_sac_loss, make_sac_modules
from torchrl_demorl.objectives.value import SoftStateValue

__all__ = ["SoftStateValue", "make_sac_loss", "make_sac_modules"]
