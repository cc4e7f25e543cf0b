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

from helpers import fake_transitions


def transitions(n: int, value: float, obs_dim: int = 3) -> TensorDict:
    """Observations all ``value`` (which buffer a row came from), the rest zeros and an extra key."""
    return fake_transitions(
        n,
        obs_dim=obs_dim,
        observation=torch.full((n, obs_dim), value),
        action=torch.zeros(n, 1),
        next_observation=lambda obs, act: torch.zeros(n, obs_dim),
        reward=lambda obs, act: torch.zeros(n, 1),
        extra=torch.zeros(n),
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


@pytest.mark.parametrize("fused", [True, False])  # the tensor path and the tensordict path
def test_soft_state_value_matches_definition(fused):
    torch.manual_seed(0)
    actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(32, 32))
    loss, _ = make_sac_loss(actor, qvalue, fused=fused)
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


def test_collector_is_a_torchrl_collector_iterates_resumes_and_takes_weights():
    from torchrl.collectors import BaseCollector

    env = PendulumDynamicsEnv()
    real = make_transition_buffer(100)
    real.extend(TensorDict({"observation": torch.randn(30, 3)}, [30]))
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(8,))
    collector = ModelRolloutCollector(
        env, real, policy=actor, num_start_states=4, horizon=[0, 4, 1, 3], total_batches=3
    )
    assert isinstance(collector, BaseCollector) and len(collector) == 3
    assert [b.batch_size for b in collector] == [torch.Size([4])] * 3
    assert list(collector) == []  # total_batches counts across calls, as TorchRL's do
    collector.set_epoch(4)
    state = collector.state_dict()
    fresh = ModelRolloutCollector(env, real, policy=actor, num_start_states=4, horizon=[0, 4, 1, 3])
    fresh.load_state_dict(state)
    assert (fresh.epoch, fresh.batches, fresh.horizon) == (4, 3, 3)
    assert isinstance(collector.set_seed(0), int)
    # update_policy_weights_: another actor's weights copied into the collector's, in place
    other, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(8,))
    before = TensorDict.from_module(actor).clone()
    collector.update_policy_weights_(other)
    after = TensorDict.from_module(actor)
    assert (after == TensorDict.from_module(other)).all()
    assert not (after == before).all()
    collector.update_policy_weights_(before)  # a TensorDict of weights too
    assert (TensorDict.from_module(actor) == before).all()
    collector.update_policy_weights_()  # shared module: nothing to copy
    collector.shutdown()


def _sac_batch(n: int, obs_dim: int, act_dim: int, high: float) -> TensorDict:
    """Unrelated random transitions, a fifth of them terminal: every term of SAC's loss."""
    return fake_transitions(
        n,
        obs_dim=obs_dim,
        act_dim=act_dim,
        action_bound=high,
        seed=3,
        next_observation=None,
        terminated_probability=0.2,
    )


@pytest.mark.parametrize("high", [1.0, 2.5])
def test_fused_sac_loss_equals_torchrl_sacloss(high):
    """Same parameters, same RNG state -> the same losses and gradients as TorchRL's SACLoss."""
    torch.manual_seed(0)
    actor, qvalue = make_sac_modules(5, Bounded(-high, high, shape=(3,)), hidden_sizes=(32, 32))
    fused, _ = make_sac_loss(actor, qvalue, target_entropy=-2.0)
    reference, _ = make_sac_loss(actor, qvalue, target_entropy=-2.0, fused=False)
    assert type(reference).__name__ == "SACLoss" and type(fused).__name__ == "FusedSACLoss"
    with torch.no_grad():
        reference.log_alpha.fill_(-0.7)  # alpha != 1 so every term is exercised
        for p in reference.target_qvalue_network_params.values(True, True):
            p.add_(0.01 * torch.randn_like(p))  # targets differ from the online critics
    fused.load_state_dict(reference.state_dict())  # checkpoints are interchangeable
    batch = _sac_batch(64, 5, 3, high)

    def losses_and_grads(loss):
        torch.manual_seed(1)
        out = loss(batch.clone())
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        params = [
            *loss.actor_network_params.values(True, True),
            *loss.qvalue_network_params.values(True, True),
            loss.log_alpha,
        ]
        return out.detach(), torch.autograd.grad(total, params)

    (ref_out, ref_grads), (out, grads) = losses_and_grads(reference), losses_and_grads(fused)
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
        torch.testing.assert_close(out[key], ref_out[key], rtol=1e-5, atol=1e-5)
    assert ref_out["loss_alpha"].abs() > 0
    for g, ref_g in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(g, ref_g, rtol=1e-4, atol=1e-5)


def test_fused_sac_loss_rejects_what_it_does_not_implement():
    from torchrl_demorl.objectives import FusedSACLoss

    actor, qvalue = make_sac_modules(3, Bounded(-1.0, 1.0, shape=(1,)), hidden_sizes=(8,))
    with pytest.raises(ValueError, match="loss_function='smooth_l1'.*Use torchrl's SACLoss"):
        FusedSACLoss(actor_network=actor, qvalue_network=qvalue, loss_function="smooth_l1")


def test_sac_update_is_one_step_of_every_optimiser_then_the_target_update():
    from torchrl_demorl.objectives import SACUpdate, make_sac_optimizers

    def trained(as_list: bool):
        torch.manual_seed(0)
        actor, qvalue = make_sac_modules(5, Bounded(-1.0, 1.0, shape=(3,)), hidden_sizes=(16,))
        loss, target_updater = make_sac_loss(actor, qvalue, target_entropy=-2.0)
        optimizers = make_sac_optimizers(loss, lr=1e-3, alpha_lr=1e-2)
        update = SACUpdate(
            loss, target_updater, list(optimizers.values()) if as_list else optimizers
        )
        targets = [p.clone() for p in loss.target_qvalue_network_params.values(True, True)]
        logs = [update(_sac_batch(32, 5, 3, 1.0)) for _ in range(3)]
        return loss, targets, logs

    loss, targets, logs = trained(as_list=False)
    assert set(logs[0].keys()) == {"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"}
    assert not logs[0]["loss_qvalue"].requires_grad
    assert float(loss.log_alpha) != 0.0  # the entropy coefficient's optimiser stepped
    moved = loss.target_qvalue_network_params.values(True, True)
    assert any(not torch.equal(a, b) for a, b in zip(targets, moved, strict=True))  # SoftUpdate
    # the optimisers as a list: the same step
    same_loss, _, same_logs = trained(as_list=True)
    assert torch.equal(same_logs[-1]["loss_qvalue"], logs[-1]["loss_qvalue"])
    assert torch.equal(same_loss.log_alpha, loss.log_alpha)
    with pytest.raises(ValueError, match="at least one optimiser"):
        SACUpdate(loss, make_sac_loss(*make_sac_modules(5, Bounded(-1.0, 1.0, shape=(3,))))[1], [])
