"""Evaluation of planners in the real simulator (true gain of the inner loop)."""

from __future__ import annotations

from torchrl_demorl.evaluation.planner_gain import (
    SIMULATOR_STATE_FROM_OBSERVATION,
    SimulatorReplay,
    gain_summary,
    measure_planner_gain,
    true_gain_of_round,
)

__all__ = [
    "SIMULATOR_STATE_FROM_OBSERVATION",
    "SimulatorReplay",
    "gain_summary",
    "measure_planner_gain",
    "true_gain_of_round",
]
