"""The model-based part of Algorithm 1 (fit / imagine, D_MPC), and its non-finite guards."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded

from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.model_based import (
    ModelBasedImagination,
    filled_buffer_state,
    load_filled_buffer_state,
)
from torchrl_demorl.models import (
    NonFiniteError,
    ProbabilisticEnsemble,
    WorldModel,
    WorldModelTrainer,
)
from torchrl_demorl.schedules import TruncatedLinearSchedule

from helpers import fake_transitions, transition_buffer


def transitions(n: int, *, seed: int = 0) -> TensorDict:
    """A 2-d drift whose reward is the first coordinate."""
    return fake_transitions(n, obs_dim=2, seed=seed, reward=lambda obs, act: obs[:, :1])


def component(real=None, *, horizon=2, start_states=8, **kwargs) -> ModelBasedImagination:
    """The component on a collector over ``real`` (``D_ENV``; default 64 finite transitions)."""
    torch.manual_seed(0)
    ens = ProbabilisticEnsemble(3, 3, num_members=3, num_elites=2, hidden_features=16)
    wm = WorldModel(ens, observation_dim=2, action_dim=1)
    env = EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(1,)))
    policy = TensorDictModule(
        lambda o: o[..., :1].tanh(), in_keys=["observation"], out_keys=["action"]
    )
    real = transition_buffer(transitions(64)) if real is None else real
    collector = ModelRolloutCollector(
        env, real, policy=policy, num_start_states=start_states, horizon=horizon
    )
    kwargs = {"rounds_per_epoch": 1, **kwargs}
    return ModelBasedImagination(WorldModelTrainer(wm, max_epochs=2), collector, **kwargs)


@pytest.mark.parametrize(
    ("key", "value"), [("observation", float("nan")), (("next", "reward"), float("inf"))]
)
def test_fit_refuses_non_finite_data_with_counts(key, value):
    data = transitions(64)
    data[key][[3, 7]] = value
    mb = component(transition_buffer(data))
    before = {k: v.clone() for k, v in mb.world_model.state_dict().items()}
    with pytest.raises(NonFiniteError, match="in 2 of 64 transitions"):
        mb.fit()
    after = mb.world_model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # nothing was fitted


def test_fit_refuses_non_finite_weights():
    mb = component()
    with torch.no_grad():
        next(mb.world_model.ensemble.parameters()).fill_(float("nan"))
    with pytest.raises(NonFiniteError, match="the world model after fitting"):
        mb.fit()


def test_trainer_refuses_a_negative_learning_rate():
    ens = ProbabilisticEnsemble(3, 3, num_members=2, num_elites=1, hidden_features=8)
    with pytest.raises(ValueError, match="lr must be a finite number > 0, got -1"):
        WorldModelTrainer(WorldModel(ens, observation_dim=2, action_dim=1), lr=-1)


def test_fit_is_bounded_by_epochs_and_says_what_stopped_it():
    mb = component()
    assert mb.fit()["stopped_by"] == "max_epochs"


def test_the_collector_must_have_d_env_and_be_endless():
    """D_ENV and the schedules are the collector's: the component refuses one it cannot run."""
    mb = component()
    collector, trainer = mb.collector, mb.trainer
    collector.real_buffer = None
    with pytest.raises(ValueError, match=r"no D_ENV \(real_buffer=None\)"):
        ModelBasedImagination(trainer, collector)
    collector.real_buffer, collector.total_batches = transition_buffer(transitions(8)), 3
    with pytest.raises(ValueError, match="total_batches=3.*total_batches=None"):
        ModelBasedImagination(trainer, collector)
    with pytest.raises(TypeError, match="collector must be a ModelRolloutCollector"):
        ModelBasedImagination(trainer, collector.model_env)
    other = component().trainer  # another world model than the collector's env steps
    collector.total_batches = None
    with pytest.raises(ValueError, match="steps another world model than the trainer fits"):
        ModelBasedImagination(other, collector)


def test_d_mpc_retained_as_a_fifo_or_reinitialised_each_round():
    real = transition_buffer(transitions(64))
    kept = component(real, retain_epochs=2)
    kept.fit()
    sizes = [len(kept.imagine(0)) for _ in range(3)]
    assert kept.capacity == 2 * 8 * 2 and sizes == [16, 32, 32]
    fresh = component(real, retain_epochs=2, reinitialize=True)
    fresh.fit()
    assert [len(fresh.imagine(0)) for _ in range(3)] == [16, 16, 16]


def test_start_states_cap_and_schedules():
    """The cap is the start-state schedule's (``capped``); D_MPC is sized from the collector's."""
    starts = TruncatedLinearSchedule.from_spec([0, 4, 8, 40], integer=True).capped(20)
    mb = component(start_states=starts, horizon=[0, 4, 1, 3])
    assert mb.capacity == 20 * 3
    mb.fit()
    mb.imagine(4)
    assert mb.last_stats["start_states"] == 20 and mb.horizon == 3
    assert mb.collector.planner is None and mb.planner is None


def test_imagine_takes_the_collectors_next_batch_and_survives_an_error():
    """imagine() iterates the collector as TorchRL's (next()); a failed batch does not end it."""
    mb = component()
    mb.imagine(0)
    assert mb.collector.batches == 1 and mb.collector.state_dict()["batches"] == 1
    good = mb.d_env
    mb.collector.real_buffer = make_transition_buffer(10)  # empty: no start states
    with pytest.raises(RuntimeError, match="the real buffer is empty"):
        mb.imagine(0)
    mb.collector.real_buffer = good
    assert len(mb.imagine(0)) == 8 * 2 and mb.collector.batches == 2  # the failed one: none


def test_state_dict_round_trip_keeps_d_mpc_in_write_order():
    real = transition_buffer(transitions(64))
    mb = component(real, retain_epochs=1, horizon=[0, 4, 1, 3])
    mb.fit()
    for _ in range(3):  # wraps the FIFO (capacity 8 x 3 = 24)
        mb.imagine(4)
    other = component(real, retain_epochs=1, horizon=[0, 4, 1, 3])
    state = mb.state_dict()
    assert state["collector"] == {"epoch": 4, "batches": 3}
    other.load_state_dict(state)
    assert (other.horizon, other.collector.batches) == (3, 3)
    a, b = mb.d_mpc[:24]["observation"], other.d_mpc[:24]["observation"]
    assert sorted(a.flatten().tolist()) == sorted(b.flatten().tolist())
    # both overwrite the same (oldest) rows next
    batch = transitions(4, seed=1)
    mb.d_mpc.extend(batch)
    other.d_mpc.extend(batch.clone())
    assert sorted(mb.d_mpc[:24]["observation"].flatten().tolist()) == sorted(
        other.d_mpc[:24]["observation"].flatten().tolist()
    )
    del state["collector"]  # a state saved before the collector's was in it
    fresh = component(real, retain_epochs=1, horizon=[0, 4, 1, 3])
    fresh.load_state_dict(state)
    assert fresh.collector.epoch == 0 and len(fresh.d_mpc) == 24


def test_filled_buffer_state_is_only_the_filled_part():
    rb = make_transition_buffer(1_000_000)
    rb.extend(transitions(10))
    state = filled_buffer_state(rb)
    assert state["length"] == 10 and state["data"].batch_size == torch.Size([10])
    rb2 = make_transition_buffer(1_000_000)
    load_filled_buffer_state(rb2, state)
    assert len(rb2) == 10 and torch.equal(rb2[:10]["observation"], rb[:10]["observation"])


def test_start_states_from_d_env_without_fitting_a_fixed_model():
    """A model fitted elsewhere: imagine() from D_ENV's states with the weights untouched."""
    mb = component()
    weights = {k: v.clone() for k, v in mb.world_model.state_dict().items()}
    assert len(mb.imagine(0)) == 8 * 2 and mb.last_stats["start_states"] == 8
    assert all(torch.equal(v, mb.world_model.state_dict()[k]) for k, v in weights.items())
