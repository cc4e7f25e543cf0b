"""Planners: DMD-MPC over a model env and its utility (weighting) rules."""

from __future__ import annotations

from torchrl_demorl.planners.dmd_mpc import DMDMPCPlanner
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility, MPPIUtility

__all__ = ["CEMEliteUtility", "DMDMPCPlanner", "DMDUtility", "MPPIUtility"]
