"""Planners: DMD-MPC over a model env, its shift models and its utility (weighting) rules."""

from __future__ import annotations

from torchrl_demorl.planners.dmd_mpc import DMDMPCPlanner
from torchrl_demorl.planners.shifts import (
    DMDShift,
    PolicyShift,
    PreviousMeanShift,
    ZeroShift,
    make_shift,
)
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility, MPPIUtility

__all__ = [
    "CEMEliteUtility",
    "DMDMPCPlanner",
    "DMDShift",
    "DMDUtility",
    "MPPIUtility",
    "PolicyShift",
    "PreviousMeanShift",
    "ZeroShift",
    "make_shift",
]
