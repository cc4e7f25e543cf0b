"""Collectors: imagined transitions on the model for ``D_MPC``."""

from __future__ import annotations

from torchrl_demorl.collectors.model_rollout import ModelRolloutCollector

__all__ = ["ModelRolloutCollector"]
