"""Recipe building blocks: schedules, mixed replay, soft value, imagined-data collector."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import MixedReplayBuffer, make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.schedules import TruncatedLinearSchedule


def transitions(n: int, value: float, obs_dim: int = 3) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.full((n, obs_dim), value),
            "action": torch.zeros(n, 1),
            "extra": torch.zeros(n),
            "next": {
                "observation": torch.zeros(n, obs_dim),
                "reward": torch.zeros(n, 1),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "done": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def test_truncated_linear_schedule():
    sched = TruncatedLinearSchedule(20, 100, 1, 15, integer=True)
    assert [sched(e) for e in (0, 20, 60, 100, 500)] == [1, 1, 8, 15, 15]
    assert TruncatedLinearSchedule.from_spec([0, 10, 0.5, 0.05])(5) == pytest.approx(0.275)
    with pytest.raises(ValueError, match="epoch_a, epoch_b, y_a, y_b"):
        TruncatedLinearSchedule.from_spec([1, 2, 3])
    with pytest.raises(ValueError, match="epoch_b"):
        TruncatedLinearSchedule(5, 1, 0, 1)


def test_mixed_buffer_ratio_and_fallback():
    real, imagined = make_transition_buffer(1000), make_transition_buffer(1000)
    real.extend(transitions(500, 1.0))
    mixed = MixedReplayBuffer(real, imagined, real_ratio=0.05, batch_size=200)
    assert mixed.sample()["observation"][:, 0].sum() == 200  # D_MPC empty: all real
    imagined.extend(transitions(500, 0.0))
    batch = mixed.sample()
    assert batch.batch_size == torch.Size([200]) and batch["observation"][:, 0].sum() == 10
    assert "extra" not in batch.keys()
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        mixed.real_ratio = 1.2


def test_soft_state_value_matches_definition():
    torch.manual_seed(0)
    actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(32, 32))
    loss, _ = make_sac_loss(actor, qvalue)
    with torch.no_grad():
        loss.log_alpha.fill_(-1.0)
    value = SoftStateValue.from_sac_loss(loss)
    td = TensorDict({"observation": torch.randn(64, 3)}, [64])
    torch.manual_seed(1)
    v = value(td.clone())["state_value"]
    torch.manual_seed(1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        dist = actor.get_dist(td.clone())
        action = dist.rsample()
        logp = dist.log_prob(action).unsqueeze(-1)
        qs = []
        for i in range(2):
            with loss.qvalue_network_params[i].to_module(qvalue):
                qs.append(qvalue(td.clone().set("action", action))["state_action_value"])
    expected = torch.minimum(qs[0], qs[1]) - torch.exp(torch.tensor(-1.0)) * logp
    torch.testing.assert_close(v, expected)
    # The two critics differ, so the min matters.
    assert not torch.allclose(qs[0], qs[1])


def test_collector_drops_transitions_after_predicted_done():
    ens = ProbabilisticEnsemble(3, 3, num_members=2, num_elites=1, hidden_features=8)

    def terminate_right(obs, action, next_obs):
        return next_obs[..., :1] > 0.5

    wm = WorldModel(
        ens, observation_dim=2, action_dim=1, termination_fn=terminate_right, sample=False
    )
    with torch.no_grad():  # model: next_obs = obs + 0.3 (through the output bias)
        for b in ens.biases:
            b.zero_()
        ens.weights[-1].zero_()
        wm.target_normalizer.mean.copy_(torch.tensor([0.3, 0.3, -1.0]))
    env = EnsembleModelEnv(wm, action_spec=Bounded(-1.0, 1.0, shape=(1,)))
    policy = TensorDictModule(lambda o: torch.zeros(*o.shape[:-1], 1), ["observation"], ["action"])
    # From x=0 the model goes 0.3, 0.6 (done): 2 transitions kept of 4; from x=-10 never done.
    for x0, kept in ((0.0, 2), (-10.0, 4)):
        real = make_transition_buffer(100)
        real.extend(TensorDict({"observation": torch.tensor([[x0, 0.0]]).repeat(10, 1)}, [10]))
        collector = ModelRolloutCollector(env, real, policy=policy, num_start_states=16, horizon=4)
        batch = collector.next_batch()
        assert batch.numel() == 16 * kept
        assert batch["next", "done"].sum() == (16 if kept == 2 else 0)
        assert collector.last_stats["transitions"] == batch.numel()


def test_collector_with_planner_and_schedule():
    from torchrl_demorl.planners import DMDMPCPlanner

    env = PendulumDynamicsEnv()
    real = make_transition_buffer(100)
    real.extend(TensorDict({"observation": torch.randn(30, 3)}, [30]))
    policy = TensorDictModule(
        lambda o: (-0.5 * o[..., 2:]).clamp(-2, 2), in_keys=["observation"], out_keys=["action"]
    )
    planner = DMDMPCPlanner(env=env, policy=policy, horizon=2, alpha=0.5, num_candidates=16)
    collector = ModelRolloutCollector(
        env, real, planner=planner, num_start_states=[0, 4, 10, 20], horizon=[0, 4, 2, 6]
    )
    assert collector.next_batch().batch_size == torch.Size([20])
    collector.set_epoch(4)
    assert planner.horizon == 6
    batch = collector.next_batch()
    assert batch.batch_size == torch.Size([20 * 6])
    assert "improvement" in collector.last_stats
    with pytest.raises(ValueError, match="planner or a policy"):
        ModelRolloutCollector(env, real)
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        ModelRolloutCollector(env, real, policy=policy, horizon=0)
