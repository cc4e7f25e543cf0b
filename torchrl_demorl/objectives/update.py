"""SAC's gradient step and its optimisers: one place for the recipe and the benchmarks."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_demorl.validation import check_bool, check_key, check_keys, check_range, key_name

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
    # lr 0 is refused too: a run that never learns is a typo, not a setting
    check_range("lr", lr, 0.0, math.inf, open_low=True, open_high=True)
    if alpha_lr is not None:
        check_range("alpha_lr", alpha_lr, 0.0, math.inf, open_low=True, open_high=True)
    if fused is None:
        fused = loss.log_alpha.device.type in ("cpu", "cuda")
    fused = check_bool("fused", fused)
    adam = lambda params, rate: torch.optim.Adam(params, lr=rate, fused=fused)  # noqa: E731
    return {
        "actor": adam(loss.actor_network_params.values(True, True), lr),
        "qvalue": adam(loss.qvalue_network_params.values(True, True), lr),
        "alpha": adam([loss.log_alpha], lr if alpha_lr is None else alpha_lr),
    }


class PlannedActionConstraint:
    """TD3+BC's behaviour-cloning term toward the planned actions, on a batch's imagined rows.

    The planner's stored actions in ``D_MPC`` are better than the policy's in the model
    (issue 18); SAC alone learns them only through its critic. This term pulls the actor
    toward them directly, as TD3+BC (Fujimoto & Gu 2021) does toward a data set's
    actions and TD-M(PC)^2 (arXiv 2502.03550) toward a planner's:

    ``weight * lambda * mean_{imagined rows} || mu_pi(s) - a ||^2``

    added to SAC's loss, where ``mu_pi(s)`` is the actor's deterministic action (its
    ``TanhNormal``'s ``deterministic_sample``, in the action bounds), ``a`` the stored
    action, the squared norm summed over action dimensions and averaged over the
    imagined rows only (``imagined_key``: ``True`` for a ``D_MPC`` row; real rows never
    enter the term). With ``normalize=True`` (default) ``lambda`` is TD3+BC's scale:
    the batch's mean ``|min_i Q_i(s, mu_pi(s))|`` over all its rows, detached, so that
    ``weight`` is the term's size relative to the critic's (SAC's actor loss is
    ``alpha log pi - min Q``): TD3+BC's ``alpha = 2.5`` (its ``lambda Q`` against an
    unscaled MSE) is ``weight = 1 / 2.5 = 0.4`` here, up to TD3+BC's MSE being a mean over
    action dimensions (here their sum) and its first critic (here the min of both).
    ``normalize=False``: ``lambda = 1``. The term's gradient reaches the actor only (the
    critics' value is detached). A batch with no imagined row adds zero.

    Args:
        weight: the term's weight ``>= 0``, finite (``0``: SAC's update unchanged).

    Keyword Args:
        normalize: scale by the batch's mean ``|Q|`` (TD3+BC).
        imagined_key: the batch's bool ``[B]`` key marking imagined rows
            (:class:`~torchrl_demorl.data.MixedReplayBuffer`'s ``imagined_key``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
        >>> _ = torch.manual_seed(0)
        >>> actor, qvalue = make_sac_modules(3, Bounded(-1.0, 1.0, shape=(1,)), hidden_sizes=(8,))
        >>> loss, _ = make_sac_loss(actor, qvalue)
        >>> batch = TensorDict({"observation": torch.randn(4, 3), "action": torch.ones(4, 1),
        ...     "imagined": torch.tensor([False, False, True, True])}, [4])
        >>> term = PlannedActionConstraint(0.5, normalize=False)(loss, batch)
        >>> bool(term > 0), term.requires_grad
        (True, True)
    """

    def __init__(
        self, weight: float, *, normalize: bool = True, imagined_key: NestedKey = "imagined"
    ) -> None:
        self.weight = check_range("planned_action weight", weight, 0.0, math.inf, open_high=True)
        self.normalize = check_bool("normalize", normalize)
        self.imagined_key = check_key("imagined_key", imagined_key)

    def __repr__(self) -> str:
        return f"PlannedActionConstraint(weight={self.weight:g}, normalize={self.normalize})"

    def __call__(self, loss: SACLoss, batch: TensorDictBase) -> torch.Tensor:
        """The term (a scalar with the actor's graph) for ``batch`` under ``loss``'s networks."""
        if not isinstance(loss, SACLoss):
            raise TypeError(
                f"PlannedActionConstraint needs a torchrl SACLoss, got {type(loss).__name__}"
            )
        key = self.imagined_key
        what = "the batch of PlannedActionConstraint"
        check_keys(what, batch, ["observation", "action"])
        hint = f"mark the imagined rows with MixedReplayBuffer(imagined_key={key!r})"
        check_keys(what, batch, [key], hint=hint)
        imagined, rows = batch.get(key), batch.batch_size.numel()
        if imagined.dtype != torch.bool or imagined.numel() != rows:
            raise ValueError(
                f"{key_name(key)!r} must be bool, one flag per row ([{rows}]: True on the "
                f"imagined rows); got {imagined.dtype} {list(imagined.shape)}"
            )
        if rows == 0:
            raise ValueError("PlannedActionConstraint got an empty batch (0 rows)")
        mask = imagined.reshape(-1).to(batch.get("action").dtype)
        observation = batch.get("observation")
        td = TensorDict({"observation": observation}, batch.batch_size)
        actor = loss.actor_network
        with loss.actor_network_params.to_module(actor):
            mean = actor.get_dist(td).deterministic_sample
        if mean.shape != batch.get("action").shape:  # it would broadcast, silently
            raise ValueError(
                f"the batch's 'action' has shape {list(batch.get('action').shape)}, the actor's "
                f"actions {list(mean.shape)}: the stored actions must be the actor's"
            )
        squared = (mean - batch.get("action")).pow(2).reshape(mask.shape[0], -1).sum(-1)
        # a mean over the imagined rows, without a data-dependent shape (torch.compile)
        term = (squared * mask).sum() / mask.sum().clamp(min=1.0)
        if self.normalize:
            with torch.no_grad():
                scale = _min_q(loss, td.set("action", mean.detach())).abs().mean()
            term = term * scale
        return self.weight * term


def _min_q(loss: SACLoss, td: TensorDictBase) -> torch.Tensor:
    """``min_i Q_i(s, a)`` of the loss's online critics (vmapped over their parameters)."""
    qvalue = loss.qvalue_network

    def one_critic(params, data):
        with params.to_module(qvalue):
            return qvalue(data).get("state_action_value")

    q = torch.vmap(one_critic, (0, None), randomness="same")(loss.qvalue_network_params, td)
    return q.min(0).values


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
        constraint: an optional extra actor term ``constraint(loss, batch) -> scalar``
            added to the summed losses (e.g. :class:`PlannedActionConstraint`); ``None``
            (or a constraint of weight 0): SAC's step exactly. Its value is returned as
            ``loss_constraint``.

    Calling it on a batch returns the detached :data:`SAC_LOGS` of the loss (and
    ``loss_constraint`` with a constraint).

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
        constraint=None,
    ) -> None:
        if constraint is not None and not callable(constraint):
            raise TypeError(
                "constraint must be callable as constraint(loss, batch) -> scalar (e.g. "
                f"PlannedActionConstraint(weight)) or None, got {constraint!r}"
            )
        if constraint is not None and getattr(constraint, "weight", 1.0) == 0:
            constraint = None  # weight 0: today's step, bit for bit (no extra forward)
        if not isinstance(loss, SACLoss):
            raise TypeError(f"loss must be a TorchRL SACLoss (make_sac_loss); got {loss!r}")
        if not isinstance(target_updater, SoftUpdate):
            raise TypeError(
                "target_updater must be the loss's SoftUpdate (make_sac_loss returns both); "
                f"got {target_updater!r}"
            )
        compile = check_bool("compile", compile)
        self.constraint = constraint
        self.loss = loss
        self.target_updater = target_updater
        values = optimizers.values() if isinstance(optimizers, Mapping) else optimizers
        if not isinstance(values, Iterable):
            raise TypeError(
                "optimizers must be a mapping or an iterable of torch optimisers "
                f"(make_sac_optimizers); got {optimizers!r}"
            )
        self.optimizers = opts = tuple(values)
        if not opts:
            raise ValueError("SACUpdate needs at least one optimiser; got none")
        bad = [opt for opt in opts if not isinstance(opt, torch.optim.Optimizer)]
        if bad:
            raise TypeError(f"optimizers must be torch optimisers; got {bad[0]!r}")

        # A closure, not a method: what torch.compile traces is the step alone.
        def step(batch: TensorDictBase) -> TensorDictBase:
            losses = loss(batch)
            total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
            if constraint is not None:
                extra = constraint(loss, batch)
                if not isinstance(extra, torch.Tensor) or extra.dim() != 0:
                    raise ValueError(
                        "constraint(loss, batch) must return a scalar tensor (it is added to "
                        f"the loss), got {getattr(extra, 'shape', type(extra).__name__)}"
                    )
                total = total + extra
            for opt in opts:
                opt.zero_grad(set_to_none=True)
            total.backward()
            for opt in opts:
                opt.step()
            target_updater.step()
            logs = losses.select(*SAC_LOGS).detach()
            if constraint is not None:
                logs.set("loss_constraint", extra.detach())
            return logs

        self._step = torch.compile(step) if compile else step

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        return self._step(batch)
