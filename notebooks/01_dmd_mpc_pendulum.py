# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: -all
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # DMD-MPC on the pendulum (known dynamics)
#
# This tutorial introduces the inner loop of M-DeMoRL (Mishra et al., *Dynamic Mirror
# Descent based MPC for Accelerating Robot Learning*, ICRA 2022): **dynamic-mirror-descent
# MPC** (DMD-MPC, Wagener et al. 2019), as implemented by
# `torchrl_demorl.planners.DMDMPCPlanner`.
#
# To look at the planner alone, the model here is *exact*: `PendulumDynamicsEnv` is a
# TorchRL model env whose dynamics and reward are those of gymnasium's `Pendulum-v1`.
# Notebook 02 swaps it for a learned ensemble.
#
# ## One DMD-MPC round
#
# The planner keeps a Gaussian over action sequences $U = (u_0, \dots, u_{H-1})$ with mean
# $\mu_t \in \mathbb{R}^{H \times |A|}$ and a diagonal covariance $\Sigma$. At round $t$
# (state $x_t$):
#
# 1. **Shift**: $\tilde\mu_t = \Phi_t(\mu_{t-1})$, the prior mean of this round;
# 2. **Sample** $M$ sequences $U_i \sim \mathcal{N}(\tilde\mu_t, \Sigma)$, clipped to the action
#    bounds, and roll them out on the model from $x_t$;
# 3. **Score** them: $C_i = \sum_{h=0}^{H-1} \gamma^h r(x_h, u_h) + \gamma^H V(x_H)$
#    (rewards here, higher is better; $V$ is optional);
# 4. **Mirror-descent step**: with weights $w = \mathrm{utility}(C)$, $\sum_i w_i = 1$,
#
# $$ g_t = \sum_i w_i\, U_i, \qquad \mu_t = (1 - \alpha)\, \tilde\mu_t + \alpha\, g_t . $$
#
# Online MPC executes $u_t = \mu_{t,0}$ and starts again at $x_{t+1}$.
#
# ## The shift operator $\Phi_t$
#
# * `shift="previous"` (classical DMD-MPC): the previous mean shifted by one step,
#   $\tilde\mu_{t,h} = \mu_{t-1,h+1}$, its last step repeated: a warm start;
# * `shift="zero"`: $\tilde\mu_t = 0$, every round starts from scratch;
# * `shift="policy"` (M-DeMoRL): $\tilde\mu_{t,h} = \pi_\theta(x_{t,h})$ along the model
#   rollout of the RL policy. With $\alpha = 0$ the planner returns the policy's own
#   rollout: model-based policy optimisation (MBPO) is the special case $\alpha = 0$.
#
# ## Utilities: CEM elites vs MPPI
#
# * `CEMEliteUtility(elite_fraction=p)` (the paper, $p = 0.1$): only the best
#   $\lceil pM \rceil$ candidates get weight. The paper's return-weighted mean
#   $g_t = \sum_{i \in \text{elites}} C_i U_i / \sum_{i \in \text{elites}} C_i$ is ill-defined
#   for negative returns, so the library weights each elite by its margin over the best
#   non-elite, $w_i \propto C_i - C_{\text{thr}}$ (plus a small floor);
# * `MPPIUtility(temperature=λ)` (MPPI / MoPAC): $w_i \propto \exp(C_i / \lambda)$.

# %%
import math
import os
import time
import warnings

import matplotlib.pyplot as plt
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import Compose, GymEnv, InitTracker, SerialEnv, TransformedEnv
from torchrl.modules import CEMPlanner, MPPIPlanner
from torchrl.objectives.value import TDLambdaEstimator

from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.planners import DMDIterations, DMDMPCPlanner, GaussianProposal
from torchrl_demorl.planners.utilities import CEMEliteUtility, MPPIUtility

torch.set_num_threads(1)  # tiny batched problems: one thread is fastest
torch.manual_seed(0)
NOTEBOOK_START = time.perf_counter()
ON_CI = bool(os.environ.get("CI"))  # CI runs fewer episodes

# %% [markdown]
# ## The known-dynamics model env
#
# `PendulumDynamicsEnv` is batch-unlocked: `reset(td)` starts one trajectory per
# observation in `td`, of any batch shape. Observations are $[\cos\theta, \sin\theta,
# \dot\theta]$, the torque lies in $[-2, 2]$. A quick check that it steps like the real
# `Pendulum-v1` (wrapped by TorchRL's `GymEnv`) under the same random actions:

# %%
model = PendulumDynamicsEnv()
real = GymEnv("Pendulum-v1")
real.set_seed(0)
real_traj = real.rollout(50)  # random actions
model_next = model.step(real_traj.select("observation", "action").clone())
gap = (model_next["next", "observation"] - real_traj["next", "observation"]).abs().max()
print(f"max |model - gymnasium| next observation over 50 steps: {gap:.2e}")

# %% [markdown]
# ## Online DMD-MPC on the real Pendulum-v1
#
# Called on a tensordict of observations, the planner writes the first action of its
# optimised mean, so it is directly the policy of `env.rollout` (or of a TorchRL
# collector). Classical DMD-MPC: warm-start shift, $\alpha = 1$, CEM elites, $H = 20$,
# $M = 100$ candidates and one optimisation step per control step.


# %%
def make_planner(**kwargs):
    defaults = dict(env=model, horizon=20, num_candidates=100, alpha=1.0, shift="previous")
    defaults.update(kwargs)
    # a seeded generator draws the proposal's sampling noise: reproducible runs
    proposal = GaussianProposal(generator=torch.Generator().manual_seed(0))
    return DMDMPCPlanner(proposal=proposal, **defaults)


def rollout_with(env, steps, planner):
    """``env.rollout`` with the planner's primer: its warm start, written under "next",
    goes from step to step (TorchRL's planners carry no state: as they are)."""
    if hasattr(planner, "make_tensordict_primer"):
        env = TransformedEnv(env, planner.make_tensordict_primer())
    return env.rollout(steps, planner)


planner = make_planner(utility=CEMEliteUtility(elite_fraction=0.1))
real.set_seed(0)
t0 = time.perf_counter()
episode = rollout_with(real, 200, planner)
episode_return = episode["next", "reward"].sum().item()
print(f"DMD-MPC episode return: {episode_return:.1f} ({time.perf_counter() - t0:.1f} s)")

real.set_seed(0)
zero_episode = real.rollout(200, lambda td: td.set("action", torch.zeros(1)))
zero_return = zero_episode["next", "reward"].sum().item()
print(f"zero-torque episode return: {zero_return:.1f}")


# %%
def angle(observation):
    """theta in (-pi, pi] from [cos, sin, thetadot], NaN where it wraps (for plotting)."""
    theta = torch.atan2(observation[..., 1], observation[..., 0])
    wraps = torch.zeros_like(theta, dtype=torch.bool)
    wraps[1:] = (theta[1:] - theta[:-1]).abs() > math.pi
    return theta.masked_fill(wraps, math.nan)


fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
ax0.plot(angle(episode["observation"]), label="DMD-MPC")
ax0.plot(angle(zero_episode["observation"]), "--", label="zero torque")
ax0.axhline(0.0, color="k", lw=0.5)
ax0.set_ylabel(r"angle $\theta$ (rad, 0 = upright)")
ax0.legend(loc="upper right")
ax1.plot(episode["action"][:, 0])
ax1.set_ylabel("torque")
ax1.set_xlabel("step")
fig.suptitle("Pendulum-v1 swing-up by online DMD-MPC on the known dynamics")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The planner in a TorchRL `Collector`
#
# The planner keeps no state: its warm start (with `shift="previous"`, the previous round's
# mean) travels in the tensordict, as TorchRL's `TdMpc2Planner` carries its own. To act
# inside a TorchRL `Collector`, append `planner.make_tensordict_primer()` to the env, which
# makes the carried mean part of the env's specs, and TorchRL's `InitTracker`, whose
# `is_init` flag restarts it on a new episode. Without them the collector warns ("missing
# transforms required by the policy") and one episode's last plan warm-starts the next.
# A collected batch leaves out keys with a leading underscore, so the carried mean is
# renamed here to look at it.

# %%
collector_planner = make_planner(utility=CEMEliteUtility(elite_fraction=0.1))
collector_planner.set_keys(previous_mean="plan_mean")
collector_env = TransformedEnv(
    GymEnv("Pendulum-v1"), Compose(InitTracker(), collector_planner.make_tensordict_primer())
)
collector_env.set_seed(0)
with warnings.catch_warnings():
    warnings.simplefilter("error", FutureWarning)  # a missing primer would raise here
    collector = Collector(collector_env, collector_planner, frames_per_batch=100, total_frames=200)
    batches = [batch for batch in collector]
collector.shutdown()
collected = torch.cat(batches)
collector_return = collected["next", "reward"].sum().item()
plans = collected["plan_mean"]  # [200, H, 1]: the plan of every step
# warm start: each plan, one step on, continues the previous one
drift = (plans[1:, :-1] - plans[:-1, 1:]).abs().mean().item()
print(
    f"collected {collected.batch_size[0]} steps, episode starts at {collected['is_init'].nonzero()[:, 0].tolist()}"
)
print(f"DMD-MPC episode return inside the collector: {collector_return:.1f}")
print(f"mean |plan_t[h] - plan_(t-1)[h+1]|: {drift:.3f} (torque range [-2, 2])")

# %% [markdown]
# ## Shift, step size and utility
#
# Four real episodes per setting (a `SerialEnv` of four `GymEnv`s, seeds 0-3, so the
# planner runs on a batch of four states at once), same planning budget for all.

# %%
settings = {
    "previous, alpha=1.0, CEM": dict(shift="previous", alpha=1.0),
    "previous, alpha=0.5, CEM": dict(shift="previous", alpha=0.5),
    "previous, alpha=0.2, CEM": dict(shift="previous", alpha=0.2),
    "zero,     alpha=1.0, CEM": dict(shift="zero", alpha=1.0),
    "zero,     alpha=0.5, CEM": dict(shift="zero", alpha=0.5),
    "previous, alpha=1.0, MPPI lambda=1": dict(utility=MPPIUtility(temperature=1.0)),
    "previous, alpha=1.0, MPPI lambda=10": dict(utility=MPPIUtility(temperature=10.0)),
}
batch_env = SerialEnv(4, lambda: GymEnv("Pendulum-v1"))
results = {}
batch_env.set_seed(0)
zeros = batch_env.rollout(200, lambda td: td.set("action", torch.zeros(4, 1)))
results["zero torque (baseline)"] = zeros["next", "reward"].sum((-2, -1))
for name, kwargs in settings.items():
    batch_env.set_seed(0)
    rollout = rollout_with(batch_env, 200, make_planner(**kwargs))
    results[name] = rollout["next", "reward"].sum((-2, -1))
batch_env.close()

print(f"{'setting':38s} {'mean return':>12s} {'min':>8s} {'max':>8s}")
for name, returns in results.items():
    print(f"{name:38s} {returns.mean():12.1f} {returns.min():8.1f} {returns.max():8.1f}")

# %% [markdown]
# What the table shows (one optimisation step per control step):
#
# * the **warm start** matters most: with `shift="previous"` the optimisation of past
#   rounds carries over, with `shift="zero"` every round starts from zero;
# * $\alpha < 1$ moves the mean only part of the way to $g_t$: slower with the warm start,
#   and with the zero shift it shrinks every torque towards 0;
# * **CEM elites and MPPI** behave alike once MPPI's temperature matches the scale of the
#   returns (here tens); a large temperature averages over nearly all candidates.
#
# ## `optim_steps`, and TorchRL's `CEMPlanner` and `MPPIPlanner` at equal evaluations
#
# `optim_steps = K` (here `iterations=DMDIterations(steps=K)`) repeats sample-score-update
# $K$ times per control step, each round
# re-centred on the new mean: $M \times H \times K$ model steps per action. TorchRL ships two
# sampling planners on the same `MPCPlannerBase`: `CEMPlanner` (mean and std of the top-k
# candidates) and `MPPIPlanner` (exponentially weighted top-k; its `temperature`
# *multiplies* the advantage, $w_i \propto \exp(\text{temperature} \cdot A_i)$, and the advantage
# comes from a TorchRL value estimator: here TD($\lambda = 1$) over a zero value, i.e. the
# sum of rewards). Both start every control step from a zero mean and unit std, so the
# fair DMD-MPC counterpart of their update is `shift="zero"`; `shift="previous"` adds
# DMD-MPC's warm start. All four get the same model (the exact dynamics), $M = 100$,
# $H = 20$, 10 % elites and the same $K$, i.e. the same number of model evaluations.

# %%
zero_value = TensorDictModule(
    lambda observation: torch.zeros(*observation.shape[:-1], 1),
    in_keys=["observation"],
    out_keys=["state_value"],
)
reward_to_go = TDLambdaEstimator(gamma=1.0, lmbda=1.0, value_network=zero_value)


def same_budget_planners(optim_steps, M=100, H=20):
    return {
        "DMD-MPC, previous shift": make_planner(iterations=DMDIterations(steps=optim_steps)),
        "DMD-MPC, zero shift": make_planner(
            iterations=DMDIterations(steps=optim_steps), shift="zero"
        ),
        "TorchRL CEMPlanner": CEMPlanner(
            model, planning_horizon=H, optim_steps=optim_steps, num_candidates=M, top_k=M // 10
        ),
        "TorchRL MPPIPlanner": MPPIPlanner(
            model,
            reward_to_go,
            temperature=0.1,
            planning_horizon=H,
            optim_steps=optim_steps,
            num_candidates=M,
            top_k=M // 10,
        ),
    }


num_episodes, episode_steps = (2, 100) if ON_CI else (4, 200)  # CI: the swing-up phase only
batch_env = SerialEnv(num_episodes, lambda: GymEnv("Pendulum-v1"))
planner_returns = {}  # (name, optim_steps) -> mean return over the episodes
for optim_steps in (1, 3):
    for name, candidate_planner in same_budget_planners(optim_steps).items():
        torch.manual_seed(0)  # TorchRL's planners draw from the global RNG
        batch_env.set_seed(0)
        rollout = rollout_with(batch_env, episode_steps, candidate_planner)
        planner_returns[name, optim_steps] = rollout["next", "reward"].sum((-2, -1)).mean().item()
batch_env.close()

names = list(same_budget_planners(1))
print(
    f"{'planner (M=100, H=20)':26s} {'K=1':>8s} {'K=3':>8s}   "
    f"mean return of {num_episodes} episodes, {episode_steps} steps"
)
for name in names:
    print(f"{name:26s} {planner_returns[name, 1]:8.1f} {planner_returns[name, 3]:8.1f}")

fig, ax = plt.subplots(figsize=(7, 3.2))
width = 0.38
for i, optim_steps in enumerate((1, 3)):
    ax.bar(
        [j + (i - 0.5) * width for j in range(len(names))],
        [planner_returns[name, optim_steps] for name in names],
        width,
        label=f"optim_steps = {optim_steps} ({100 * 20 * optim_steps:,} model steps / action)",
    )
ax.set_xticks(range(len(names)), [name.replace(" ", "\n", 1) for name in names])
ax.set_ylabel("episode return (higher is better)")
ax.set_ylim(1.5 * min(planner_returns.values()), 0)  # room below the bars for the legend
ax.set_title("Pendulum-v1 online MPC at equal model evaluations")
ax.legend(loc="lower left", fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# With one optimisation step, the warm start is worth more than any update rule: the three
# planners that restart from a zero mean do far worse than DMD-MPC's shifted mean. With
# three steps per action the zero-mean planners catch up part of the way (CEM, MPPI and
# DMD-MPC's zero shift then land close together: the same elite fraction and nearly the
# same update), while the warm-started DMD-MPC gains little from the extra steps, having
# already carried its optimisation over from the previous control steps. More
# `optim_steps` cost proportionally more model evaluations; where a policy or the previous
# plan gives a good prior, one step is usually the better use of the budget.
#
# ## `plan_rollout`: whole optimised sequences, and the policy shift
#
# M-DeMoRL does not execute the planner on the robot: it calls `plan_rollout` on a batch
# of start states, rolls the optimised mean $\mu_t$ out on the model and pushes those
# transitions to the MPC buffer. With a policy and `shift="policy"`, the prior mean is the
# policy's own closed-loop rollout, and the returned statistics compare the two on the
# model: `improvement = plan_return - policy_return`.
#
# The policy below is a deliberately weak hand-written PD controller towards upright: its
# gains are too low to hold the pole even close to the top, and no PD controller swings it
# up from below within the torque limit.


# %%
def pd_controller(observation):
    theta = torch.atan2(observation[..., 1], observation[..., 0])
    return (-(2.0 * theta + 0.5 * observation[..., 2])).clamp(-2.0, 2.0).unsqueeze(-1)


policy = TensorDictModule(pd_controller, in_keys=["observation"], out_keys=["action"])

model.set_seed(0)
starts = model.reset(TensorDict({}, [16]))  # 16 random start states
print(f"{'alpha':>5s} {'policy return':>14s} {'plan return':>12s} {'improvement':>12s}")
plan_stats = {}
for alpha in (0.0, 0.2, 0.5, 1.0):
    mbpo_or_dmd = make_planner(
        policy=policy,
        shift="policy",
        alpha=alpha,
        horizon=30,
        num_candidates=200,
        iterations=DMDIterations(steps=3),
    )
    data, stats = mbpo_or_dmd.plan_rollout(starts, return_stats=True)
    plan_stats[alpha] = (data, stats)
    print(
        f"{alpha:5.1f} {stats['policy_return'].mean():14.2f} "
        f"{stats['plan_return'].mean():12.2f} {stats['improvement'].mean():12.2f}"
    )

# %% [markdown]
# The returns are discounted ($\gamma = 0.99$) model scores over $H = 30$ steps, averaged
# over the 16 start states. $\alpha$ interpolates between the policy ($\alpha = 0$) and
# the sample-based step. The improvement is an average: a single stochastic step can lose
# a little on start states where the policy is already near-optimal.
#
# **$\alpha = 0$ is MBPO**: no candidate is sampled and the rollout *is* the policy's own
# closed-loop rollout on the model, step for step:

# %%
mbpo_data, mbpo_stats = plan_stats[0.0]
own = model.rollout(30, policy, auto_reset=False, tensordict=model.reset(starts.clone()))
same = torch.equal(mbpo_data["next", "observation"], own["next", "observation"])
print("alpha=0 rollout == policy rollout:", same)
print("alpha=0 improvement:", mbpo_stats["improvement"].abs().max().item())

# %%
data, stats = plan_stats[1.0]
i = int(stats["improvement"].argmax())
fig, ax = plt.subplots(figsize=(7, 3))
for traj, label in ((own[i], "PD policy (alpha=0)"), (data[i], "DMD-MPC plan (alpha=1)")):
    ax.plot(angle(traj["next", "observation"]), label=label)
ax.set_xlabel("model step")
ax.set_ylabel(r"$\theta$ (rad)")
ax.set_title(f"start state {i}: improvement {stats['improvement'][i]:.1f}")
ax.legend()
plt.show()
print(f"notebook ran in {time.perf_counter() - NOTEBOOK_START:.1f} s")

# %% [markdown]
# ## Checks

# %%
assert gap < 1e-3, "the analytic model should step like gymnasium's Pendulum-v1"
assert episode_return > -400, f"DMD-MPC failed to swing up: {episode_return:.1f}"
assert episode_return > zero_return + 200, (episode_return, zero_return)
assert collector_return > -400, (
    f"DMD-MPC in the collector failed to swing up: {collector_return:.1f}"
)
assert collected["is_init"].flatten().tolist() == [True] + [False] * 199
warm, cold = results["previous, alpha=1.0, CEM"], results["zero,     alpha=1.0, CEM"]
assert warm.mean() > cold.mean(), "the warm-start shift should beat the zero shift"
assert same and mbpo_stats["improvement"].abs().max() == 0, "alpha=0 must reproduce the policy"
assert plan_stats[1.0][1]["improvement"].mean() > 0, "DMD-MPC should improve on the PD policy"
warm_k1 = planner_returns["DMD-MPC, previous shift", 1]
assert warm_k1 > planner_returns["TorchRL CEMPlanner", 1], "warm start should beat CEM at K=1"
cem_k1, cem_k3 = planner_returns["TorchRL CEMPlanner", 1], planner_returns["TorchRL CEMPlanner", 3]
assert cem_k3 > cem_k1, f"more optimisation steps should help a cold-started CEM: {cem_k1, cem_k3}"
