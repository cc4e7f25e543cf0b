"""Issue 18's SAC-side options: the terminal value from the target critics with n action
samples, and TD3+BC's planned-action term on a batch's imagined rows."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_demorl.data import MixedReplayBuffer, make_transition_buffer
from torchrl_demorl.objectives import (
    PlannedActionConstraint,
    SACUpdate,
    SoftStateValue,
    make_sac_loss,
    make_sac_modules,
    make_sac_optimizers,
)
from torchrl_demorl.planners import DMDMPCPlannerConfig

from helpers import fake_transitions

OBS, ACT = 4, 2


def _batch(n: int, *, seed: int = 3, imagined: torch.Tensor | None = None) -> TensorDict:
    """Unrelated random transitions, none terminal; ``imagined`` marks rows from D_MPC."""
    batch = fake_transitions(n, obs_dim=OBS, act_dim=ACT, seed=seed, next_observation=None)
    if imagined is not None:
        batch.set("imagined", imagined)
    return batch


def _sac(seed: int = 0, *, fused: bool = True):
    torch.manual_seed(seed)
    actor, qvalue = make_sac_modules(OBS, Bounded(-1.0, 1.0, shape=(ACT,)), hidden_sizes=(16,))
    loss, target_updater = make_sac_loss(actor, qvalue, polyak=0.9, fused=fused)
    return loss, target_updater, make_sac_optimizers(loss, lr=1e-2)


# --- terminal value: target critics, n samples -------------------------------------------


@pytest.mark.parametrize("fused", [True, False])
def test_target_value_differs_from_online_after_an_update_and_is_the_polyak_average(fused):
    loss, target_updater, optimizers = _sac(fused=fused)
    before = loss.qvalue_network_params.detach().clone()
    SACUpdate(loss, target_updater, optimizers)(_batch(32))
    after = loss.qvalue_network_params.detach().clone()
    online = SoftStateValue.from_sac_loss(loss)
    target = SoftStateValue.from_sac_loss(loss, target=True)
    assert target._qvalue_params is loss.target_qvalue_network_params
    # SoftUpdate(eps=polyak): target <- polyak * target + (1 - polyak) * online (target = init)
    averaged = before.apply(lambda b, a: 0.9 * b + 0.1 * a, after)
    by_hand = SoftStateValue(
        loss.actor_network,
        loss.qvalue_network,
        averaged,
        loss.log_alpha,
        actor_params=loss.actor_network_params,
    )
    states = TensorDict({"observation": torch.randn(64, OBS)}, [64])

    def value(module):
        torch.manual_seed(7)  # the same action samples for each
        return module(states.clone())["state_value"]

    v_online, v_target, v_by_hand = value(online), value(target), value(by_hand)
    assert not torch.allclose(v_online, v_target)
    torch.testing.assert_close(v_target, v_by_hand, rtol=1e-5, atol=1e-6)


def test_more_action_samples_lower_the_value_estimates_variance():
    loss, _, _ = _sac()
    with torch.no_grad():
        loss.log_alpha.fill_(0.5)  # a large entropy term: one sample is noisy
    states = TensorDict({"observation": torch.randn(8, OBS)}, [8])

    def spread(n: int) -> float:
        value = SoftStateValue.from_sac_loss(loss, target=True, num_samples=n)
        torch.manual_seed(0)
        draws = torch.stack([value(states.clone())["state_value"] for _ in range(200)])
        return float(draws.var(0).mean())

    one, eight = spread(1), spread(8)
    assert eight < one / 4  # 1/8 in expectation


def test_planner_config_makes_todays_value_by_default_and_the_target_one_on_request():
    loss, _, _ = _sac()
    default = DMDMPCPlannerConfig().make_value(loss)
    assert default._qvalue_params is loss.qvalue_network_params and default.num_samples == 1
    chosen = DMDMPCPlannerConfig.from_config(
        {"value": {"target": True, "num_samples": 5}}
    ).make_value(loss)
    assert chosen._qvalue_params is loss.target_qvalue_network_params
    assert chosen.num_samples == 5
    states = TensorDict({"observation": torch.randn(6, OBS)}, [6])
    torch.manual_seed(1)
    a = default(states.clone())["state_value"]
    torch.manual_seed(1)
    b = SoftStateValue.from_sac_loss(loss)(states.clone())["state_value"]
    assert torch.equal(a, b)  # bit for bit today's terminal value
    with pytest.raises(ValueError, match="unknown planner setting value.critic"):
        DMDMPCPlannerConfig(value={"critic": "polyak"}).make_value(loss)
    assert DMDMPCPlannerConfig(value=None).make_value(loss) is None
    with pytest.raises(TypeError, match="target must be True or False"):
        SoftStateValue.from_sac_loss(loss, target="yes")


# --- the planned-action constraint ------------------------------------------------------


def _train(constraint, batch: TensorDict, steps: int = 1, *, fused: bool = True):
    loss, target_updater, optimizers = _sac(fused=fused)
    update = SACUpdate(loss, target_updater, optimizers, constraint=constraint)
    logs = [update(batch.clone()) for _ in range(steps)]
    return loss, logs


def _mean_action(loss, obs: torch.Tensor) -> torch.Tensor:
    td = TensorDict({"observation": obs}, [obs.shape[0]])
    with torch.no_grad(), loss.actor_network_params.to_module(loss.actor_network):
        return loss.actor_network.get_dist(td).deterministic_sample


@pytest.mark.parametrize("fused", [True, False])
def test_weight_zero_is_todays_update_bit_for_bit(fused):
    mask = torch.arange(32) >= 4
    plain, plain_logs = _train(None, _batch(32), steps=3, fused=fused)
    zero, zero_logs = _train(
        PlannedActionConstraint(0.0), _batch(32, imagined=mask), 3, fused=fused
    )
    assert set(zero_logs[-1].keys()) == set(plain_logs[-1].keys())  # no loss_constraint
    for a, b in zip(plain.parameters(), zero.parameters(), strict=True):
        assert torch.equal(a, b)
    for key in plain_logs[-1].keys():
        assert torch.equal(plain_logs[-1][key], zero_logs[-1][key])


def test_the_term_moves_the_actors_mean_toward_the_stored_actions_on_imagined_rows():
    n = 64
    mask = torch.arange(n) >= n // 4  # 16 real rows, then 48 imagined ones
    batch = _batch(n, imagined=mask)
    planned = torch.full((n, ACT), 0.6)
    batch["action"][mask] = planned[mask]
    obs = batch["observation"]
    off, _ = _train(None, batch, steps=40)
    on, logs = _train(PlannedActionConstraint(2.0), batch, steps=40)
    gap = lambda loss: (_mean_action(loss, obs[mask]) - 0.6).pow(2).sum(-1).mean()  # noqa: E731
    assert gap(on) < 0.5 * gap(off)
    assert "loss_constraint" in logs[0].keys() and float(logs[-1]["loss_constraint"]) >= 0


def test_the_term_ignores_real_rows():
    n = 32
    mask = torch.arange(n) >= 8
    loss, _, _ = _sac()
    batch = _batch(n, imagined=mask)
    other = batch.clone()
    other["action"][~mask] = -other["action"][~mask]  # real rows' actions changed
    other["observation"][~mask] += 1.0  # and their states
    constraint = PlannedActionConstraint(1.0, normalize=False)
    # unnormalised the term reads the imagined rows alone: the same value and gradient
    first, second = constraint(loss, batch), constraint(loss, other)
    torch.testing.assert_close(first, second)
    grads = [
        torch.autograd.grad(term, list(loss.actor_network_params.values(True, True)))
        for term in (constraint(loss, batch), constraint(loss, other))
    ]
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b)
    # no imagined row: nothing to constrain
    none = constraint(loss, batch.clone().set("imagined", torch.zeros(n, dtype=torch.bool)))
    assert float(none.detach()) == 0.0
    # the normalised term is unnormalised x the batch's mean |min Q(s, mu(s))| (detached)
    scaled = PlannedActionConstraint(1.0)(loss, batch)
    assert float(scaled) > 0 and scaled.requires_grad
    with pytest.raises(KeyError, match="imagined"):
        constraint(loss, batch.exclude("imagined"))
    with pytest.raises(ValueError):
        PlannedActionConstraint(-1.0)


def test_mixed_buffer_marks_its_imagined_rows_only_when_asked():
    def fill(n: int, value: float):
        rb = make_transition_buffer(100)
        rb.extend(
            _batch(n).apply(lambda x: torch.full_like(x, value) if x.is_floating_point() else x)
        )
        return rb

    real, imagined = fill(50, 1.0), fill(50, 0.0)
    plain = MixedReplayBuffer(real, imagined, real_ratio=0.25, batch_size=16)
    assert "imagined" not in plain.sample().keys()
    marked = MixedReplayBuffer(
        real, imagined, real_ratio=0.25, batch_size=16, imagined_key="imagined"
    )
    batch = marked.sample()
    assert batch["imagined"].dtype == torch.bool and batch["imagined"].shape == (16,)
    # exactly the rows drawn from D_MPC (observation 0.0 there, 1.0 in D_ENV)
    assert torch.equal(batch["imagined"], batch["observation"][:, 0] == 0.0)
    only_real = MixedReplayBuffer(
        real, make_transition_buffer(10), real_ratio=0.25, batch_size=16, imagined_key="imagined"
    )
    assert not only_real.sample()["imagined"].any()  # D_MPC empty: every row real
