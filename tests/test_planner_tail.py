"""PolicyTail: the planner's score looks past the horizon with the policy's own model steps."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_demorl.envs.analytic import LinearQuadraticEnv, PendulumDynamicsEnv
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import (
    DMDIterations,
    DMDMPCPlanner,
    DMDMPCPlannerConfig,
    GaussianProposal,
    PolicyTail,
)

from helpers import damping_policy, ensemble_env, generator


def double_integrator(device="cpu"):
    """Position and velocity, cost on the position only: arriving fast is a trap for a coasting
    policy (the myopic plan rushes towards 0 and leaves a velocity that carries it past)."""
    return LinearQuadraticEnv(
        torch.tensor([[1.0, 1.0], [0.0, 1.0]]),
        torch.tensor([[0.5], [1.0]]),
        torch.diag(torch.tensor([1.0, 0.0])),
        0.01 * torch.eye(1),
        action_bound=1.0,
        device=device,
    )


def coasting_policy():
    return TensorDictModule(
        lambda obs: torch.zeros_like(obs[..., :1]), in_keys=["observation"], out_keys=["action"]
    )


def plan_then_policy_return(env, plan_actions, start_obs, policy_steps, gamma=0.99):
    """What the plan's actions then the policy earn on ``env`` itself (the 'simulator')."""
    td = env.reset(TensorDict({"observation": start_obs.clone()}, start_obs.shape[:1]))
    total = torch.zeros(start_obs.shape[0])
    for t in range(plan_actions.shape[1] + policy_steps):
        a = (
            plan_actions[:, t]
            if t < plan_actions.shape[1]
            else torch.zeros_like(plan_actions[:, 0])
        )
        td.set("action", a)
        td = env.step(td)
        total += gamma**t * td["next", "reward"].squeeze(-1)
        td = td["next"].select("observation")
    return total


def planner(env, policy, *, tail, horizon=2, value=None, device="cpu"):
    return DMDMPCPlanner(
        env=env,
        policy=policy,
        value=value,
        horizon=horizon,
        alpha=1.0,
        num_candidates=200,
        iterations=DMDIterations(steps=4),
        tail=tail,
        proposal=GaussianProposal(generator=generator(0, device)),
    )


def test_the_tail_makes_the_plan_leave_the_policy_better_off():
    """A myopic H = 2 plan beats the policy over its own 2 steps and leaves it worse off over 30;
    with a 20-step policy tail the plan leaves it better off than the policy alone."""
    env, policy = double_integrator(), coasting_policy()
    start = torch.tensor([[2.0, 0.0], [-1.5, 0.0], [3.0, 0.0]])
    td = TensorDict({"observation": start}, [3])
    myopic = planner(env, policy, tail=None).plan_rollout(td.clone())["action"]
    looking = planner(env, policy, tail=PolicyTail(steps=20)).plan_rollout(td.clone())["action"]
    policy_only = plan_then_policy_return(env, torch.zeros(3, 2, 1), start, 28)
    two_steps = plan_then_policy_return(env, myopic, start, 0)
    assert (two_steps > plan_then_policy_return(env, torch.zeros(3, 2, 1), start, 0)).all()
    myopic_then = plan_then_policy_return(env, myopic, start, 28)
    looking_then = plan_then_policy_return(env, looking, start, 28)
    assert (myopic_then < policy_only).all()  # the trap is real
    assert (looking_then > policy_only).all()  # and the tail avoids it
    assert (looking_then > myopic_then + 10).all()


def test_the_tail_score_is_the_plan_then_policy_return_with_the_value_at_its_end():
    """plan_return = H planned rewards + K policy rewards + gamma^(H+K) V, on a deterministic env."""
    env = PendulumDynamicsEnv()
    policy = damping_policy(0.5)
    value = TensorDictModule(lambda obs: obs[..., :1] * 3.0, ["observation"], ["state_value"])
    horizon, steps, gamma = 3, 4, 0.9
    tail_planner = DMDMPCPlanner(
        env=env, policy=policy, value=value, horizon=horizon, alpha=1.0, num_candidates=8,
        tail=PolicyTail(steps=steps), gamma=gamma, never_worse=False, proposal=GaussianProposal(generator=generator(1)),
    )  # fmt: skip
    start = torch.tensor([[0.5, 0.8, -0.3], [-0.9, 0.1, 1.0]])
    data, stats = tail_planner.plan_rollout(
        TensorDict({"observation": start}, [2]), return_stats=True
    )
    td = env.reset(TensorDict({"observation": start.clone()}, [2]))
    expected = torch.zeros(2)
    for t in range(horizon + steps):
        action = stats["plan_actions"][:, t] if t < horizon else policy(td.clone())["action"]
        td.set("action", action)
        td = env.step(td)
        expected += gamma**t * td["next", "reward"].squeeze(-1)
        td = td["next"].select("observation")
    expected += gamma ** (horizon + steps) * 3.0 * td["observation"][:, 0]
    torch.testing.assert_close(stats["plan_return"], expected)
    # the stored data and the reward-only return are the H planned steps alone
    assert data.batch_size == (2, horizon)
    planned = (data["next", "reward"].squeeze(-1) * gamma ** torch.arange(horizon)).sum(-1)
    torch.testing.assert_close(stats["plan_reward_return"], planned)


def test_the_tail_counts_its_model_steps_and_reads_the_noise_of_its_steps(device):
    """On a sampling ensemble (step noise drawn per step) the tail runs on every device."""
    env = ensemble_env(device, sample=True, hidden_features=16)
    actor, qvalue = make_sac_modules(3, env.action_spec, hidden_sizes=(16,), device=device)
    loss, _ = make_sac_loss(actor, qvalue)
    tail_planner = planner(
        env, actor, tail=PolicyTail(steps=6), horizon=4,
        value=SoftStateValue.from_sac_loss(loss), device=device,
    )  # fmt: skip
    start = TensorDict({"observation": torch.randn(5, 3, device=device)}, [5], device=device)
    data, stats = tail_planner.plan_rollout(start, return_stats=True)
    assert data.batch_size == (5, 4) and data.device == device
    assert (stats["model_steps"] == 4 * 200 * (4 + 6)).all()
    assert (stats["improvement"] >= 0).all()  # never worse, on the tail's score


def test_a_tail_needs_a_policy_and_is_a_policy_tail():
    with pytest.raises(
        ValueError, match=r"tail=PolicyTail\(steps=3, sample=False\) needs a policy"
    ):
        DMDMPCPlanner(
            env=PendulumDynamicsEnv(), horizon=3, alpha=1.0, shift="zero", tail=PolicyTail(steps=3)
        )
    with pytest.raises(ValueError, match="tail must be a PolicyTail or None; got 5"):
        DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0, shift="zero", tail=5)
    with pytest.raises(ValueError, match="sample must be True or False"):
        PolicyTail(steps=3, sample="yes")


def test_the_config_builds_the_tail_and_zero_means_the_papers_score():
    env, policy = PendulumDynamicsEnv(), coasting_policy()
    built = DMDMPCPlannerConfig(tail={"steps": 7}).make(env, policy, horizon=3)
    assert built.tail.steps == 7 and not built.tail.sample
    assert DMDMPCPlannerConfig().make(env, policy, horizon=3).tail is None
    with pytest.raises(ValueError, match="tail: steps must be an integer >= 1"):
        DMDMPCPlannerConfig(tail={"steps": 1.5}).make(env, policy, horizon=3)
    with pytest.warns(DeprecationWarning, match=r"Use tail.steps \(0: tail: null\)"):
        flat = DMDMPCPlannerConfig.from_config({"policy_tail_steps": 7})  # 0.2's key
    assert flat.tail == {"steps": 7}
