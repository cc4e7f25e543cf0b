"""Data: real-transition collection and mixed real/imagined sampling."""

from __future__ import annotations

from torchrl_demorl.data.collect import random_transitions

__all__ = ["random_transitions"]
