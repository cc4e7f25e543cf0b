"""Planners: DMD-MPC over a model env, composed of a shift, a proposal, a utility, a stepper and
an iteration budget (:class:`DMDIterations`, with the cost-aware options of :mod:`.budget`), and
optionally a :class:`PolicyTail` that lets every score look past the horizon."""

from __future__ import annotations

from torchrl_demorl.planners.budget import (
    DMDIterations,
    EliteCarryOver,
    MeanChangeStop,
    PopulationDecay,
)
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
from torchrl_demorl.planners.tail import PolicyTail
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility, MPPIUtility

__all__ = [
    "CEMEliteUtility",
    "ColoredNoiseProposal",
    "DMDIterations",
    "DMDMPCPlanner",
    "DMDMPCPlannerConfig",
    "DMDShift",
    "DMDUtility",
    "EnsembleStepper",
    "EliteCarryOver",
    "EnvStepper",
    "FeedbackShift",
    "GaussianProposal",
    "MPPIUtility",
    "MeanChangeStop",
    "ModelStepper",
    "PolicyShift",
    "PolicyTail",
    "PopulationDecay",
    "PreviousMeanShift",
    "ZeroShift",
    "make_shift",
    "make_stepper",
]
