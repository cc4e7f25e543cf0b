"""Environments: the learned-model env, analytic model envs, the paper's robot tasks."""

from __future__ import annotations

from torchrl_demorl.envs.leg2r import Leg2REnv, leg2r_termination
from torchrl_demorl.envs.model_env import EnsembleModelEnv
from torchrl_demorl.envs.quadruped import QuadrupedTGEnv, quadruped_termination
from torchrl_demorl.envs.registration import LEG2R_ID, QUADRUPED_TG_ID, register_envs

__all__ = [
    "LEG2R_ID",
    "QUADRUPED_TG_ID",
    "EnsembleModelEnv",
    "Leg2REnv",
    "QuadrupedTGEnv",
    "leg2r_termination",
    "quadruped_termination",
    "register_envs",
]

# gymnasium.make("torchrl_demorl/Leg2R-v0") works once the package is imported.
register_envs()
