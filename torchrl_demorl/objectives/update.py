"""SAC's gradient step and its optimisers: one place for the recipe and the benchmarks."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SACLoss, SoftUpdate

#: The entries of the loss's output that :class:`SACUpdate` returns (detached).
SAC_LOGS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def make_sac_optimizers(
    loss: SACLoss, *, lr: float = 3e-4, alpha_lr: float | None = None, fused: bool | None = None
) -> dict[str, torch.optim.Adam]:
    """One Adam each for the actor, the critics and the entropy coefficient of ``loss``.

    Args:
        loss: a ``SACLoss`` (or :class:`~torchrl_demorl.objectives.FusedSACLoss`).

    Keyword Args:
        lr: learning rate of the actor and the critics.
        alpha_lr: learning rate of ``log_alpha`` (``None``: ``lr``).
        fused: fused Adam, one kernel per parameter group (``None``: where the
            parameters' device has it, CPU and CUDA).

    Examples:
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
        >>> actor, qvalue = make_sac_modules(3, Bounded(-1.0, 1.0, shape=(1,)), hidden_sizes=(8,))
        >>> loss, _ = make_sac_loss(actor, qvalue)
        >>> {name: opt.defaults["lr"] for name, opt in make_sac_optimizers(loss, alpha_lr=1e-3).items()}
        {'actor': 0.0003, 'qvalue': 0.0003, 'alpha': 0.001}
    """
    if fused is None:
        fused = loss.log_alpha.device.type in ("cpu", "cuda")
    adam = lambda params, rate: torch.optim.Adam(params, lr=rate, fused=fused)  # noqa: E731
    return {
        "actor": adam(loss.actor_network_params.values(True, True), lr),
        "qvalue": adam(loss.qvalue_network_params.values(True, True), lr),
        "alpha": adam([loss.log_alpha], lr if alpha_lr is None else alpha_lr),
    }


class SACUpdate:
    """One SAC gradient step on a batch: the three losses summed, one backward, every
    optimiser steps, then the target networks' ``SoftUpdate``.

    Args:
        loss: the ``SACLoss`` (its ``loss_actor``, ``loss_qvalue`` and ``loss_alpha``).
        target_updater: the loss's ``SoftUpdate`` (stepped after the optimisers).
        optimizers: the optimisers, stepped in order (a mapping's values, or an iterable),
            e.g. :func:`make_sac_optimizers`.

    Keyword Args:
        compile: run the step through ``torch.compile``.

    Calling it on a batch returns the detached :data:`SAC_LOGS` of the loss.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
        >>> _ = torch.manual_seed(0)
        >>> actor, qvalue = make_sac_modules(3, Bounded(-1.0, 1.0, shape=(1,)), hidden_sizes=(8,))
        >>> loss, target_updater = make_sac_loss(actor, qvalue)
        >>> update = SACUpdate(loss, target_updater, make_sac_optimizers(loss))
        >>> batch = TensorDict({"observation": torch.randn(4, 3), "action": torch.rand(4, 1),
        ...     "next": {"observation": torch.randn(4, 3), "reward": torch.randn(4, 1),
        ...     "done": torch.zeros(4, 1, dtype=torch.bool),
        ...     "terminated": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> sorted(update(batch).keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> float(loss.log_alpha) != 0.0  # the entropy coefficient took a step from log(1)
        True
    """

    def __init__(
        self,
        loss: SACLoss,
        target_updater: SoftUpdate,
        optimizers: Mapping[str, torch.optim.Optimizer] | Iterable[torch.optim.Optimizer],
        *,
        compile: bool = False,
    ) -> None:
        self.loss = loss
        self.target_updater = target_updater
        values = optimizers.values() if isinstance(optimizers, Mapping) else optimizers
        self.optimizers = opts = tuple(values)
        if not opts:
            raise ValueError("SACUpdate needs at least one optimiser; got none")

        # A closure, not a method: what torch.compile traces is the step alone.
        def step(batch: TensorDictBase) -> TensorDictBase:
            losses = loss(batch)
            total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
            for opt in opts:
                opt.zero_grad(set_to_none=True)
            total.backward()
            for opt in opts:
                opt.step()
            target_updater.step()
            return losses.select(*SAC_LOGS).detach()

        self._step = torch.compile(step) if compile else step

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        return self._step(batch)
