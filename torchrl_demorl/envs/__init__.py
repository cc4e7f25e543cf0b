"""Environments: the learned-model env, analytic model envs, the paper's robot tasks."""

from __future__ import annotations

from torchrl_demorl.envs.model_env import EnsembleModelEnv

__all__ = ["EnsembleModelEnv"]
