"""Tests of the analytic model envs, the DMD utilities and the DMD-MPC planner."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Composite, Unbounded
from torchrl.envs import GymEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type
from torchrl.modules import CEMPlanner, ProbabilisticActor, TanhNormal

from torchrl_demorl.envs.analytic import LinearQuadraticEnv, PendulumDynamicsEnv
from torchrl_demorl.planners import (
    CEMEliteUtility,
    DMDIterations,
    DMDMPCPlanner,
    EnvStepper,
    GaussianProposal,
    MPPIUtility,
    PolicyShift,
)

from helpers import generator, pendulum_start_states

# a double integrator: small, exactly solvable, and its LQR action is well inside the bound
A = torch.tensor([[1.0, 0.1], [0.0, 1.0]])
B = torch.tensor([[0.005], [0.1]])
Q = torch.eye(2)
R = 0.1 * torch.eye(1)
QF = 5 * torch.eye(2)  # terminal cost of the LQR test


def lq_env(bound: float = 50.0) -> LinearQuadraticEnv:
    return LinearQuadraticEnv(A, B, Q, R, action_bound=bound)


class QuadraticValue(nn.Module):
    """``V(x) = -x^T P x``."""

    def __init__(self, P: torch.Tensor):
        super().__init__()
        self.register_buffer("P", P)

    def forward(self, x):
        return -((x @ self.P) * x).sum(-1, keepdim=True)


def lq_returns_by_hand(x0, actions, gamma):
    """Discounted LQ return of open-loop ``actions [N, M, H, 1]`` from ``x0 [N, 2]``."""
    x = x0[:, None].expand(-1, actions.shape[1], -1)
    ret = torch.zeros(actions.shape[:2])
    for h in range(actions.shape[2]):
        u = actions[:, :, h]
        ret = ret - gamma**h * (((x @ Q) * x).sum(-1) + ((u @ R) * u).sum(-1))
        x = x @ A.T + u @ B.T
    return ret


class PendulumController(nn.Module):
    """Energy-shaping swing-up, PD hold near the top (a 'decent' policy, ~-140 per episode)."""

    def forward(self, obs):
        cos, sin, thdot = obs.unbind(-1)
        th = torch.atan2(sin, cos)
        energy = 0.5 * thdot**2 + 15 * cos  # upright at rest: 15
        swing = 0.3 * thdot * (15 - energy)
        hold = -(10 * th + 2 * thdot)
        return torch.where(cos > 0.85, hold, swing).clamp(-2, 2).unsqueeze(-1)


class PendulumValue(nn.Module):
    def forward(self, obs):
        cos, sin, thdot = obs.unbind(-1)
        th = torch.atan2(sin, cos)
        return (-5.0 * (th**2 + 0.1 * thdot**2)).unsqueeze(-1)


def controller_policy():
    return TensorDictModule(PendulumController(), ["observation"], ["action"])


def tanh_actor(seed=0):
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Linear(16, 2), NormalParamExtractor())
    module = TensorDictModule(net, ["observation"], ["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -2.0, "high": 2.0},
        spec=PendulumDynamicsEnv().action_spec,
    )


# ---------------------------------------------------------------- analytic envs
@pytest.mark.parametrize("make", [PendulumDynamicsEnv, lq_env])
def test_analytic_env_specs(make):
    env = make()
    check_env_specs(env, seed=0)
    # batch-unlocked: reset from given states of any batch shape
    obs = env.reset(TensorDict({}, [2, 3]))["observation"]
    td = env.reset(TensorDict({"observation": obs}, [2, 3]))
    torch.testing.assert_close(td["observation"], obs)
    out = env.rollout(4, auto_reset=False, tensordict=td)
    assert out.batch_size == (2, 3, 4)
    assert out["next", "reward"].shape == (2, 3, 4, 1)
    assert out["next", "done"].dtype == torch.bool and not out["next", "done"].any()


def test_pendulum_matches_gymnasium_step_for_step():
    real = gym.make("Pendulum-v1")
    model = PendulumDynamicsEnv()
    rng = np.random.default_rng(0)
    for seed in range(3):
        obs, _ = real.reset(seed=seed)
        for _ in range(200):
            # out-of-bound torques too: both must clip them in cost and dynamics
            action = rng.uniform(-3, 3, size=(1,)).astype(np.float32)
            next_obs, reward, terminated, _, _ = real.step(action)
            td = model.step(
                TensorDict({"observation": torch.as_tensor(obs), "action": torch.as_tensor(action)})
            )
            torch.testing.assert_close(
                td["next", "observation"], torch.as_tensor(next_obs), atol=1e-5, rtol=0
            )
            assert td["next", "reward"].item() == pytest.approx(reward, abs=1e-4)
            assert bool(td["next", "terminated"]) == terminated
            obs = next_obs


def test_lq_env_dynamics():
    env = lq_env()
    x = torch.tensor([[1.0, -2.0]])
    u = torch.tensor([[0.5]])
    td = env.step(env.reset(TensorDict({"observation": x}, [1])).set("action", u))
    torch.testing.assert_close(td["next", "observation"], x @ A.T + u @ B.T)
    torch.testing.assert_close(td["next", "reward"], -(x @ Q @ x.T + u @ R @ u.T))


# ---------------------------------------------------------------- utilities
def test_cem_utility_weights():
    returns = torch.randn(4, 3, 50, generator=generator(0), dtype=torch.float64)
    for weighting in ("return", "uniform"):
        w = CEMEliteUtility(elite_fraction=0.1, weighting=weighting)(returns)
        torch.testing.assert_close(w.sum(-1), torch.ones(4, 3, dtype=torch.float64))
        assert ((w > 0).sum(-1) == 5).all()
        # the support is the top 5
        assert torch.equal((w > 0), returns >= returns.topk(5, -1).values[..., -1:])
    # shift- and scale-invariant, monotone in the return
    u = CEMEliteUtility(elite_fraction=0.2)
    torch.testing.assert_close(u(returns), u(3.0 * returns - 1000.0))
    w = u(returns)
    elite = w > 0
    order = returns.masked_fill(~elite, -math.inf).argsort(-1, descending=True)
    ranked = w.gather(-1, order)[..., :10]
    assert (ranked[..., :-1] >= ranked[..., 1:]).all()
    # margins over the best non-elite (-1): 2 and 1
    w = CEMEliteUtility(elite_fraction=0.5, eps=0.0)(torch.tensor([-3.0, 1.0, -1.0, 0.0]))
    torch.testing.assert_close(w, torch.tensor([0.0, 2 / 3, 0.0, 1 / 3]))
    # ties fall back to uniform
    w = u(torch.zeros(10))
    assert sorted(w.tolist()) == [0.0] * 8 + [0.5, 0.5]
    # every candidate an elite: still a distribution
    torch.testing.assert_close(
        CEMEliteUtility(elite_fraction=1.0)(returns).sum(-1), torch.ones(4, 3, dtype=torch.float64)
    )


def test_mppi_utility_weights():
    returns = torch.tensor([-1000.0, -999.0, -1001.0])
    torch.testing.assert_close(
        MPPIUtility(temperature=1.0)(returns), torch.softmax(returns - returns.max(), 0)
    )
    w = MPPIUtility(temperature=1e-8)(returns)
    assert torch.equal(w, torch.tensor([0.0, 1.0, 0.0]))


# ---------------------------------------------------------------- planner: exact special cases
@pytest.mark.parametrize("deterministic_policy", [True, False])
def test_alpha_zero_is_the_policy(deterministic_policy):
    env = PendulumDynamicsEnv()
    policy = controller_policy() if deterministic_policy else tanh_actor()
    planner = DMDMPCPlanner(
        env=env,
        policy=policy,
        value=TensorDictModule(PendulumValue(), ["observation"], ["state_value"]),
        horizon=8,
        alpha=0.0,
        num_candidates=16,
        gamma=0.9,
        proposal=GaussianProposal(generator=generator()),
    )
    start = pendulum_start_states(5)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        expected_action = policy(start.clone())["action"]
        own = env.rollout(8, policy, auto_reset=False, tensordict=env.reset(start.clone()))
    torch.testing.assert_close(planner(start.clone())["action"], expected_action)
    data, stats = planner.plan_rollout(start, return_stats=True)
    for key in [
        "observation",
        "action",
        ("next", "observation"),
        ("next", "reward"),
        ("next", "done"),
    ]:
        torch.testing.assert_close(data[key], own[key])
    assert data["valid"].all()
    torch.testing.assert_close(stats["improvement"], torch.zeros(5))


def test_previous_shift_alpha_one_is_textbook_cem():
    """Zero prior, alpha = 1, uniform elites: the elites' plain mean; next rounds centred on the shift."""
    env = lq_env(bound=1.5)  # a binding bound: samples are projected before scoring
    N, M, H, std, gamma = 3, 40, 6, 0.8, 0.97
    x0 = torch.tensor([[1.0, 0.0], [-0.5, 1.0], [0.3, -2.0]])

    def make():
        return DMDMPCPlanner(
            env=env,
            horizon=H,
            alpha=1.0,
            shift="previous",
            num_candidates=M,
            proposal=GaussianProposal(action_std=std, generator=generator(7)),
            gamma=gamma,
            utility=CEMEliteUtility(elite_fraction=0.1, weighting="uniform"),
        )

    planner = make()
    hand_gen = generator(7)
    mean = torch.zeros(N, H, 1)
    td = TensorDict({"observation": x0}, [N])
    is_init = torch.tensor([[False], [True], [False]])
    for round_ in range(3):
        if round_ > 0:
            mean = torch.cat([mean[:, 1:], mean[:, -1:]], 1)  # shift, last step repeated
        if round_ == 2:  # entry 1 starts a new episode: back to the zero prior
            mean[1] = 0.0
        samples = (mean[:, None] + std * torch.randn(N, M, H, 1, generator=hand_gen)).clamp(
            -1.5, 1.5
        )
        returns = lq_returns_by_hand(x0, samples, gamma)
        top = returns.topk(4, dim=-1).indices  # ceil(0.1 * 40)
        mean = samples.gather(1, top[..., None, None].expand(-1, -1, H, 1)).mean(1)
        round_td = td.clone().set("is_init", is_init) if round_ == 2 else td
        torch.testing.assert_close(planner.plan_rollout(round_td)["action"], mean)
        td.update(round_td.pop("next"))  # as step_mdp: the mean written under "next" to the root
        if round_ == 0:
            first_mean = mean
    # the online call returns the first action of the same update (fresh start states: td now
    # carries the previous mean)
    fresh = TensorDict({"observation": x0}, [N])
    torch.testing.assert_close(make()(fresh)["action"], first_mean[:, 0])


def test_previous_shift_state_resets(device):
    planner = _planner(policy=None, shift="previous", device=device)
    td = pendulum_start_states(3, device=device)
    planner(td)  # the previous mean travels in the tensordict, not on the planner
    td.update(td.pop("next"))  # as step_mdp: from under "next" to the root
    assert td[planner.tensor_keys.previous_mean].shape == (3, 6, 1)
    a = _planner(policy=None, shift="previous", device=device)
    fresh = a(pendulum_start_states(2, device=device))["action"]
    # new start states (no carried mean) restart from the zero prior: a fresh planner's first round
    planner.proposal.generator = generator(5, device)
    torch.testing.assert_close(planner(pendulum_start_states(2, device=device))["action"], fresh)
    # the carried mean is used, and "is_init" forgets it
    first = _planner(policy=None, shift="previous", device=device)(
        pendulum_start_states(3, device=device)
    )["action"]
    planner.proposal.generator = generator(5, device)
    assert not torch.equal(planner(td.clone())["action"], first)
    planner.proposal.generator = generator(5, device)
    reset = td.clone().set("is_init", torch.ones(3, 1, dtype=torch.bool, device=device))
    torch.testing.assert_close(planner(reset)["action"], first)


def test_mppi_tiny_temperature_picks_the_best_candidate():
    env = lq_env()
    N, M, H, std, gamma = 2, 30, 5, 1.0, 0.99
    x0 = torch.tensor([[1.0, 0.5], [-2.0, 0.0]])
    planner = DMDMPCPlanner(
        env=env,
        horizon=H,
        alpha=1.0,
        shift="zero",
        num_candidates=M,
        proposal=GaussianProposal(action_std=std, generator=generator(3)),
        gamma=gamma,
        utility=MPPIUtility(temperature=1e-7),
    )
    samples = std * torch.randn(N, M, H, 1, generator=generator(3))
    best = lq_returns_by_hand(x0, samples, gamma).argmax(-1)
    planned = planner.plan_rollout(TensorDict({"observation": x0}, [N]))["action"]
    torch.testing.assert_close(planned, samples[torch.arange(N), best])


def test_policy_shift_dmd_step():
    """mu = (1 - alpha) mu~ + alpha g, mu~ the policy's closed-loop actions, g the best sample."""
    env = lq_env()
    gain = torch.tensor([[1.0, 1.5]])
    policy = TensorDictModule(lambda x: -x @ gain.T, ["observation"], ["action"])
    N, M, H, std, gamma, alpha = 3, 25, 5, 0.5, 0.9, 0.4
    x0 = torch.tensor([[1.0, 0.5], [-2.0, 0.0], [0.2, 0.3]])
    planner = DMDMPCPlanner(
        env=env,
        policy=policy,
        horizon=H,
        alpha=alpha,
        num_candidates=M,
        proposal=GaussianProposal(action_std=std, generator=generator(11)),
        gamma=gamma,
        utility=MPPIUtility(temperature=1e-7),
        never_worse=False,  # the DMD step itself, not the selection
    )
    nominal, x = [], x0
    for _ in range(H):  # closed loop on the known dynamics
        nominal.append(-x @ gain.T)
        x = x @ A.T + nominal[-1] @ B.T
    nominal = torch.stack(nominal, 1)  # [N, H, 1]
    samples = nominal[:, None] + std * torch.randn(N, M, H, 1, generator=generator(11))
    best = samples[torch.arange(N), lq_returns_by_hand(x0, samples, gamma).argmax(-1)]
    data, stats = planner.plan_rollout(TensorDict({"observation": x0}, [N]), return_stats=True)
    torch.testing.assert_close(data["action"], (1 - alpha) * nominal + alpha * best)
    torch.testing.assert_close(
        stats["policy_return"], lq_returns_by_hand(x0, nominal[:, None], gamma)[:, 0]
    )


def test_lqr_first_action_within_5_percent():
    H, gamma = 10, 0.95
    # discounted finite-horizon Riccati recursion, terminal cost x^T QF x
    A64, B64, Q64, R64, P = A.double(), B.double(), Q.double(), R.double(), QF.double()
    for _ in range(H):
        K = gamma * torch.linalg.solve(R64 + gamma * B64.T @ P @ B64, B64.T @ P @ A64)
        P = Q64 + gamma * A64.T @ P @ (A64 - B64 @ K)
    x0 = torch.tensor([[1.0, 0.0], [-0.5, 1.0], [0.3, -2.0], [2.0, 1.0]])
    u_lqr = -(x0.double() @ K.T).float()
    planner = DMDMPCPlanner(
        env=lq_env(),
        horizon=H,
        gamma=gamma,
        alpha=1.0,
        shift="zero",
        value=TensorDictModule(QuadraticValue(QF), ["observation"], ["state_value"]),
        num_candidates=500,
        iterations=DMDIterations(steps=10),
        proposal=GaussianProposal(covariance_step=0.5, action_std=2.0, generator=generator()),
    )
    u = planner(TensorDict({"observation": x0}, [4]))["action"]
    rel_err = ((u - u_lqr).abs() / u_lqr.abs()).max().item()
    print(f"LQR first action: max relative error {rel_err:.4f}")
    assert rel_err < 0.05, (u, u_lqr)


# ---------------------------------------------------------------- planner: behaviour
def test_good_policy_and_value_are_improved(device):
    env = PendulumDynamicsEnv(device=device)
    policy = controller_policy()
    value = TensorDictModule(PendulumValue(), ["observation"], ["state_value"])
    planner = DMDMPCPlanner(
        env=env,
        policy=policy,
        value=value,
        horizon=15,
        alpha=1.0,
        iterations=DMDIterations(steps=3),
        num_candidates=100,
        proposal=GaussianProposal(generator=generator(device=device)),
    )
    start = pendulum_start_states(64, device=device)
    data, stats = planner.plan_rollout(start, return_stats=True)
    # policy_return is the score of the policy's own closed-loop rollout
    own = env.rollout(15, policy, auto_reset=False, tensordict=env.reset(start.clone()))
    disc = 0.99 ** torch.arange(15.0, device=device)
    own_score = (own["next", "reward"][..., 0] * disc).sum(-1) + 0.99**15 * value(
        own[:, -1]["next"].copy()
    )["state_value"][..., 0]
    torch.testing.assert_close(stats["policy_return"], own_score)
    # data_return is the score of the returned transitions: the plan's where it won
    data_score = (data["next", "reward"][..., 0] * disc).sum(-1) + 0.99**15 * value(
        data[:, -1]["next"].copy()
    )["state_value"][..., 0]
    torch.testing.assert_close(stats["data_return"], data_score)
    used = stats["used_plan"]
    torch.testing.assert_close(stats["data_return"][used], stats["plan_return"][used])
    torch.testing.assert_close(stats["data_return"][~used], stats["policy_return"][~used])
    assert (stats["improvement"] >= 0).all()
    assert stats["improvement"].mean() > 1.0, stats["improvement"]
    assert used.float().mean() > 0.5


def _pendulum_returns(planner, episodes):
    real = GymEnv("Pendulum-v1")
    if hasattr(planner, "make_tensordict_primer"):  # its warm start, written under "next"
        real = TransformedEnv(real, planner.make_tensordict_primer())
    returns = []
    for ep in range(episodes):
        real.set_seed(100 + ep)
        returns.append(real.rollout(200, planner)["next", "reward"].sum().item())
    return sum(returns) / len(returns)


def _pendulum_online(episodes):
    torch.manual_seed(0)
    model = PendulumDynamicsEnv()
    H, M, K = 20, 100, 1  # same model evaluations per action for both planners: K * M * H
    dmd = DMDMPCPlanner(
        env=model,
        horizon=H,
        num_candidates=M,
        iterations=DMDIterations(steps=K),
        alpha=1.0,
        shift="previous",
        proposal=GaussianProposal(generator=generator()),
    )
    cem = CEMPlanner(model, planning_horizon=H, optim_steps=K, num_candidates=M, top_k=M // 10)
    dmd_return = _pendulum_returns(dmd, episodes)
    cem_return = _pendulum_returns(cem, episodes)
    print(
        f"Pendulum-v1 mean return over {episodes} episodes: DMD-MPC {dmd_return:.1f}, CEMPlanner {cem_return:.1f}"
    )
    assert dmd_return >= -200
    assert dmd_return > cem_return


def test_pendulum_online_swing_up_beats_cem():
    _pendulum_online(episodes=5)


@pytest.mark.slow
def test_pendulum_online_swing_up_beats_cem_long():
    _pendulum_online(episodes=20)


def test_planner_in_collector():
    planner = DMDMPCPlanner(
        env=PendulumDynamicsEnv(),
        horizon=5,
        num_candidates=16,
        alpha=1.0,
        shift="previous",
    )
    # the collector adds an InitTracker: its "is_init" restarts the previous-mean shift
    collector = Collector(
        GymEnv("Pendulum-v1"),
        planner,
        frames_per_batch=8,
        total_frames=16,
        max_frames_per_traj=5,
        auto_register_policy_transforms=True,
    )
    for batch in collector:
        assert batch["action"].shape == (8, 1)
        assert batch["action"].abs().max() <= 2.0
        assert batch["is_init"].any()
    collector.shutdown()


class _TerminatingLQ(LinearQuadraticEnv):
    """1-D ``x' = x + u``, reward ``x^2``, terminated once ``x' > 2``."""

    def __init__(self):
        super().__init__(
            torch.ones(1, 1),
            torch.ones(1, 1),
            -torch.ones(1, 1),
            torch.zeros(1, 1),
            action_bound=5.0,
        )

    def _step(self, tensordict):
        out = super()._step(tensordict)
        terminated = out["observation"] > 2
        return out.set("terminated", terminated).set("done", terminated.clone())


def test_post_done_rewards_and_value_are_masked():
    env = _TerminatingLQ()
    policy = TensorDictModule(lambda x: torch.ones_like(x), ["observation"], ["action"])
    value = TensorDictModule(lambda x: torch.full_like(x, 100.0), ["observation"], ["state_value"])
    td = TensorDict({"observation": torch.tensor([[0.5], [-10.0]])}, [2])
    gamma = 0.9
    planner = DMDMPCPlanner(env=env, policy=policy, value=value, horizon=5, alpha=0.0, gamma=gamma)
    data, stats = planner.plan_rollout(td, return_stats=True)
    # x: 0.5 -> 1.5 -> 2.5 (done): rewards 0.25, 2.25 then masked, no terminal value
    assert stats["plan_return"][0].item() == pytest.approx(0.25 + gamma * 2.25)
    assert data["valid"][0].tolist() == [True, True, False, False, False]
    # never done: every reward plus the terminal value
    xs = torch.arange(-10.0, -5.0)
    expected = (gamma ** torch.arange(5.0) * xs**2).sum() + gamma**5 * 100
    assert stats["plan_return"][1].item() == pytest.approx(expected.item())
    assert data["valid"][1].all()


class _MemberLQ(LinearQuadraticEnv):
    """LQ env with a per-trajectory ``"model_member"`` drawn at reset (as the ensemble env):
    ``x' = A x + (1 + member) B u``. Records the batch shapes it is reset with."""

    def __init__(self):
        super().__init__(A, B, Q, R, action_bound=50.0)
        self.state_spec = Composite(
            model_member=Unbounded(shape=(1,), dtype=torch.int64), shape=self.batch_size
        )
        self.reset_shapes = []

    def _reset(self, tensordict=None, **kwargs):
        out = super()._reset(tensordict, **kwargs)
        self.reset_shapes.append(tuple(out.batch_size))
        return out.set("model_member", torch.randint(0, 3, (*out.batch_size, 1)))

    def _step(self, tensordict):
        out = super()._step(tensordict)
        member = tensordict["model_member"].to(out["observation"].dtype)
        return out.set("observation", out["observation"] + member * (tensordict["action"] @ B.T))


def test_per_trajectory_model_state_is_kept():
    env = _MemberLQ()
    torch.manual_seed(0)
    policy = TensorDictModule(lambda x: -x[..., :1], ["observation"], ["action"])
    planner = DMDMPCPlanner(
        env=env,
        policy=policy,
        horizon=4,
        alpha=0.5,
        num_candidates=8,
        iterations=DMDIterations(steps=2),
    )
    td = TensorDict({"observation": torch.randn(2, 3, 2)}, [2, 3])
    data, stats = planner.plan_rollout(td, return_stats=True)
    # one reset of the start states, one of the [*B, M] candidates per optimisation step
    assert env.reset_shapes == [(6,), (6, 8), (6, 8)]
    member = data["model_member"]
    assert (member == member[..., :1, :]).all()  # one member for the whole trajectory
    x, u = data["observation"], data["action"]
    torch.testing.assert_close(data["next", "observation"], x @ A.T + (1 + member) * (u @ B.T))
    # the nominal rollout used the same members as the returned one (same reset)
    nominal = env.rollout(
        4,
        policy,
        auto_reset=False,
        tensordict=data[..., 0].select("observation", "model_member").clone(),
    )
    disc = 0.99 ** torch.arange(4.0)
    torch.testing.assert_close(
        stats["policy_return"], (nominal["next", "reward"][..., 0] * disc).sum(-1)
    )


# ---------------------------------------------------------------- planner: batching
def _planner(
    *,
    action_std=None,
    std_source="fixed",
    covariance_step=0.3,
    max_batch_elements=None,
    num_policy_candidates=0,
    device="cpu",
    **kwargs,
):
    env = PendulumDynamicsEnv(device=device)
    defaults = dict(
        env=env,
        policy=controller_policy(),
        horizon=6,
        alpha=0.7,
        num_candidates=20 - num_policy_candidates,  # the policy's candidates come on top
        iterations=DMDIterations(steps=2),
        proposal=GaussianProposal(
            action_std=action_std,
            std_source=std_source,
            covariance_step=covariance_step,
            generator=kwargs.pop("generator", generator(5, device)),
        ),
        stepper=EnvStepper(env, max_batch_elements=max_batch_elements),
        value=TensorDictModule(PendulumValue(), ["observation"], ["state_value"]),
    )
    if num_policy_candidates:
        defaults["shift"] = PolicyShift(policy_candidates=num_policy_candidates)
    defaults.update(kwargs)
    return DMDMPCPlanner(**defaults)


@pytest.mark.parametrize("max_batch_elements", [1, 20, 45, 1000])
@pytest.mark.parametrize("num_policy_candidates", [0, 4])
def test_chunking_gives_identical_results(max_batch_elements, num_policy_candidates, device):
    start = pendulum_start_states(7, device=device)
    kwargs = dict(num_policy_candidates=num_policy_candidates, device=device)
    ref_data, ref_stats = _planner(**kwargs).plan_rollout(start, return_stats=True)
    data, stats = _planner(max_batch_elements=max_batch_elements, **kwargs).plan_rollout(
        start, return_stats=True
    )
    assert torch.equal(data["action"], ref_data["action"])
    assert torch.equal(data["next", "observation"], ref_data["next", "observation"])
    assert torch.equal(stats["plan_return"], ref_stats["plan_return"])
    ref_action = _planner(**kwargs)(start.clone())["action"]
    action = _planner(max_batch_elements=max_batch_elements, **kwargs)(start.clone())["action"]
    assert torch.equal(action, ref_action)
    # and the comparison can fail: another seed gives another plan
    other = _planner(generator=generator(6, device), **kwargs).plan_rollout(start)["action"]
    assert not torch.equal(other, ref_data["action"])


@pytest.mark.parametrize("batch_size", [(), (1,), (5,), (2, 3)])
def test_any_batch_shape(batch_size, device):
    n = math.prod(batch_size)
    flat = pendulum_start_states(n, device=device)
    td = flat.reshape(batch_size)
    action = _planner(device=device)(td.clone())["action"]
    assert action.shape == (*batch_size, 1)
    data, stats = _planner(device=device).plan_rollout(td, return_stats=True)
    assert data.batch_size == (*batch_size, 6)
    assert stats.batch_size == batch_size
    # same draws as the flat batch: the layout of the start states does not matter
    torch.testing.assert_close(
        action.reshape(n, 1), _planner(device=device)(flat.clone())["action"]
    )


def test_policy_std_source_and_policy_candidates():
    env = PendulumDynamicsEnv()

    class PolicyWithScale(nn.Module):
        def forward(self, obs):
            return 0.1 * obs[..., :1], torch.full_like(obs[..., :1], 0.3)

    policy = TensorDictModule(PolicyWithScale(), ["observation"], ["action", "scale"])
    start = pendulum_start_states(3)
    planner = DMDMPCPlanner(
        env=env,
        policy=policy,
        horizon=4,
        alpha=1.0,
        num_candidates=1,
        proposal=GaussianProposal(std_source="policy", action_std=2.0, generator=generator(1)),
        utility=CEMEliteUtility(elite_fraction=1.0),
        never_worse=False,  # the DMD step itself, not the selection
    )
    data = planner.plan_rollout(start)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        nominal = env.rollout(4, policy, auto_reset=False, tensordict=env.reset(start.clone()))
    noise = torch.randn(3, 1, 4, 1, generator=generator(1))[:, 0]
    expected = (nominal["action"] + 0.6 * noise).clamp(-2, 2)  # std = 2.0 x policy scale 0.3
    torch.testing.assert_close(data["action"], expected)

    # every candidate the (deterministic) policy: the weighted mean is the policy's sequence
    planner = DMDMPCPlanner(
        env=env,
        policy=policy,
        horizon=4,
        alpha=0.5,
        num_candidates=0,
        shift=PolicyShift(policy_candidates=8),
    )
    torch.testing.assert_close(planner.plan_rollout(start)["action"], nominal["action"])
    # mixed with a stochastic actor: runs, in bounds
    planner = DMDMPCPlanner(
        env=env,
        policy=tanh_actor(),
        horizon=4,
        alpha=0.5,
        num_candidates=5,
        shift=PolicyShift(policy_candidates=3),
        proposal=GaussianProposal(std_source="policy"),
    )
    action = planner(start.clone())["action"]
    assert action.shape == (3, 1) and action.abs().max() <= 2.0


def test_horizon_can_change_between_rounds():
    planner = _planner(shift="previous", policy=None)
    start = pendulum_start_states(3)
    assert planner.plan_rollout(start).batch_size == (3, 6)
    start.update(start.pop("next"))  # the carried mean of horizon 6, as step_mdp leaves it
    planner.horizon = 9  # e.g. by the horizon schedule
    # the carried mean of horizon 6 is forgotten: the same round as a fresh planner's
    fresh = _planner(shift="previous", policy=None)
    fresh.horizon = 9
    planner.proposal.generator, fresh.proposal.generator = generator(5), generator(5)
    data, stats = planner.plan_rollout(start, return_stats=True)
    torch.testing.assert_close(
        data["action"], fresh.plan_rollout(pendulum_start_states(3))["action"]
    )
    key = planner.tensor_keys.previous_mean
    assert data.batch_size == (3, 9) and start["next", key].shape == (3, 9, 1)
    per_step = _planner(action_std=torch.linspace(0.5, 1.0, 6).unsqueeze(-1))
    with pytest.raises(ValueError, match="action_std must broadcast"):
        per_step.horizon = 9
    with pytest.raises(ValueError, match="horizon must be an integer"):
        planner.horizon = 0


def test_set_keys():
    planner = _planner()
    planner.set_keys(state_value="v")
    with pytest.raises(ValueError, match="accepted"):
        planner.set_keys(bogus="x")
    planner.value = TensorDictModule(PendulumValue(), ["observation"], ["v"])
    assert planner(pendulum_start_states(2))["action"].shape == (2, 1)
    planner.set_keys(state_value=None)
    assert planner.tensor_keys.state_value == "state_value"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(alpha=1.5), r"alpha must lie in \[0.0, 1.0\]"),
        (dict(alpha=-0.1), r"alpha must lie in \[0.0, 1.0\]"),
        (dict(horizon=0), "horizon must be an integer >= 1"),
        (dict(shift="bad"), "valid choices: 'policy', 'previous', 'zero'"),
        (dict(std_source="bad"), "valid choices: 'fixed', 'policy'"),
        (dict(policy=None), "shift='policy' needs a policy"),
        (dict(policy=None, shift="zero", std_source="policy"), "needs a policy"),
        (dict(num_candidates=-1), "num_candidates must be an integer >= 0"),
        (dict(gamma=0.0), "gamma must lie in"),
        (dict(covariance_step=2.0), "covariance_step must lie in"),
        (dict(max_batch_elements=0), "max_batch_elements must be"),
        (dict(action_std=torch.ones(3, 1)), "action_std must broadcast"),
        (dict(action_std=torch.ones(2)), "action_std must broadcast"),
        (dict(action_std=-1.0), "action_std must be finite and > 0"),
    ],
)
def test_bad_planner_inputs_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _planner(**kwargs)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: CEMEliteUtility(elite_fraction=0.0), r"elite_fraction must lie in \(0, 1\]"),
        (lambda: CEMEliteUtility(elite_fraction=1.5), r"elite_fraction must lie in \(0, 1\]"),
        (lambda: CEMEliteUtility(weighting="x"), "valid choices: 'return', 'uniform'"),
        (lambda: MPPIUtility(temperature=0.0), "temperature must be > 0"),
        (lambda: MPPIUtility(temperature=-1.0), "temperature must be > 0"),
    ],
)
def test_bad_utility_inputs_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_sample_shift_with_alpha_zero_is_the_stochastic_policy_rollout():
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal

    env = PendulumDynamicsEnv()
    net = TensorDictModule(
        torch.nn.Sequential(torch.nn.Linear(3, 2), NormalParamExtractor()),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    )
    actor = ProbabilisticActor(
        net,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -2.0, "high": 2.0},
        spec=env.action_spec,
    )
    start = TensorDict({"observation": torch.tensor([[1.0, 0.0, 0.0]]).repeat(64, 1)}, [64])
    mean_shift = DMDMPCPlanner(env=env, policy=actor, horizon=4, alpha=0.0).plan_rollout(start)
    sampled = DMDMPCPlanner(
        env=env, policy=actor, horizon=4, alpha=0.0, shift=PolicyShift(sample=True)
    )
    sampled = sampled.plan_rollout(start)
    # Same start state: the mean shift gives one action sequence, the sampled one many.
    assert mean_shift["action"][:, 0].std() < 1e-6
    assert sampled["action"][:, 0].std() > 0.05


def test_acting_keeps_never_worse_online_and_explores_with_the_policys_noise():
    # act_with_planner: the planner as the behaviour policy takes the policy's first action
    # where its plan scores below the policy's own rollout (as plan_rollout keeps data), and
    # explores with the policy's sampling noise only under ExplorationType.RANDOM
    actor, env, starts = tanh_actor(0), PendulumDynamicsEnv(), pendulum_start_states(64)

    def planner(never_worse=True):
        return DMDMPCPlanner(
            env=env, policy=actor, horizon=5, num_candidates=4, alpha=1.0,
            never_worse=never_worse, proposal=GaussianProposal(action_std=2.0, generator=generator(0)),
        )  # fmt: skip

    data, stats = planner().plan_rollout(starts.clone(), return_stats=True)
    used = stats["used_plan"]
    assert used.any() and not used.all(), used.float().mean()  # some plans lose to the policy
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        acted = planner()(starts.clone())["action"]
        unguarded = planner(never_worse=False)(starts.clone())["action"]
        policy_mean = actor(starts.clone())["action"]
    torch.testing.assert_close(acted, data["action"][:, 0])
    torch.testing.assert_close(acted[~used], policy_mean[~used])
    torch.testing.assert_close(unguarded, stats["plan_actions"][:, 0].clamp(-2, 2))
    assert not torch.allclose(acted[~used], unguarded[~used])
    with set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(1)
        noisy = planner()(starts.clone())["action"]
    moved, inside = (noisy - acted).abs() > 1e-6, acted.abs() < 2.0 - 1e-6  # (bounds clip)
    assert moved[inside].float().mean() > 0.95 and noisy.abs().max() <= 2.0
