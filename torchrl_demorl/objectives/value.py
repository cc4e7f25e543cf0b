"""Soft state value ``V(x)`` from SAC's actor and critics (the planner's terminal cost)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss

from torchrl_demorl.objectives.fused_sac import FusedSACLoss
from torchrl_demorl.validation import check_bool, check_int, check_keys


def check_num_samples(num_samples) -> int:
    """:class:`SoftStateValue`'s ``num_samples``, an integer ``>= 1`` (checked here only).

    Examples:
        >>> check_num_samples(0)
        Traceback (most recent call last):
        ...
        ValueError: num_samples must be an integer >= 1; got 0
    """
    return check_int("num_samples", num_samples, 1)


class SoftStateValue(TensorDictModuleBase):
    """``V(x) = E_{a ~ pi(.|x)} [ min_i Q_i(x, a) - alpha log pi(a|x) ]``.

    The soft value of SAC (Haarnoja et al. 2018), estimated with
    ``num_samples`` actions per state, used as the terminal term
    ``gamma^H V(x_H)`` of the DMD-MPC score. It reads the actor, the critic
    parameters and the entropy coefficient straight from a TorchRL
    :class:`~torchrl.objectives.SACLoss` (:meth:`from_sac_loss`), so it always
    uses the current networks without copies. The critics are evaluated
    together with ``torch.vmap`` over their stacked parameters, as
    ``SACLoss`` itself does.

    Args:
        actor: probabilistic actor (reads ``"observation"``, ``get_dist``).
        qvalue_network: critic module template (reads observation and action,
            writes ``"state_action_value"``).
        qvalue_params: critic parameters stacked on dim 0 (one slice per critic).
        log_alpha: log entropy coefficient (tensor, read at call time).

    Keyword Args:
        actor_params: optional actor parameters to call the actor with.
        num_samples: actions sampled per state.
        value_key: output key.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.objectives import make_sac_modules
        >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(32, 32))
        >>> loss = SACLoss(actor, qvalue, num_qvalue_nets=2)
        >>> value = SoftStateValue.from_sac_loss(loss)
        >>> value(TensorDict({"observation": torch.randn(5, 4, 3)}, [5, 4]))["state_value"].shape
        torch.Size([5, 4, 1])
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        qvalue_network: TensorDictModuleBase,
        qvalue_params: TensorDictBase,
        log_alpha: torch.Tensor,
        *,
        actor_params: TensorDictBase | None = None,
        num_samples: int = 1,
        value_key: NestedKey = "state_value",
    ) -> None:
        super().__init__()
        num_samples = check_num_samples(num_samples)
        # Plain attributes (not submodules): the SAC loss owns these parameters.
        self.__dict__["_actor"] = actor
        self.__dict__["_qvalue"] = qvalue_network
        self.__dict__["_qvalue_params"] = qvalue_params
        self.__dict__["_actor_params"] = actor_params
        self.__dict__["_log_alpha"] = log_alpha
        self.num_samples = num_samples
        self.in_keys = list(actor.in_keys)
        self.out_keys = [value_key]
        self.value_key = value_key

    @classmethod
    def from_sac_loss(
        cls,
        loss: SACLoss,
        *,
        target: bool = False,
        use_target: bool | None = None,
        **kwargs,
    ) -> SoftStateValue:
        """Soft value of a TorchRL ``SACLoss`` (its online or its target critics).

        ``target=True`` reads the loss's ``target_qvalue_network_params`` (the
        polyak-averaged critics that ``SoftUpdate`` moves in place), so a planner
        scoring its candidates with ``gamma^H V(x_H)`` does not select on the online
        critic's latest errors (issue 18; TD-M(PC)^2, arXiv 2502.03550). With
        ``num_samples=n`` (a keyword argument of the constructor) the expectation over
        ``a ~ pi`` is a mean of ``n`` samples: variance ``1/n`` of one sample's.
        ``use_target`` is the former name of ``target``.

        With a :class:`~torchrl_demorl.objectives.FusedSACLoss` the value is
        computed on tensors by the loss's own sampler and batched critics (the
        same law as the tensordict path, ~5x less overhead: it is the planner's
        terminal cost on every candidate batch).

        Examples:
            >>> from torchrl.data import Bounded
            >>> from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
            >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(8,))
            >>> loss, _ = make_sac_loss(actor, qvalue)
            >>> value = SoftStateValue.from_sac_loss(loss, target=True, num_samples=4)
            >>> value._qvalue_params is loss.target_qvalue_network_params, value.num_samples
            (True, 4)
        """
        if not isinstance(loss, SACLoss):
            raise TypeError(f"from_sac_loss needs a torchrl SACLoss, got {type(loss).__name__}")
        if use_target is not None:  # "no" would be truthy: the former name is checked too
            target = check_bool("from_sac_loss's use_target", use_target)
        if not isinstance(target, bool):
            raise TypeError(f"from_sac_loss's target must be True or False, got {target!r}")
        params = loss.target_qvalue_network_params if target else loss.qvalue_network_params
        value = cls(
            loss.actor_network,
            loss.qvalue_network,
            params,
            loss.log_alpha,
            actor_params=loss.actor_network_params,
            **kwargs,
        )
        if isinstance(loss, FusedSACLoss) and list(value.in_keys) == [loss._obs_key]:
            value.__dict__["_fused"] = loss
            linear = next(m for m in loss._actor_net.modules() if isinstance(m, torch.nn.Linear))
            value._observation_dim = linear.in_features
        return value

    def _q_min(self, td: TensorDictBase) -> torch.Tensor:
        qvalue = self._qvalue

        def one_critic(params, data):
            with params.to_module(qvalue):
                return qvalue(data).get("state_action_value")

        q = torch.vmap(one_critic, (0, None), randomness="same")(self._qvalue_params, td)
        return q.min(0).values

    def _fused_value(self, observation: torch.Tensor) -> torch.Tensor:
        loss = self.__dict__["_fused"]
        n = observation.shape[0]
        if self.num_samples > 1:
            # [S * N, D]: the batched critics take one flat batch (a [S, N, D] one fails)
            observation = observation.repeat(self.num_samples, 1)
        action, log_prob = loss._sample(observation)
        inputs = [action if k == "action" else observation for k in loss._critic_in_keys]
        q = loss._critics(self._qvalue_params, inputs).min(0).values
        value = q - self._log_alpha.exp() * log_prob.unsqueeze(-1)
        return value.reshape(self.num_samples, n, 1).mean(0) if self.num_samples > 1 else value

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        check_keys("the tensordict given to SoftStateValue", tensordict, self.in_keys)
        batch = tensordict.batch_size
        if "_fused" in self.__dict__:
            observation = tensordict.get(self.in_keys[0])
            expected = self._observation_dim
            if observation.shape[-1] != expected:
                raise ValueError(
                    f"SoftStateValue expects {self.in_keys[0]!r} [..., {expected}], got "
                    f"{tuple(observation.shape)}"
                )
            dtype = self._log_alpha.dtype
            if observation.dtype != dtype:  # e.g. float64 states: the networks' own dtype
                observation = observation.to(dtype)
            flat = observation.reshape(-1, observation.shape[-1])
            value = self._fused_value(flat).reshape(*batch, 1)
            tensordict.set(self.value_key, value)
            return tensordict
        td = tensordict.select(*self.in_keys)
        if self.num_samples > 1:
            td = td.unsqueeze(0).expand(self.num_samples, *batch).clone()
        with set_exploration_type(ExplorationType.RANDOM):
            if self._actor_params is not None:
                with self._actor_params.to_module(self._actor):
                    dist = self._actor.get_dist(td)
            else:
                dist = self._actor.get_dist(td)
            action = dist.rsample()
            log_prob = dist.log_prob(action)
        td.set("action", action)
        q = self._q_min(td)
        value = q - self._log_alpha.exp() * log_prob.unsqueeze(-1)
        if self.num_samples > 1:
            value = value.mean(0)
        tensordict.set(self.value_key, value)
        return tensordict
