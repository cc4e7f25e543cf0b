"""The paper's robot tasks and the hardware-in-the-loop link; importing this registers them.

``import torchrl_demorl.robots`` registers ``torchrl_demorl/Leg2R-v1`` and ``-v0`` (MuJoCo),
``torchrl_demorl/QuadrupedTG-v0`` (PyBullet) and ``torchrl_demorl/Leg2RLink-v1``, ``-v0``
(the 2R leg behind :mod:`torchrl_demorl.robots.link`) with gymnasium. Only this
package imports MuJoCo and PyBullet: the model env (:mod:`torchrl_demorl.envs`)
and the planner do not.

Examples:
    >>> import gymnasium as gym
    >>> import torchrl_demorl.robots
    >>> "torchrl_demorl/Leg2R-v0" in gym.registry
    True
"""

from __future__ import annotations

from torchrl_demorl.robots.leg2r import Leg2REnv, leg2r_reward, leg2r_termination
from torchrl_demorl.robots.quadruped import QuadrupedTGEnv, quadruped_termination
from torchrl_demorl.robots.registration import (
    LEG2R_ID,
    LEG2R_LINK_ID,
    LEG2R_LINK_V1_ID,
    LEG2R_LINK_V1_KWARGS,
    LEG2R_V1_ID,
    LEG2R_V1_KWARGS,
    QUADRUPED_TG_ID,
    register_envs,
)

__all__ = [
    "LEG2R_ID",
    "LEG2R_LINK_ID",
    "LEG2R_LINK_V1_ID",
    "LEG2R_LINK_V1_KWARGS",
    "LEG2R_V1_ID",
    "LEG2R_V1_KWARGS",
    "QUADRUPED_TG_ID",
    "Leg2REnv",
    "QuadrupedTGEnv",
    "leg2r_reward",
    "leg2r_termination",
    "quadruped_termination",
    "register_envs",
]

# gymnasium.make("torchrl_demorl/Leg2R-v0") works once this package is imported.
register_envs()
