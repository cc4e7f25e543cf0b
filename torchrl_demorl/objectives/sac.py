"""SAC networks and loss, assembled from TorchRL parts."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_demorl.objectives.fused_sac import FusedSACLoss
from torchrl_demorl.validation import check_bool, check_int, check_positive, check_range


def make_sac_modules(
    observation_dim: int,
    action_spec: Bounded,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    device: torch.device | str | None = None,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """SAC's tanh-Gaussian actor and a Q-network, as TorchRL modules.

    The actor reads ``"observation"`` and writes ``"loc"``, ``"scale"`` and
    ``"action"`` (bounded by ``action_spec`` through ``TanhNormal``); the
    critic reads ``"observation"`` and ``"action"`` and writes
    ``"state_action_value"``. Same layout as TorchRL's SAC example.

    Args:
        observation_dim: size of ``"observation"``.
        action_spec: bounded action spec (no batch dims).

    Keyword Args:
        hidden_sizes: hidden layer widths of both networks.
        activation: hidden activation class.
        device: where the parameters live.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)))
        >>> td = actor(TensorDict({"observation": torch.randn(4, 3)}, [4]))
        >>> bool((td["action"].abs() <= 2).all()), qvalue(td)["state_action_value"].shape
        (True, torch.Size([4, 1]))
    """
    observation_dim = check_int("observation_dim", observation_dim, 1)
    if isinstance(hidden_sizes, str) or not isinstance(hidden_sizes, Sequence):
        raise TypeError(
            f"hidden_sizes must be a sequence of layer widths, e.g. (256, 256); got {hidden_sizes!r}"
        )
    hidden_sizes = [check_int("hidden_sizes entry", h, 1) for h in hidden_sizes]
    if not isinstance(action_spec, Bounded) or not bool(
        torch.isfinite(action_spec.space.low).all() & torch.isfinite(action_spec.space.high).all()
    ):
        raise ValueError(
            "action_spec must be a Bounded spec with finite low and high (the tanh-Gaussian "
            f"actor maps onto [low, high]), got {action_spec!r}"
        )
    action_dim = action_spec.shape[-1]
    actor_mlp = MLP(
        in_features=observation_dim,
        out_features=2 * action_dim,
        num_cells=list(hidden_sizes),
        activation_class=activation,
        device=device,
    )
    actor_net = nn.Sequential(
        actor_mlp, NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4)
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec.to(device) if device is not None else action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={
            "low": action_spec.space.low.to(device),
            "high": action_spec.space.high.to(device),
        },
        return_log_prob=False,
    )
    qvalue = ValueOperator(
        MLP(
            in_features=observation_dim + action_dim,
            out_features=1,
            num_cells=list(hidden_sizes),
            activation_class=activation,
            device=device,
        ),
        in_keys=["observation", "action"],
    )
    return actor, qvalue


def make_sac_loss(
    actor: ProbabilisticActor,
    qvalue: ValueOperator,
    *,
    gamma: float = 0.99,
    polyak: float = 0.995,
    target_entropy: float | str = "auto",
    alpha_init: float = 1.0,
    deactivate_vmap: bool = True,
    fused: bool = True,
) -> tuple[SACLoss, SoftUpdate]:
    """TorchRL's ``SACLoss`` (two critics, learned entropy) and its ``SoftUpdate``.

    By default the loss is :class:`FusedSACLoss`: ``SACLoss`` with the same
    parameters, state and results, its forward written on tensors with both
    critics batched (1.31x the updates per second on 2 CPU threads; see its docstring).
    ``fused=False`` gives TorchRL's ``SACLoss`` itself.

    Args:
        actor: the actor of :func:`make_sac_modules`.
        qvalue: the critic of :func:`make_sac_modules`.

    Keyword Args:
        gamma: discount.
        polyak: target-network averaging factor (``eps`` of ``SoftUpdate``).
        target_entropy: a number, or ``"auto"`` for ``-|A|``.
        alpha_init: initial entropy coefficient.
        deactivate_vmap: (``fused=False`` only) evaluate the two critics in a loop
            (as fast as ``vmap`` eagerly on CPU). Pass ``False`` under ``torch.compile``:
            the loop path changes tensordict's pytree registry on every call, which makes
            dynamo recompile each step (measured: ~30x slower than eager).
        fused: use :class:`FusedSACLoss` (default) rather than ``SACLoss``.

    Examples:
        >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(16,))
        >>> loss, updater = make_sac_loss(actor, qvalue)
        >>> float(loss.target_entropy)
        -1.0
    """
    for name, module in (("actor", actor), ("qvalue", qvalue)):
        if not isinstance(module, TensorDictModuleBase):
            raise TypeError(
                f"{name} must be a TensorDict module (make_sac_modules gives both); got "
                f"{type(module).__name__}"
            )
    check_range("gamma", gamma, 0, 1, open_low=True)
    check_range("polyak", polyak, 0, 1)
    check_positive("alpha_init", alpha_init)
    if target_entropy != "auto":
        if isinstance(target_entropy, bool) or not isinstance(target_entropy, numbers.Real):
            raise ValueError(f"target_entropy must be a number or 'auto', got {target_entropy!r}")
        if not math.isfinite(target_entropy):  # a NaN / inf target makes alpha's loss NaN
            raise ValueError(f"target_entropy must be finite or 'auto', got {target_entropy!r}")
    fused = check_bool("fused", fused)
    deactivate_vmap = check_bool("deactivate_vmap", deactivate_vmap)
    loss = (FusedSACLoss if fused else SACLoss)(
        actor_network=actor,
        qvalue_network=qvalue,
        num_qvalue_nets=2,
        loss_function="l2",
        deactivate_vmap=deactivate_vmap,
        delay_actor=False,
        delay_qvalue=True,
        alpha_init=alpha_init,
        target_entropy=target_entropy,
    )
    loss.make_value_estimator(gamma=gamma)
    return loss, SoftUpdate(loss, eps=polyak)
