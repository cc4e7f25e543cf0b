"""Environments: the learned-model env and analytic model envs.

The paper's robot tasks live in :mod:`torchrl_demorl.robots` (MuJoCo, PyBullet);
importing this package imports neither and registers no gymnasium id.
"""

from __future__ import annotations

from torchrl_demorl._deprecation import warn_deprecated
from torchrl_demorl.envs.model_env import EnsembleModelEnv

__all__ = ["EnsembleModelEnv"]

# 0.1 exported the robot tasks here; they moved to torchrl_demorl.robots (kept until 0.3)
_MOVED_TO_ROBOTS = (
    "LEG2R_ID",
    "QUADRUPED_TG_ID",
    "Leg2REnv",
    "QuadrupedTGEnv",
    "leg2r_termination",
    "quadruped_termination",
    "register_envs",
)


def __getattr__(name: str):
    """0.1's names of the robot tasks, with a ``DeprecationWarning`` naming their new home.

    Examples:
        >>> import warnings
        >>> import torchrl_demorl.envs
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     torchrl_demorl.envs.LEG2R_ID
        'torchrl_demorl/Leg2R-v0'
        >>> "Use torchrl_demorl.robots.LEG2R_ID instead" in str(caught[0].message)
        True
    """
    if name in _MOVED_TO_ROBOTS:
        warn_deprecated(f"torchrl_demorl.envs.{name}", replacement=f"torchrl_demorl.robots.{name}")
        import torchrl_demorl.robots as robots  # imports MuJoCo and PyBullet, registers ids

        return getattr(robots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
