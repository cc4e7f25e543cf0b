"""Data: real-transition collection and mixed real/imagined sampling."""

from __future__ import annotations

from torchrl_demorl.data.collect import random_transitions
from torchrl_demorl.data.mixed import (
    TRANSITION_KEYS,
    MixedReplayBuffer,
    imagined_capacity,
    make_transition_buffer,
)
from torchrl_demorl.data.persistent import (
    LOG_KEYS,
    DiskTransitionLog,
    DiskTransitionReader,
    TransitionsLostError,
)

__all__ = [
    "LOG_KEYS",
    "DiskTransitionLog",
    "DiskTransitionReader",
    "TransitionsLostError",
    "TRANSITION_KEYS",
    "MixedReplayBuffer",
    "imagined_capacity",
    "make_transition_buffer",
    "random_transitions",
]
