"""Fit a :class:`~torchrl_demorl.models.world_model.WorldModel` on real transitions."""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import ReplayBuffer

from torchrl_demorl.models.ensemble import gaussian_nll
from torchrl_demorl.models.world_model import WorldModel
from torchrl_demorl.validation import (  # noqa: F401  (NonFiniteError, check_finite re-exported)
    NonFiniteError,
    check_finite,
    check_int,
    check_range,
)


class WorldModelTrainer:
    """Trains the ensemble of a world model on real transitions (MBPO recipe).

    Each call to :meth:`fit` takes *all* transitions given (a TorchRL replay
    buffer or a TensorDict), refits the input/target normalisers on the
    training split, holds out ``holdout_ratio`` of the data, and trains every
    member on its own shuffle of the training split with mini-batches of
    ``batch_size`` (one batched forward for all members per step). After
    each epoch the holdout MSE (normalised targets) of every member is
    measured; a member's best weights are kept whenever it improves by more
    than ``min_improvement`` (relative), and training stops after
    ``patience`` epochs in which no member improved, or at ``max_epochs`` /
    ``max_seconds`` (a wall-time guard, off by default: a fit it cuts short
    depends on the machine's speed, so two runs with the same seed differ;
    ``fit``'s metrics say which rule stopped it in ``stopped_by``). The
    best weights are restored and the
    ``num_elites`` members with the lowest holdout MSE become the elites.

    Data with NaN or inf is refused (:class:`NonFiniteError` with the counts
    per key) rather than dropped: a non-finite transition means a broken env
    or buffer, and a silent drop would hide it (NaN data would otherwise give
    NaN normalisers and weights).

    Calls warm-start from the previous fit: the weights and the Adam state
    (kept in this trainer, see :meth:`state_dict`) carry over.

    Args:
        world_model: the model to train (its ensemble and normalisers are
            updated in place).

    Keyword Args:
        lr: Adam learning rate.
        batch_size: mini-batch size per member.
        holdout_ratio: fraction of transitions held out for early stopping
            and elite selection.
        max_holdout: cap on the number of held-out transitions (MBPO: 5000).
        patience: epochs without improvement before stopping.
        min_improvement: relative holdout improvement that counts.
        min_steps_per_epoch: an "epoch" is at least this many mini-batch steps
            (several passes over small data sets), so that early stopping
            with ``patience`` epochs does not stop after a handful of
            gradient steps when ``D_ENV`` is still small (MBPO's epochs are
            never that small: it starts from 5,000 transitions).
        max_epochs: optional cap on epochs per :meth:`fit`.
        max_seconds: optional cap on wall time per :meth:`fit`.
        generator: optional ``torch.Generator`` for splits and shuffles.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> obs = torch.randn(512, 2)
        >>> act = torch.randn(512, 1)
        >>> data = TensorDict({
        ...     "observation": obs, "action": act,
        ...     "next": {"observation": obs + 0.1 * act, "reward": obs[:, :1]},
        ... }, [512])
        >>> ens = ProbabilisticEnsemble(3, 3, num_members=3, num_elites=2, hidden_features=32)
        >>> wm = WorldModel(ens, observation_dim=2, action_dim=1)
        >>> metrics = WorldModelTrainer(wm, max_epochs=3).fit(data)
        >>> metrics["epochs"], len(metrics["elites"])
        (3, 2)
    """

    @dataclass
    class _AcceptedKeys:
        """Transition keys read from the data (rename with ``set_keys``)."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")

    default_keys = _AcceptedKeys

    def __init__(
        self,
        world_model: WorldModel,
        *,
        lr: float = 1e-3,
        batch_size: int = 256,
        holdout_ratio: float = 0.2,
        max_holdout: int = 5000,
        patience: int = 5,
        min_improvement: float = 0.01,
        min_steps_per_epoch: int = 50,
        max_epochs: int | None = None,
        max_seconds: float | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if (
            isinstance(holdout_ratio, bool)
            or not isinstance(holdout_ratio, int | float)
            or not 0.0 < holdout_ratio < 1.0
        ):
            raise ValueError(f"holdout_ratio must be in (0, 1), got {holdout_ratio!r}")
        batch_size = check_int("batch_size", batch_size, 1)
        patience = check_int("patience", patience, 1)
        max_holdout = check_int("max_holdout", max_holdout, 1)
        min_steps_per_epoch = check_int("min_steps_per_epoch", min_steps_per_epoch, 0)
        min_improvement = check_range("min_improvement", min_improvement, 0, math.inf)
        # Checked here: the per-layer parameter groups below bypass Adam's own check on lr.
        if isinstance(lr, bool) or not (
            isinstance(lr, int | float) and lr > 0 and math.isfinite(lr)
        ):
            raise ValueError(f"lr must be a finite number > 0, got {lr!r}")
        if max_seconds is not None and (
            isinstance(max_seconds, bool)
            or not (isinstance(max_seconds, int | float) and max_seconds > 0)
        ):
            raise ValueError(f"max_seconds must be > 0 or None, got {max_seconds!r}")
        if max_epochs is not None:
            max_epochs = check_int("max_epochs", max_epochs, 1)
        self.world_model = world_model
        self.ensemble = world_model.ensemble
        self.batch_size = batch_size
        self.holdout_ratio = holdout_ratio
        self.max_holdout = max_holdout
        self.patience = patience
        self.min_improvement = min_improvement
        self.min_steps_per_epoch = min_steps_per_epoch
        self.max_epochs = max_epochs
        self.max_seconds = max_seconds
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {generator!r}")
        self.generator = generator
        # The fused kernel is ~20% faster per step on CPU than the foreach one.
        fused = self.ensemble.elites.device.type in ("cpu", "cuda")
        self.optimizer = torch.optim.Adam(self.ensemble.param_groups(lr), fused=fused)
        self.tensor_keys = self._AcceptedKeys()
        self.total_epochs = 0

    def set_keys(self, **kwargs: NestedKey) -> WorldModelTrainer:
        """Rename the transition keys (see :class:`WorldModelTrainer._AcceptedKeys`)."""
        from torchrl_demorl._utils import check_choice

        for key, value in kwargs.items():
            check_choice("trainer key", key, set(self._AcceptedKeys.__dataclass_fields__))
            setattr(self.tensor_keys, key, value)
        return self

    # -- data -------------------------------------------------------------
    def _inputs_targets(self, data: TensorDictBase | ReplayBuffer) -> tuple[Tensor, Tensor]:
        if isinstance(data, ReplayBuffer):
            if len(data) == 0:
                raise ValueError("cannot fit the world model on an empty replay buffer")
            data = data[: len(data)]
        if not isinstance(data, TensorDictBase):
            raise TypeError(
                f"fit expects a TensorDict or a torchrl ReplayBuffer, got {type(data).__name__}"
            )
        k = self.tensor_keys
        keys = [k.observation, k.action, k.next_observation, k.reward]
        missing = [key for key in keys if key not in data.keys(True)]
        if missing:
            raise KeyError(f"transitions need keys {keys}; missing {missing}")
        data = data.reshape(-1).to(self.world_model.device)
        wm = self.world_model
        n = data.shape[0]
        if n == 0:
            raise ValueError("no transitions given (0 rows): the world model needs data")
        # per transition: the key, its expected trailing shape(s), and what it is
        expected = {
            k.observation: ((wm.observation_dim,),),
            k.action: ((wm.action_dim,),),
            k.next_observation: ((wm.observation_dim,),),
            k.reward: ((), (1,)),
        }
        for key, shapes in expected.items():
            shape = tuple(data.get(key).shape[1:])
            if shape not in shapes:
                valid = " or ".join(str([n, *s]) for s in shapes)
                raise ValueError(
                    f"the fit data's {key!r} has shape {[n, *shape]} per batch of {n} "
                    f"transitions; the world model expects {valid}"
                )
        dtype = wm.input_normalizer.mean.dtype
        obs = data.get(k.observation).to(dtype)
        act = data.get(k.action).to(dtype)
        next_obs = data.get(k.next_observation).to(dtype)
        reward = data.get(k.reward).to(dtype).reshape(-1, 1)
        finite = {"observation": obs, "action": act, "next observation": next_obs, "reward": reward}
        rows = torch.stack([torch.isfinite(v).all(-1) for v in finite.values()], -1).all(-1)
        if not bool(rows.all()):
            counts = ", ".join(
                f"{name}: {int((~torch.isfinite(v).all(-1)).sum())}" for name, v in finite.items()
            )
            raise NonFiniteError(
                f"the fit data holds non-finite values (NaN/inf) in {int((~rows).sum())} of "
                f"{rows.numel()} transitions ({counts}); refusing to fit the world model on them"
            )
        inputs = torch.cat([obs, act], -1)
        targets = torch.cat([next_obs - obs, reward], -1)
        return inputs, targets

    # -- evaluation -------------------------------------------------------
    @torch.no_grad()
    def _evaluate(self, x: Tensor, y: Tensor, chunk: int = 8192) -> tuple[Tensor, Tensor]:
        """Per-member MSE and NLL on normalised targets, in chunks."""
        mse = torch.zeros(self.ensemble.num_members, device=x.device)
        nll = torch.zeros_like(mse)
        for start in range(0, x.shape[0], chunk):
            xb, yb = x[start : start + chunk], y[start : start + chunk]
            mean, logvar = self.ensemble(xb)
            weight = xb.shape[0] / x.shape[0]
            mse += (mean - yb).pow(2).flatten(1).mean(-1) * weight
            nll += gaussian_nll(mean, logvar, yb) * weight
        return mse, nll

    @torch.no_grad()
    def elite_mean_mse(self, data: TensorDictBase | ReplayBuffer) -> float:
        """MSE of the elites' mean prediction on ``data``, in normalised target units."""
        x, y = self._inputs_targets(data)
        x = self.world_model.input_normalizer.normalize(x)
        y = self.world_model.target_normalizer.normalize(y)
        mean, _ = self.ensemble(x, members=self.ensemble.elites)
        return float((mean.mean(0) - y).pow(2).mean())

    # -- training ---------------------------------------------------------
    def fit(self, data: TensorDictBase | ReplayBuffer, *, stop=None) -> dict:
        """Train on all transitions in ``data``; returns metrics for logging.

        Args:
            data: the transitions (a TensorDict or a replay buffer, e.g. ``D_ENV``).
            stop: optional callable checked after every epoch; when it returns ``True``
                the fit ends there (``stopped_by="stop"``) with the best weights so far
                restored and the elites chosen, as at any other end (a recipe's SIGTERM
                does not wait for patience).

        Returns:
            a dict with ``train_mse``, ``train_nll``, ``holdout_mse``,
            ``holdout_nll`` (lists, one value per member, at the restored
            best weights), ``elites``, ``elite_holdout_mse`` (mean over
            elites), ``epochs``, ``stopped_by`` (``"patience"``,
            ``"max_epochs"``, ``"max_seconds"`` or ``"stop"``), ``seconds`` and
            ``num_transitions``.

        Raises:
            NonFiniteError: the data holds NaN or inf.
        """
        start_time = time.perf_counter()
        inputs, targets = self._inputs_targets(data)
        n = inputs.shape[0]
        if n < 3:
            raise ValueError(
                f"need at least 3 transitions to fit with a holdout (2 to train, 1 held out), "
                f"got {n}"
            )
        # at least one held out and two to train, whatever the ratio gives on small data
        num_holdout = min(max(int(n * self.holdout_ratio), 1), self.max_holdout, n - 2)
        device = inputs.device
        perm = torch.randperm(n, device=device, generator=self.generator)
        train_idx, hold_idx = perm[num_holdout:], perm[:num_holdout]
        wm = self.world_model
        wm.input_normalizer.fit(inputs[train_idx])
        wm.target_normalizer.fit(targets[train_idx])
        x = wm.input_normalizer.normalize(inputs)
        y = wm.target_normalizer.normalize(targets)
        x_train, y_train = x[train_idx], y[train_idx]
        x_hold, y_hold = x[hold_idx], y[hold_idx]

        ens = self.ensemble
        num_members = ens.num_members
        best_mse, _ = self._evaluate(x_hold, y_hold)
        # Per-member tensors (stacked on dim 0); the log-variance bounds are shared.
        member_params = [n for n in ens.state_dict() if n.startswith(("weights.", "biases."))]
        best_state = copy.deepcopy(ens.state_dict())
        epochs = 0
        epochs_since_improvement = 0
        num_train = x_train.shape[0]
        ens.train()
        while True:
            # One independent shuffle per member (and per pass), so members see different
            # batches; small data sets get several passes per epoch.
            passes = max(1, math.ceil(self.min_steps_per_epoch * self.batch_size / num_train))
            order = torch.argsort(
                torch.rand(num_members, passes, num_train, device=device, generator=self.generator),
                dim=-1,
            ).flatten(1)
            for start in range(0, order.shape[1], self.batch_size):
                idx = order[:, start : start + self.batch_size]
                loss, _ = ens.loss(x_train[idx], y_train[idx])
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
            epochs += 1
            hold_mse, _ = self._evaluate(x_hold, y_hold)
            improved = (best_mse - hold_mse) / best_mse.clamp_min(1e-12) > self.min_improvement
            if improved.any():
                state = ens.state_dict()
                for name in member_params:
                    best_state[name][improved] = state[name][improved]
                best_mse = torch.where(improved, hold_mse, best_mse)
                epochs_since_improvement = 0
            else:
                epochs_since_improvement += 1
            elapsed = time.perf_counter() - start_time
            if epochs_since_improvement >= self.patience:
                stopped_by = "patience"
            elif self.max_epochs is not None and epochs >= self.max_epochs:
                stopped_by = "max_epochs"
            elif self.max_seconds is not None and elapsed >= self.max_seconds:
                stopped_by = "max_seconds"
            elif stop is not None and stop():
                stopped_by = "stop"
            else:
                continue
            break
        # Restore each member's best weights; shared log-variance bounds stay as trained.
        state = ens.state_dict()
        for name in member_params:
            state[name] = best_state[name]
        ens.load_state_dict(state)
        ens.eval()
        self.total_epochs += epochs

        train_eval = min(num_train, 20000)
        train_mse, train_nll = self._evaluate(x_train[:train_eval], y_train[:train_eval])
        hold_mse, hold_nll = self._evaluate(x_hold, y_hold)
        elites = torch.argsort(hold_mse)[: ens.num_elites]
        ens.set_elites(elites)
        return {
            "train_mse": train_mse.tolist(),
            "train_nll": train_nll.tolist(),
            "holdout_mse": hold_mse.tolist(),
            "holdout_nll": hold_nll.tolist(),
            "elites": elites.tolist(),
            "elite_holdout_mse": float(hold_mse[elites].mean()),
            "epochs": epochs,
            "stopped_by": stopped_by,
            "seconds": time.perf_counter() - start_time,
            "num_transitions": n,
        }

    def state_dict(self) -> dict:
        """Optimiser state and epoch counter (the model saves its own weights)."""
        return {"optimizer": self.optimizer.state_dict(), "total_epochs": self.total_epochs}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        missing = [key for key in ("optimizer", "total_epochs") if key not in state]
        if missing:
            raise KeyError(
                f"a WorldModelTrainer state needs 'optimizer' and 'total_epochs'; missing {missing}"
                " (pass what WorldModelTrainer.state_dict() returned)"
            )
        self.optimizer.load_state_dict(state["optimizer"])
        self.total_epochs = int(state["total_epochs"])
