"""World model: probabilistic ensemble, normalisers, training, termination functions."""

from __future__ import annotations

from torchrl_demorl.models.ensemble import ProbabilisticEnsemble, gaussian_nll
from torchrl_demorl.models.normalizer import Normalizer
from torchrl_demorl.models.termination import (
    get_termination_fn,
    known_termination_ids,
    register_termination_fn,
)
from torchrl_demorl.models.training import NonFiniteError, WorldModelTrainer, check_finite
from torchrl_demorl.models.world_model import WorldModel

__all__ = [
    "NonFiniteError",
    "Normalizer",
    "ProbabilisticEnsemble",
    "WorldModel",
    "WorldModelTrainer",
    "check_finite",
    "gaussian_nll",
    "get_termination_fn",
    "known_termination_ids",
    "register_termination_fn",
]
