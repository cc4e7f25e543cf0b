"""Evaluation in the real simulator: the planner's true gain, imagined labels, the critic."""

from __future__ import annotations

from torchrl_demorl.evaluation.data_quality import (
    critic_overestimation,
    label_errors,
    newest_transitions,
    pool_statistics,
    reuse_statistics,
    state_shift,
)
from torchrl_demorl.evaluation.planner_gain import (
    SIMULATOR_STATE_FROM_OBSERVATION,
    SimulatorReplay,
    gain_summary,
    measure_planner_gain,
    true_gain_of_round,
)
from torchrl_demorl.evaluation.seeded import SeededEvaluator

__all__ = [
    "SIMULATOR_STATE_FROM_OBSERVATION",
    "SeededEvaluator",
    "SimulatorReplay",
    "critic_overestimation",
    "gain_summary",
    "label_errors",
    "measure_planner_gain",
    "newest_transitions",
    "pool_statistics",
    "reuse_statistics",
    "state_shift",
    "true_gain_of_round",
]
