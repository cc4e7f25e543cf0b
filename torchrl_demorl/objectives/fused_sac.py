"""TorchRL's ``SACLoss`` with its forward pass written on tensors, critics batched.

Why: at SAC's usual sizes (two 256 x 256 critics, batch 256) on CPU, the
recipe's update through ``SACLoss.forward`` ran at 0.61-0.75 of the same
algorithm in plain PyTorch; through this class it runs at 0.93
(``python benchmarks/throughput.py``, 2 threads: 139 updates/s vs 107 for
``SACLoss`` and 149 for the bare update). The gap is not
arithmetic: ``SACLoss`` swaps stacked critic parameters into a module per
critic per call (``to_module``), builds a ``TanhNormal`` through
``ProbabilisticTensorDictModule`` twice, and routes every intermediate
through TensorDicts -- about 7,500 Python calls per update. This subclass
keeps everything ``SACLoss`` owns (parameters, target parameters,
``log_alpha``, target entropy, keys, value estimator's ``gamma``,
``state_dict``, ``SoftUpdate`` and ``SoftStateValue`` compatibility) and
replaces only :meth:`forward` with the same mathematics on tensors: both
critics in one ``torch.baddbmm`` per layer over their stacked parameters,
the tanh-Gaussian sample and log-probability written out. With the same RNG
state it returns the same losses and gradients as ``SACLoss``
(``tests/test_components.py``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.modules import TanhNormal
from torchrl.objectives import SACLoss

from torchrl_demorl._torchrl_private import safetanh_noeps, standard_normal
from torchrl_demorl.validation import check_keys


class FusedSACLoss(SACLoss):
    """``SACLoss`` (v2: two critics, learned entropy, TD(0) targets) with a tensor-level forward.

    Takes the same arguments as :class:`torchrl.objectives.SACLoss` and
    supports the configuration :func:`~torchrl_demorl.objectives.make_sac_loss`
    builds: a ``ProbabilisticActor`` whose first module maps the observation
    to ``(loc, scale)`` and whose distribution is ``TanhNormal`` with
    ``low``/``high`` bounds (no ``tanh_loc``); a critic ``ValueOperator`` over
    a TorchRL ``MLP`` reading ``(observation, action)``; ``loss_function="l2"``;
    a ``TD0Estimator`` value estimator; no prioritised weights. Anything else
    raises at construction (use ``SACLoss`` there).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.objectives import make_sac_modules
        >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(16,))
        >>> loss = FusedSACLoss(actor_network=actor, qvalue_network=qvalue, loss_function="l2")
        >>> batch = TensorDict(
        ...     {
        ...         "observation": torch.randn(8, 3),
        ...         "action": torch.rand(8, 1) * 4 - 2,
        ...         "next": {
        ...             "observation": torch.randn(8, 3),
        ...             "reward": torch.randn(8, 1),
        ...             "done": torch.zeros(8, 1, dtype=torch.bool),
        ...             "terminated": torch.zeros(8, 1, dtype=torch.bool),
        ...         },
        ...     },
        ...     [8],
        ... )
        >>> sorted(loss(batch).keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        problems = []
        if self._version != 2:
            problems.append("a value network (SAC v1)")
        if self.loss_function != "l2":
            problems.append(f"loss_function={self.loss_function!r} (only 'l2')")
        if getattr(self, "use_prioritized_weights", False) not in (False, "auto"):
            problems.append("prioritised weights")
        actor_mods = list(getattr(self.actor_network, "module", []))
        prob = actor_mods[-1] if actor_mods else None
        if (
            len(actor_mods) != 2
            or not isinstance(actor_mods[0], TensorDictModule)
            or getattr(prob, "distribution_class", None) is not TanhNormal
            or prob.distribution_kwargs.get("tanh_loc", False)
            or list(actor_mods[0].out_keys) != ["loc", "scale"]
        ):
            problems.append("an actor other than (loc, scale) -> TanhNormal")
        critic = getattr(self.qvalue_network, "module", None)
        if not isinstance(critic, nn.Sequential) or not all(
            isinstance(m, nn.Linear | nn.ReLU | nn.SiLU | nn.Tanh | nn.ELU) for m in critic
        ):
            problems.append("a critic other than an MLP of Linear layers and activations")
        if problems:
            raise ValueError(
                "FusedSACLoss supports the make_sac_modules networks with an l2 TD(0) loss; "
                "this configuration has " + "; ".join(problems) + ". Use torchrl's SACLoss."
            )
        # Plain attributes, not submodules: the state_dict stays SACLoss's, checkpoints swap.
        self.__dict__["_actor_net"] = actor_mods[0].module
        self.__dict__["_actor_dist"] = prob
        self._critic_layers = list(critic)
        (self._obs_key,) = actor_mods[0].in_keys
        self._critic_in_keys = list(self.qvalue_network.in_keys)
        linears = [m for m in critic if isinstance(m, nn.Linear)]
        self._critic_in_features = linears[0].in_features
        self._dtype = linears[0].weight.dtype

    def _check_batch(self, tensordict: TensorDictBase) -> None:
        """Keys, shapes and dtypes of a batch (Python only: no host sync)."""
        keys = self.tensor_keys
        nxt = lambda key: ("next", *((key,) if isinstance(key, str) else key))  # noqa: E731
        needed = list(dict.fromkeys([*self._critic_in_keys, self._obs_key, nxt(self._obs_key)]))
        needed += [nxt(keys.reward), nxt(keys.terminated)]
        check_keys("the SAC batch", tensordict, needed)
        batch = tuple(tensordict.batch_size)
        if tensordict.batch_size.numel() == 0:
            raise ValueError("the SAC batch is empty (0 transitions): the losses would be NaN")
        for key, shape in ((nxt(keys.reward), (*batch, 1)), (nxt(keys.terminated), (*batch, 1))):
            value = tensordict.get(key)
            if tuple(value.shape) != shape:
                raise ValueError(
                    f"the SAC batch's {key!r} must be {list(shape)} (one per transition), got "
                    f"{list(value.shape)}"
                )
        if tensordict.get(nxt(keys.terminated)).dtype != torch.bool:
            raise ValueError(
                f"the SAC batch's {nxt(keys.terminated)!r} must be bool, got "
                f"{tensordict.get(nxt(keys.terminated)).dtype}"
            )
        width = sum(tensordict.get(k).shape[-1] for k in self._critic_in_keys)
        if width != self._critic_in_features:
            sizes = {k: tensordict.get(k).shape[-1] for k in self._critic_in_keys}
            raise ValueError(
                f"the critics read {self._critic_in_features} features from "
                f"{self._critic_in_keys}; the batch has {sizes}"
            )
        for key in needed:
            value = tensordict.get(key)
            if value.is_floating_point() and value.dtype != self._dtype:
                raise ValueError(
                    f"the SAC batch's {key!r} is {value.dtype}, the networks are {self._dtype}: "
                    "cast the batch (e.g. batch.float())"
                )

    def _sample(self, observation: Tensor) -> tuple[Tensor, Tensor]:
        """Reparameterised tanh-Gaussian action and its log-probability (TanhNormal's)."""
        loc, scale = self._actor_net(observation)
        pre = loc + standard_normal(loc.shape, dtype=loc.dtype, device=loc.device) * scale
        action = safetanh_noeps(pre)  # TanhNormal's clamped tanh, same gradient
        log_prob = (
            -((pre - loc) ** 2) / (2 * scale**2) - scale.log() - 0.5 * math.log(2 * math.pi)
        ).sum(-1)
        # log |d tanh / d pre| (stable form), then the affine map onto [low, high].
        log_prob = log_prob - (2 * (math.log(2) - pre - F.softplus(-2 * pre))).sum(-1)
        kwargs = self._actor_dist.distribution_kwargs
        low, high = kwargs.get("low", -1.0), kwargs.get("high", 1.0)
        half_range = torch.as_tensor((high - low) / 2, dtype=loc.dtype, device=loc.device)
        log_prob = log_prob - half_range.log().expand_as(loc).sum(-1)
        return (high + low) / 2 + half_range * action, log_prob

    def _critics(self, params: TensorDictBase, inputs: list[Tensor]) -> Tensor:
        """All critics at once: ``[num_qvalue_nets, B, 1]`` from stacked parameters."""
        h = torch.cat(inputs, -1).expand(self.num_qvalue_nets, *inputs[0].shape[:-1], -1)
        layers = params["module"]
        for index, layer in enumerate(self._critic_layers):
            if isinstance(layer, nn.Linear):
                w, b = layers[str(index), "weight"], layers[str(index), "bias"]
                h = torch.baddbmm(b.unsqueeze(-2), h, w.transpose(-1, -2))
            else:
                h = layer(h)
        return h

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._check_batch(tensordict)
        keys = self.tensor_keys
        next_td = tensordict.get("next")
        critic_inputs = [tensordict.get(k) for k in self._critic_in_keys]
        alpha = self._alpha
        with torch.no_grad():
            next_obs = next_td.get(self._obs_key)
            next_action, next_log_prob = self._sample(next_obs)
            next_inputs = [
                next_action if k == keys.action else next_td.get(k) for k in self._critic_in_keys
            ]
            next_q = self._critics(self.target_qvalue_network_params, next_inputs)
            next_value = (next_q - alpha * next_log_prob.unsqueeze(-1)).min(0).values
            not_terminal = (~next_td.get(keys.terminated)).to(next_value.dtype)
            gamma = self.value_estimator.gamma
            target = (next_td.get(keys.reward) + gamma * not_terminal * next_value).squeeze(-1)
        q = self._critics(self.qvalue_network_params, critic_inputs).squeeze(-1)
        loss_qvalue = (q - target).pow(2).sum(0).mean()

        obs = tensordict.get(self._obs_key)
        action, log_prob = self._sample(obs)
        policy_inputs = [
            action if k == keys.action else tensordict.get(k) for k in self._critic_in_keys
        ]
        q_pi = self._critics(self.qvalue_network_params.detach(), policy_inputs)
        loss_actor = (alpha * log_prob - q_pi.min(0).values.squeeze(-1)).mean()
        log_prob = log_prob.detach()
        loss_alpha = (-self.log_alpha * (log_prob + self.target_entropy)).mean()
        tensordict.set(keys.priority, (q - target).abs().detach().max(0).values)
        return TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_qvalue": loss_qvalue,
                "loss_alpha": loss_alpha,
                "alpha": alpha,
                "entropy": -log_prob.mean(),
            },
            [],
        )
