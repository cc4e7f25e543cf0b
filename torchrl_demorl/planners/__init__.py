"""Planners: DMD-MPC over a model env, composed of a shift, a proposal, a utility and a stepper."""

from __future__ import annotations

from torchrl_demorl.planners.config import DMDMPCPlannerConfig
from torchrl_demorl.planners.dmd_mpc import DMDMPCPlanner
from torchrl_demorl.planners.proposals import ColoredNoiseProposal, GaussianProposal
from torchrl_demorl.planners.shifts import (
    DMDShift,
    FeedbackShift,
    PolicyShift,
    PreviousMeanShift,
    ZeroShift,
    make_shift,
)
from torchrl_demorl.planners.steppers import (
    EnsembleStepper,
    EnvStepper,
    ModelStepper,
    make_stepper,
)
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility, MPPIUtility

__all__ = [
    "CEMEliteUtility",
    "ColoredNoiseProposal",
    "DMDMPCPlanner",
    "DMDMPCPlannerConfig",
    "DMDShift",
    "DMDUtility",
    "EnsembleStepper",
    "EnvStepper",
    "FeedbackShift",
    "GaussianProposal",
    "MPPIUtility",
    "ModelStepper",
    "PolicyShift",
    "PreviousMeanShift",
    "ZeroShift",
    "make_shift",
    "make_stepper",
]
