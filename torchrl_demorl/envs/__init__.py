"""Environments: the learned-model env and analytic model envs.

The paper's robot tasks live in :mod:`torchrl_demorl.robots` (MuJoCo, PyBullet);
importing this package imports neither and registers no gymnasium id.
"""

from __future__ import annotations

from torchrl_demorl.envs.model_env import EnsembleModelEnv

__all__ = ["EnsembleModelEnv"]
