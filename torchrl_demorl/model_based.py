"""The model-based part of Algorithm 1 as one component: fit ``f_phi`` on ``D_ENV``, fill ``D_MPC``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer

from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import make_transition_buffer
from torchrl_demorl.models.training import NonFiniteError, WorldModelTrainer, check_finite
from torchrl_demorl.validation import check_bool, check_int


class ModelBasedImagination:
    """Algorithm 1's model-based half: ``fit()`` on ``D_ENV``, then ``imagine(epoch) -> D_MPC``.

    It composes a built :class:`~torchrl_demorl.collectors.ModelRolloutCollector`,
    which owns ``D_ENV`` (its ``real_buffer``), the horizon and start-state schedules
    and what is stored. :meth:`fit` trains the world model ``f_phi`` on all of the
    collector's ``D_ENV`` (the trainer's holdout split, early stopping and elite
    selection) and refuses non-finite data or weights. :meth:`imagine` moves the
    collector to ``epoch`` (``set_epoch``: the horizon ``H``, the number of start
    states and the planner's horizon) and takes its next batch, as from any TorchRL
    collector (``next()``): DMD-MPC when the collector has a planner (M-DeMoRL,
    MoPAC), the policy's own rollouts on the model otherwise (MBPO), from start
    states sampled uniformly from ``D_ENV``. The transitions go to ``D_MPC``, which
    this component owns:

    - **retained** (default, MBPO's ``model_retain_epochs``): ``D_MPC`` is a
      FIFO sized for ``retain_epochs`` epochs of rounds at the largest horizon
      and start-state count the collector's schedules reach by ``last_epoch``;
      the oldest transitions are overwritten first;
    - **re-initialised** (``reinitialize=True``, Algorithm 1's literal
      "Initialize ``D_MPC``"): emptied before every round.

    Args:
        trainer: fits the world model (its ``world_model`` is the one the
            collector's model env steps).
        collector: the inner loop, an endless
            :class:`~torchrl_demorl.collectors.ModelRolloutCollector`
            (``total_batches=None``) built with ``D_ENV``.

    Keyword Args:
        retain_epochs: epochs of rounds that ``D_MPC`` keeps.
        rounds_per_epoch: model rounds per epoch (sizes ``D_MPC``).
        last_epoch: the last epoch of the run (sizes ``D_MPC`` for the largest
            schedule values reached; ``None``: the schedules' maxima).
        reinitialize: empty ``D_MPC`` before each round.
        device: where ``D_MPC`` is stored.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from torchrl_demorl.collectors import ModelRolloutCollector
        >>> from torchrl_demorl.data import make_transition_buffer
        >>> from torchrl_demorl.envs import EnsembleModelEnv
        >>> from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
        >>> _ = torch.manual_seed(0)
        >>> ens = ProbabilisticEnsemble(3, 3, num_members=3, num_elites=2, hidden_features=16)
        >>> wm = WorldModel(ens, observation_dim=2, action_dim=1)
        >>> model_env = EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(1,)))
        >>> policy = TensorDictModule(lambda o: o[..., :1].tanh(), in_keys=["observation"],
        ...     out_keys=["action"])
        >>> obs, act = torch.randn(64, 2), torch.rand(64, 1) * 2 - 1
        >>> d_env = make_transition_buffer(100)
        >>> _ = d_env.extend(TensorDict({"observation": obs, "action": act, "next": {
        ...     "observation": obs + 0.1 * act, "reward": obs[:, :1],
        ...     "terminated": torch.zeros(64, 1, dtype=torch.bool),
        ...     "done": torch.zeros(64, 1, dtype=torch.bool)}}, [64]))
        >>> collector = ModelRolloutCollector(model_env, d_env, policy=policy,
        ...     num_start_states=8, horizon=[0, 2, 1, 3])
        >>> mb = ModelBasedImagination(WorldModelTrainer(wm, max_epochs=2), collector,
        ...     retain_epochs=1, rounds_per_epoch=1)
        >>> mb.fit()["epochs"]
        2
        >>> len(mb.imagine(epoch=0))  # 8 start states x H = 1
        8
        >>> mb.capacity  # retained: a FIFO of 1 epoch x 1 round x 8 start states x H = 3 at most
        24
        >>> len(mb.imagine(epoch=2)), mb.horizon  # 8 + 8 x 3 written, the oldest 8 overwritten
        (24, 3)
    """

    def __init__(
        self,
        trainer: WorldModelTrainer,
        collector: ModelRolloutCollector,
        *,
        retain_epochs: int = 1,
        rounds_per_epoch: int = 1,
        last_epoch: int | None = None,
        reinitialize: bool = False,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(trainer, WorldModelTrainer):
            raise TypeError(
                f"trainer must be a WorldModelTrainer (it fits the world model), got "
                f"{type(trainer).__name__}"
            )
        _check_collector(collector, trainer)
        retain_epochs = check_int("retain_epochs", retain_epochs, 1)
        rounds_per_epoch = check_int("rounds_per_epoch", rounds_per_epoch, 1)
        if last_epoch is not None:
            last_epoch = check_int("last_epoch", last_epoch, 0)
        reinitialize = check_bool("reinitialize", reinitialize)
        self.trainer = trainer
        self.world_model = trainer.world_model
        self.collector = collector
        self.reinitialize = reinitialize
        # D_MPC's size: the largest round the collector's schedules reach by last_epoch
        steps = _max(collector.horizon_schedule, last_epoch)
        store_steps = collector.store_steps
        if store_steps is not None and store_steps > steps:  # would store every step, silently
            raise ValueError(
                f"store_steps={store_steps} is more than every horizon of the run (at most "
                f"{steps}: {collector.horizon_schedule!r}), so it would store every step; "
                f"allowed: 1 to {steps}, or None to store every step"
            )
        if store_steps is not None:  # the first k steps of each rollout only
            steps = store_steps
        # a stored-actions option may store more than one transition per kept step
        per_state = collector.stored_actions.transitions_per_state
        per_state *= 1 + collector.branch_steps  # the branch's states are planned from too
        per_round = _max(collector.start_schedule, last_epoch) * steps * per_state
        self.capacity = max(
            1, per_round * rounds_per_epoch * (1 if reinitialize else retain_epochs)
        )
        self.d_mpc = make_transition_buffer(self.capacity, device=device or "cpu")
        self.last_fit: dict = {}

    # -- Algorithm 1 ---------------------------------------------------------
    def fit(self, *, stop=None) -> dict:
        """Train ``f_phi`` on all of ``D_ENV`` (the collector's, where the start states come from).

        ``stop``: optional callable checked after every epoch (``WorldModelTrainer.fit``):
        a recipe's SIGTERM ends the fit there (``stopped_by="stop"``).

        Raises:
            NonFiniteError: ``D_ENV`` holds NaN/inf (refused, with counts per
                key), or the fitted weights or holdout errors are not finite.
        """
        metrics = self.trainer.fit(self.d_env, stop=stop)
        check_finite(
            "the world model after fitting",
            {name: p for name, p in self.world_model.named_parameters()}
            | {"holdout_mse": torch.tensor(metrics["holdout_mse"])},
        )
        self.last_fit = metrics
        return metrics

    @torch.no_grad()
    def imagine(self, epoch: int) -> ReplayBuffer:
        """One inner-loop round at ``epoch``'s horizon and start states; returns ``D_MPC``.

        A world model fitted elsewhere (a fixed model shared by several runs, as in
        ``benchmarks/mechanism.py``) imagines without :meth:`fit`.
        """
        self.collector.set_epoch(epoch)
        batch = self.collector.next()  # DMD-MPC (or the policy) on f_phi from x_{t,0} ~ D_ENV
        check_finite("the imagined transitions (inner-loop output)", _tensors(batch))
        if self.reinitialize:
            self.d_mpc.empty()  # Algorithm 1: "Initialize D_MPC" every round
        if batch.batch_size.numel():  # TensorDict.numel() is 1 when empty
            self.d_mpc.extend(batch.to(self.d_mpc.storage.device))  # D_MPC <- D_MPC U {...}
        return self.d_mpc

    # -- bookkeeping ----------------------------------------------------------
    @property
    def d_env(self) -> ReplayBuffer:
        """``D_ENV``: the collector's real buffer, fitted on and sampled for start states."""
        return self.collector.real_buffer

    @property
    def planner(self):
        """The collector's planner (``None``: the policy's rollouts, MBPO)."""
        return self.collector.planner

    @property
    def horizon(self) -> int:
        """The current horizon ``H`` (the collector's)."""
        return self.collector.horizon

    @property
    def last_stats(self) -> dict:
        """Statistics of the last round (planner improvement, sizes)."""
        return {**self.collector.last_stats, "d_mpc_size": len(self.d_mpc)}

    def state_dict(self) -> dict:
        """World model, trainer, the collector's state and the filled part of ``D_MPC``."""
        return {
            "world_model": self.world_model.state_dict(),
            "trainer": self.trainer.state_dict(),
            "collector": dict(self.collector.state_dict()),
            "d_mpc": filled_buffer_state(self.d_mpc),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned (a foreign dict is refused, naming its keys).

        A state saved before the collector's was part of it (no ``"collector"``) restores
        the rest; the collector keeps its own.
        """
        missing = [k for k in ("world_model", "trainer", "d_mpc") if k not in state]
        if missing:
            raise KeyError(
                "a ModelBasedImagination state needs 'world_model', 'trainer' and 'd_mpc' (what "
                f"state_dict() returns); missing {missing}; it has: {sorted(map(str, state))}"
            )
        self.world_model.load_state_dict(state["world_model"])
        self.trainer.load_state_dict(state["trainer"])
        if state.get("collector") is not None:
            self.collector.load_state_dict(state["collector"])
        load_filled_buffer_state(self.d_mpc, state["d_mpc"])


def _check_collector(collector, trainer: WorldModelTrainer) -> None:
    """Refuse a collector :class:`ModelBasedImagination` cannot run round after round."""
    if not isinstance(collector, ModelRolloutCollector):
        raise TypeError(
            "collector must be a ModelRolloutCollector (model_env, d_env, planner= or policy=, "
            f"num_start_states=, horizon=), got {type(collector).__name__}"
        )
    if collector.real_buffer is None:
        raise ValueError(
            "the collector has no D_ENV (real_buffer=None): build it with "
            "ModelRolloutCollector(model_env, d_env, ...); fit() and the start states read it"
        )
    if collector.total_batches is not None:
        raise ValueError(
            f"the collector stops after total_batches={collector.total_batches}, but imagine() "
            "takes one batch per round for the whole run: build it with total_batches=None"
        )
    model = getattr(collector.model_env, "world_model", None)
    if model is not None and model is not trainer.world_model:
        raise ValueError(
            "the collector's model env steps another world model than the trainer fits: build "
            "the model env on trainer.world_model (EnsembleModelEnv(trainer.world_model, ...))"
        )


def filled_buffer_state(buffer: ReplayBuffer) -> dict:
    """The filled part of a replay buffer, in write order, and its length (not its capacity).

    The buffer's own ``state_dict`` stores the whole preallocated storage (for
    ``D_ENV``, a million rows); this keeps only the rows written, oldest first,
    through public calls (``buffer[:n]``), so a restored buffer overwrites
    the oldest rows next just as the original would.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rb = make_transition_buffer(4)
        >>> _ = rb.extend(TensorDict({"x": torch.arange(6.0)}, [6]))  # 4, 5 overwrote 0, 1
        >>> state = filled_buffer_state(rb)
        >>> state["data"]["x"].tolist()
        [2.0, 3.0, 4.0, 5.0]
        >>> rb2 = make_transition_buffer(4); load_filled_buffer_state(rb2, state)
        >>> _ = rb2.extend(TensorDict({"x": torch.tensor([6.0])}, [1]))
        >>> sorted(rb2[:4]["x"].tolist())  # 2.0, the oldest, was overwritten
        [3.0, 4.0, 5.0, 6.0]
    """
    n = len(buffer)
    if n == 0:
        return {"data": None, "length": 0}
    capacity = buffer.storage.max_size
    data = buffer[:n]
    # Oldest first: the write cursor is where the next row goes (the oldest row once full).
    cursor = int(buffer.write_count) % capacity if n == capacity else 0
    if cursor:
        order = torch.cat([torch.arange(cursor, n), torch.arange(0, cursor)])
        data = data[order]
    return {"data": data.clone(), "length": n}


def load_filled_buffer_state(buffer: ReplayBuffer, state: dict) -> None:
    """Refill an empty buffer with what :func:`filled_buffer_state` returned."""
    if state["data"] is not None:
        buffer.extend(state["data"])


def _max(schedule, last_epoch: int | None) -> int:
    if last_epoch is None:
        return int(schedule.bounds[1])
    return int(max(schedule(0), schedule(last_epoch)))


def _tensors(td: TensorDictBase) -> dict:
    return {str(k): v for k, v in td.items(True, True) if v.is_floating_point()}


__all__ = [
    "ModelBasedImagination",
    "NonFiniteError",
    "filled_buffer_state",
    "load_filled_buffer_state",
]
