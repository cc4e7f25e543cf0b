"""torchrl_demorl: M-DeMoRL (DMD-MPC accelerated SAC) as composable TorchRL parts."""

from __future__ import annotations

__version__ = "0.2.0"
