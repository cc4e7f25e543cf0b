"""Collectors: imagined transitions on the model for ``D_MPC``, and what of them is stored."""

from __future__ import annotations

from torchrl_demorl.collectors.model_rollout import ModelRolloutCollector
from torchrl_demorl.collectors.stored_data import (
    LABELS,
    STORED_ACTIONS,
    EliteMean,
    IndependentElite,
    Pessimistic,
    PlanAndPolicyActions,
    PlannedActions,
    PolicyActionsAtPlannedStates,
    PolicyNoiseActions,
    SelectingElite,
    StoredActions,
    TransitionLabels,
    TwoPolicyActions,
    make_labels,
    make_stored_actions,
)

__all__ = [
    "LABELS",
    "STORED_ACTIONS",
    "EliteMean",
    "IndependentElite",
    "ModelRolloutCollector",
    "Pessimistic",
    "PlannedActions",
    "PlanAndPolicyActions",
    "TwoPolicyActions",
    "PolicyActionsAtPlannedStates",
    "PolicyNoiseActions",
    "SelectingElite",
    "StoredActions",
    "TransitionLabels",
    "make_labels",
    "make_stored_actions",
]
