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
# # A learned world model, and DMD-MPC on it
#
# Notebook 01 ran DMD-MPC on the exact pendulum dynamics. M-DeMoRL plans on a **learned**
# model instead: a probabilistic ensemble $f_\phi$ of $K$ Gaussian MLPs, fitted on the real
# transitions $\mathcal{D}_{env}$, each member predicting the normalised
# $[\Delta x, r]$ from $[x, u]$. This notebook
#
# 1. collects random transitions of the real `Pendulum-v1`;
# 2. fits a small `ProbabilisticEnsemble` with `WorldModelTrainer` (holdout split, early
#    stopping, elite selection);
# 3. wraps it as a TorchRL model env, `EnsembleModelEnv`, and compares TS1 with expectation
#    propagation and the spread of the ensemble;
# 4. runs `DMDMPCPlanner` on the learned model from real start states (the inner loop of
#    M-DeMoRL) and checks the plan against the policy, on the model and on the true system.

# %%
import time

import matplotlib.pyplot as plt
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type

from torchrl_demorl.data import random_transitions
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.evaluation import SimulatorReplay, measure_planner_gain
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import DMDIterations, DMDMPCPlanner, GaussianProposal

torch.set_num_threads(1)  # small networks: one thread is fastest
torch.manual_seed(0)
NOTEBOOK_START = time.perf_counter()

# %% [markdown]
# ## 1. Real transitions
#
# `random_transitions` runs a TorchRL `GymEnv` under uniformly random torques and returns a
# flat tensordict of transitions with TorchRL's keys (`observation`, `action`,
# `("next", "observation")`, `("next", "reward")`, ...): 15 episodes for training, 5 more
# (another seed) as a test set.

# %%
data = random_transitions("Pendulum-v1", 3000, seed=0)
test_data = random_transitions("Pendulum-v1", 1000, seed=1)
print(data)
print("reward range:", data["next", "reward"].min().item(), data["next", "reward"].max().item())

# %% [markdown]
# ## 2. Fit the ensemble
#
# Five members of three hidden layers of 64 units (the paper uses 7 members, 4 x 200;
# this is a tutorial). The trainer holds out 20 % of the data, keeps each member's best
# weights on the holdout, and makes the `num_elites` best members the elites that predict.
# Losses and MSEs are in normalised target units.

# %%
ensemble = ProbabilisticEnsemble(
    3 + 1, 3 + 1, num_members=5, num_elites=3, hidden_features=64, num_hidden_layers=3
)
world_model = WorldModel(
    ensemble,
    observation_dim=3,
    action_dim=1,
    termination_fn="Pendulum-v1",  # never terminates
    generator=torch.Generator().manual_seed(0),
)
trainer = WorldModelTrainer(
    world_model, batch_size=128, max_epochs=20, generator=torch.Generator().manual_seed(0)
)
metrics = trainer.fit(data)
print(f"{metrics['epochs']} epochs in {metrics['seconds']:.1f} s")
print(f"{'member':>6s} {'holdout MSE':>12s} {'holdout NLL':>12s}  elite")
for k in range(ensemble.num_members):
    mark = "*" if k in metrics["elites"] else ""
    print(f"{k:6d} {metrics['holdout_mse'][k]:12.5f} {metrics['holdout_nll'][k]:12.2f}  {mark}")
holdout_mse = metrics["elite_holdout_mse"]
test_mse = trainer.elite_mean_mse(test_data)
print(f"elite holdout MSE: {holdout_mse:.5f}, elite-mean MSE on the test episodes: {test_mse:.5f}")

# %% [markdown]
# ## 3. The learned model as a TorchRL env
#
# `EnsembleModelEnv` is a batch-unlocked `ModelBasedEnvBase`. `from_env` copies the specs
# of the real env; `start_states` is the pool that `reset()` draws from when it is given
# no observation (M-DeMoRL draws start states from $\mathcal{D}_{env}$). Each trajectory
# also gets an elite member at reset (`"model_member"`), kept for the whole rollout: that
# is PETS' **TS1** propagation, the default.

# %%
real = GymEnv("Pendulum-v1")
model_env = EnsembleModelEnv.from_env(
    real, world_model, start_states=data["observation"], generator=torch.Generator().manual_seed(0)
)
check_env_specs(model_env, seed=0)
with torch.no_grad():
    imagined = model_env.rollout(5, auto_reset=True)  # random actions from a pooled start state
print(imagined["model_member"], imagined["next", "reward"].squeeze(-1))

# %% [markdown]
# ### TS1 vs expectation propagation
#
# Same start state and the same 40 random torques, open loop:
#
# * the **true** pendulum (`PendulumDynamicsEnv`, exact `Pendulum-v1` dynamics);
# * **expectation**: the mean of the elites' predicted means, deterministic;
# * **TS1**: 30 particles, each through its own elite all along, sampling the member's
#   Gaussian at every step (`sample=True`, MBPO's setting for imagined data).

# %%
true_env = PendulumDynamicsEnv()
gen = torch.Generator().manual_seed(1)
start_obs = test_data["observation"][5]
actions = 4 * torch.rand(40, 1, generator=gen) - 2


@torch.no_grad()
def open_loop(env, num_particles):
    """Next observations ``[particles, H, 3]`` under ``actions`` from ``start_obs``."""
    td = TensorDict({"observation": start_obs.expand(num_particles, 3).clone()}, [num_particles])
    td = env.reset(td)
    out = []
    for action in actions:
        td["action"] = action.expand(num_particles, 1).clone()
        td = env.step(td)
        out.append(td["next", "observation"])
        td = env.step_mdp(td)
    return torch.stack(out, 1)


truth = open_loop(true_env, 1)
world_model.set_propagation("expectation")
expectation = open_loop(model_env, 1)
world_model.set_propagation("ts1")
ts1 = open_loop(model_env, 30)

fig, axes = plt.subplots(1, 2, figsize=(10, 3.2), sharex=True)
for ax, dim, label in ((axes[0], 0, r"$\cos\theta$ (tip height)"), (axes[1], 2, r"$\dot\theta$")):
    ax.plot(ts1[..., dim].T, color="tab:orange", lw=0.5, alpha=0.5)
    ax.plot(truth[0, :, dim], "k", lw=2, label="true dynamics")
    ax.plot(expectation[0, :, dim], "--", color="tab:blue", label="expectation")
    ax.plot([], [], color="tab:orange", lw=0.5, label="TS1 particles")
    ax.set_xlabel("step")
    ax.set_ylabel(label)
axes[0].legend()
fig.suptitle("open-loop predictions of the learned ensemble")
fig.tight_layout()
plt.show()

expectation_error = (expectation - truth).norm(dim=-1)[0]
ts1_spread = ts1.std(0).norm(dim=-1)
print(f"{'step':>4s} {'|expectation - true|':>21s} {'TS1 spread':>11s}")
for h in (0, 9, 19, 39):
    print(f"{h + 1:4d} {expectation_error[h]:21.4f} {ts1_spread[h]:11.4f}")

# %% [markdown]
# Both the error of the mean prediction and the spread of the TS1 particles grow with the
# horizon, by an order of magnitude or more over 40 steps: the spread is what tells a
# planner how far ahead the model can be trusted.
#
# ### Ensemble spread: in and out of the data
#
# The elites agree where they saw data and disagree elsewhere (epistemic uncertainty). The
# random-action data never exceeds the speed limit $|\dot\theta| \le 8$; inputs with
# $\dot\theta = 12$ are out of distribution.


# %%
@torch.no_grad()
def elite_disagreement(observation, action):
    """Std across elites of the predicted ``[delta obs, reward]``, averaged over targets."""
    x = world_model.input_normalizer.normalize(torch.cat([observation, action], -1))
    mean, _ = ensemble(x, members=ensemble.elites)
    return world_model.target_normalizer.denormalize(mean).std(0).mean(-1)


theta = (2 * torch.rand(1000, generator=gen) - 1) * torch.pi
fast_obs = torch.stack([theta.cos(), theta.sin(), torch.full_like(theta, 12.0)], -1)
spread_in = elite_disagreement(test_data["observation"], test_data["action"]).mean().item()
spread_out = elite_disagreement(fast_obs, test_data["action"]).mean().item()
print(f"elite disagreement on test transitions: {spread_in:.4f}")
print(f"elite disagreement at thetadot = 12:    {spread_out:.4f} ({spread_out / spread_in:.0f}x)")

# %% [markdown]
# ## 4. DMD-MPC on the learned model
#
# The M-DeMoRL inner loop: start states drawn from the real data, the policy shift
# $\tilde\mu_{t,h} = \pi_\theta(x_{t,h})$, CEM elites (10 %), and
# $\mu_t = (1 - \alpha)\tilde\mu_t + \alpha g_t$. The policy is SAC's tanh-Gaussian actor
# from `make_sac_modules`, untrained here (the outer loop would train it); the shift uses
# its deterministic action. `gamma=1` and no terminal value, so that the scores are plain
# sums of rewards over $H = 30$ steps and can be compared with the true system.

# %%
actor, qvalue = make_sac_modules(3, model_env.action_spec, hidden_sizes=(64, 64))
index = torch.randperm(data.shape[0], generator=gen)[:32]
starts = TensorDict({"observation": data["observation"][index]}, [32])

planner = DMDMPCPlanner(
    env=model_env,
    policy=actor,
    shift="policy",
    alpha=1.0,
    horizon=30,
    num_candidates=200,
    iterations=DMDIterations(steps=3),
    gamma=1.0,
    proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)),
)
t0 = time.perf_counter()
plan, stats = planner.plan_rollout(starts, return_stats=True)
print(f"planned {starts.shape[0]} start states in {time.perf_counter() - t0:.2f} s")
print(plan)

# %% [markdown]
# `plan` holds the optimised sequences rolled out on the model: the transitions M-DeMoRL
# pushes to $\mathcal{D}_{MPC}$ (`"valid"` flags steps after a predicted termination,
# none here). Is the improvement real? Replay the planned actions open loop on the true
# pendulum, and run the policy closed loop on it, from the same start states:

# %%
with torch.no_grad():
    true_plan = true_env.reset(starts.clone())
    plan_true_return = torch.zeros(32)
    for h in range(30):
        true_plan["action"] = plan["action"][:, h]
        true_plan = true_env.step(true_plan)
        plan_true_return += true_plan["next", "reward"][:, 0]
        true_plan = true_env.step_mdp(true_plan)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        own = true_env.rollout(
            30, actor, auto_reset=False, tensordict=true_env.reset(starts.clone())
        )
    policy_true_return = own["next", "reward"].sum((-2, -1))

model_improvement = stats["improvement"].mean().item()
true_improvement = (plan_true_return - policy_true_return).mean().item()
print(f"{'':22s} {'policy':>9s} {'plan':>9s} {'improvement':>12s}")
print(
    f"{'return on the model':22s} {stats['policy_return'].mean():9.1f} "
    f"{stats['plan_return'].mean():9.1f} {model_improvement:12.1f}"
)
print(
    f"{'return on true system':22s} {policy_true_return.mean():9.1f} "
    f"{plan_true_return.mean():9.1f} {true_improvement:12.1f}"
)

# %% [markdown]
# In M-DeMoRL the score also has SAC's soft value as the terminal term,
# $C = \sum_h \gamma^h r_h + \gamma^H V(x_H)$ with
# $V(x) = \mathbb{E}_{a \sim \pi}[\min_i Q_i(x, a) - \alpha_{SAC} \log \pi(a|x)]$.
# `SoftStateValue.from_sac_loss` reads it from TorchRL's `SACLoss` (critics untrained here,
# so only the wiring is shown):

# %%
sac_loss, _ = make_sac_loss(actor, qvalue)
planner_v = DMDMPCPlanner(
    env=model_env,
    policy=actor,
    value=SoftStateValue.from_sac_loss(sac_loss),
    shift="policy",
    alpha=1.0,
    horizon=15,
    num_candidates=100,
    proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)),
)
_, stats_v = planner_v.plan_rollout(starts, return_stats=True)
print("with terminal value: mean improvement", stats_v["improvement"].mean().item())

# %% [markdown]
# ### Closing the loop on the real pendulum
#
# Finally the learned model drives online DMD-MPC on the real `Pendulum-v1`, with the
# classical warm-start shift of notebook 01 and the same budget.

# %%
online = DMDMPCPlanner(
    env=model_env,
    horizon=20,
    alpha=1.0,
    shift="previous",
    num_candidates=100,
    proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)),
)
real.set_seed(0)
episode = TransformedEnv(real, online.make_tensordict_primer()).rollout(200, online)
online_return = episode["next", "reward"].sum().item()
real.set_seed(0)
zero_return = real.rollout(200, lambda td: td.set("action", torch.zeros(1)))["next", "reward"]
zero_return = zero_return.sum().item()
print(f"real episode return, DMD-MPC on the learned model: {online_return:.1f}")
print(f"real episode return, zero torque:                  {zero_return:.1f}")

# %% [markdown]
# ## 5. Choosing `action_std` and `alpha` by the true gain
#
# The two knobs of the DMD step: `action_std` ($\sigma$, how far candidates stray from the
# prior $\tilde\mu$) and `alpha` (how far the mean moves towards their weighted average).
# Judge them where it counts, in the real system: `measure_planner_gain` plans one round
# from given start states and replays both the plan and the policy in the real simulator
# (`SimulatorReplay` sets gymnasium's `Pendulum-v1` to each start state), returning the
# mean **true gain** (plan's $H$-step discounted return minus the policy's) beside the gain
# the model predicted. The prior here is a hand-written PD controller towards upright
# (decent near the top, useless below), so that there is something to lose by straying
# too far from it. 200 start states from the real data, $H = 20$, $M = 100$, the default
# `never_worse=True` (the kept data falls back to the policy's rollout wherever the plan
# scores lower on the model: `true_data_gain`).


# %%
def pd_controller(observation):
    theta = torch.atan2(observation[..., 1], observation[..., 0])
    return (-(2.0 * theta + 0.5 * observation[..., 2])).clamp(-2.0, 2.0).unsqueeze(-1)


pd_policy = TensorDictModule(pd_controller, in_keys=["observation"], out_keys=["action"])
sweep_starts = data["observation"][torch.randperm(data.shape[0], generator=gen)[:200]]
replay = SimulatorReplay("Pendulum-v1", gamma=0.99)


def sweep_planner(*, action_std, **kwargs):
    # the sampling std and the noise's generator are the proposal's
    generator = torch.Generator().manual_seed(0)
    proposal = GaussianProposal(action_std=action_std, generator=generator)
    settings = dict(env=model_env, policy=pd_policy, shift="policy", horizon=20, proposal=proposal)
    settings.update(kwargs)
    return DMDMPCPlanner(num_candidates=100, **settings)


stds, alphas = (0.3, 1.0, 3.0), (0.1, 0.25, 0.5, 1.0)
sweep = {}
for std in stds:
    for alpha in alphas:
        _, sweep[std, alpha] = measure_planner_gain(
            sweep_planner(action_std=std, alpha=alpha), sweep_starts, replay
        )
print(
    f"{'std':>4s} {'alpha':>5s} {'true gain':>9s} {'+- s.e.':>7s} {'predicted':>9s} {'data gain':>9s}"
)
for (std, alpha), summary in sweep.items():
    print(
        f"{std:4.1f} {alpha:5.2f} {summary['mean_true_gain']:9.2f} "
        f"{summary['stderr_true_gain']:7.2f} {summary['mean_predicted_gain']:9.2f} "
        f"{summary['mean_true_data_gain']:9.2f}"
    )

fig, ax = plt.subplots(figsize=(7, 3.6))
for std, color in zip(stds, ("tab:blue", "tab:orange", "tab:green")):
    true_gain = [sweep[std, a]["mean_true_gain"] for a in alphas]
    stderr = [sweep[std, a]["stderr_true_gain"] for a in alphas]
    ax.errorbar(alphas, true_gain, yerr=stderr, marker="o", color=color, label=f"std {std}: true")
    predicted = [sweep[std, a]["mean_predicted_gain"] for a in alphas]
    ax.plot(alphas, predicted, "--", color=color, alpha=0.6, label=f"std {std}: predicted")
ax.axhline(0.0, color="k", lw=0.6)
ax.set_xlabel(r"DMD step size $\alpha$")
ax.set_ylabel("gain over the PD policy")
ax.set_title("one planning round on the learned model, judged in the real Pendulum-v1")
ax.legend(fontsize=8, ncol=2)
fig.tight_layout()
plt.show()
best_std, best_alpha = max(sweep, key=lambda key: sweep[key]["mean_true_gain"])
print(f"largest true gain: action_std={best_std}, alpha={best_alpha}")

# %% [markdown]
# How to read it. At the two smaller $\sigma$ the true gain grows with `alpha`: one round
# from a fixed prior, on a model accurate enough over 20 steps that following the elites
# all the way pays, and the predicted gain tracks the true one. At $\sigma = 3$ (beyond the
# torque limit of 2) most candidates are clipped to bang-bang sequences far from the prior,
# and the plans do little better than the PD controller, or worse: a large $\sigma$ is not
# free. The last column is the true gain of the data actually kept: `never_worse` drops the
# plans that score below the policy on the model, and with them most of the losers, which
# is why it grows with $\sigma$ even where the plans themselves do not gain.
#
# A rule of thumb: start from the default, a quarter of the action range (1.0 here), sweep
# $\sigma$ by factors of 3 and keep the largest *true* gain (`measure_planner_gain`, or the
# collector's `true_gain=` during training, notebook 03). Read `alpha` with the outer loop in
# mind: one round rewards `alpha = 1`, but the data of $\mathcal{D}_{MPC}$ should stay close
# enough to the policy for SAC to learn from it, and the model is young early in training,
# so the `demorl` preset uses `alpha = 0.5`.
#
# `optim_steps` (`DMDIterations(steps=K)`) at the chosen $\sigma$: more DMD iterations per
# round, each re-centred on
# the new mean ($M \times H \times K$ model steps):

# %%
optim_gain = {}
for optim_steps in (1, 2, 4):
    planner_k = sweep_planner(
        action_std=best_std, alpha=0.5, iterations=DMDIterations(steps=optim_steps)
    )
    _, optim_gain[optim_steps] = measure_planner_gain(planner_k, sweep_starts, replay)
    print(
        f"optim_steps={optim_steps}: true gain {optim_gain[optim_steps]['mean_true_gain']:.2f}, "
        f"predicted {optim_gain[optim_steps]['mean_predicted_gain']:.2f}"
    )

# %% [markdown]
# With `alpha = 0.5`, $K$ steps move the mean $1 - 0.5^K$ of the way to a fixed target, so
# more steps act like a larger step size, refined on the way; they cost $K$ times the model
# evaluations. (`optim_steps=1` repeats one setting of the sweep; its gain differs from the
# table's by the noise of a round: each round draws new elite members and candidates.)
#
# ## 6. A terminating task: InvertedPendulum-v5
#
# Pendulum never ends. On tasks that do, the model must say when a trajectory ends:
# `WorldModel(termination_fn="InvertedPendulum-v5")` applies gymnasium's own rule (the
# pole's angle beyond 0.2 rad) to the predicted next observation, `EnsembleModelEnv` writes
# it to `("next", "terminated")`, and the planner masks every reward after the first
# predicted `done` and marks the transitions that still count with `"valid"` (what
# `ModelRolloutCollector` pushes to $\mathcal{D}_{MPC}$). The reward is 1 per step alive, so
# with `gamma=1` a score is the number of steps the pole stays up. MuJoCo's observations
# are float64: TorchRL's `DoubleToFloat` makes them float32 for the model.

# %%
balance_env = TransformedEnv(GymEnv("InvertedPendulum-v5"), DoubleToFloat())
balance_data = random_transitions(balance_env, 3000, seed=0)
print(f"episodes in the random data: {int(balance_data['next', 'terminated'].sum())}")
balance_model = WorldModel(
    ProbabilisticEnsemble(4 + 1, 4 + 1, num_members=5, num_elites=3, hidden_features=64),
    observation_dim=4,
    action_dim=1,
    termination_fn="InvertedPendulum-v5",
    generator=torch.Generator().manual_seed(0),
)
balance_fit = WorldModelTrainer(
    balance_model, batch_size=128, max_epochs=20, generator=torch.Generator().manual_seed(0)
).fit(balance_data)
balance_model_env = EnsembleModelEnv.from_env(balance_env, balance_model)
balance_actor, _ = make_sac_modules(4, balance_model_env.action_spec, hidden_sizes=(64, 64))
balance_starts = balance_data["observation"][
    torch.randperm(balance_data.shape[0], generator=gen)[:64]
]


def balance_planner(alpha):
    return DMDMPCPlanner(
        env=balance_model_env,
        policy=balance_actor,  # untrained: it lets the pole fall within a few steps
        shift="policy",
        alpha=alpha,
        horizon=20,
        num_candidates=100,
        gamma=1.0,
        # keep every optimised sequence (no fallback to the policy's rollout), so that
        # `plan` is what `plan_controller` replays in the simulator below
        never_worse=False,
        proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)),
    )


balance_start_td = TensorDict({"observation": balance_starts}, [64])
dmd_planner = balance_planner(alpha=1.0)
plan, plan_stats = dmd_planner.plan_rollout(balance_start_td, return_stats=True)
policy_rollout = balance_planner(alpha=0.0).plan_rollout(balance_start_td)  # alpha=0: the policy
# the same actions in the real simulator, from the same states: the plan as the planner
# executes it, the policy closed loop; `steps` counts up to and including the terminating one
balance_replay = SimulatorReplay("InvertedPendulum-v5", gamma=1.0)
true_steps = {
    who: balance_replay.returns(balance_starts, controller, horizon=20)[1]
    for who, controller in (
        ("policy", dmd_planner.policy_controller()),
        ("plan", dmd_planner.plan_controller(plan_stats)),
    )
}
model_steps = {"policy": policy_rollout["valid"].sum(-1), "plan": plan["valid"].sum(-1)}
print(f"{'steps up (of 20)':18s} {'on the model':>12s} {'in the simulator':>16s}")
for who in ("policy", "plan"):
    print(
        f"{who:18s} {model_steps[who].float().mean():12.1f} {true_steps[who].float().mean():16.1f}"
    )

fig, ax = plt.subplots(figsize=(7, 3.2))
h = torch.arange(1, 21)
for who, color in (("policy", "tab:blue"), ("plan", "tab:orange")):
    alive_model = (model_steps[who][:, None] >= h).float().mean(0)
    alive_true = (true_steps[who][:, None] >= h).float().mean(0)
    ax.plot(h, alive_model, "--", color=color, label=f"{who}: model (valid)")
    ax.plot(h, alive_true, "-", color=color, label=f"{who}: real simulator")
ax.set_xlabel("step h")
ax.set_ylabel("share of start states still up")
ax.set_title("InvertedPendulum-v5: predicted vs real termination, 64 start states")
ax.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# The dashed lines are the model's `valid` masks, the solid ones what the simulator does
# with the same actions from the same states. Where they agree, the termination function
# and the model together predict when the pole falls, and the plan's extra steps up are
# real; the transitions after a predicted fall never reach $\mathcal{D}_{MPC}$.

# %%
print(f"notebook ran in {time.perf_counter() - NOTEBOOK_START:.1f} s")

# %% [markdown]
# ## Checks

# %%
assert holdout_mse < 0.05 and test_mse < 0.05, (holdout_mse, test_mse)
assert spread_out > 2 * spread_in, "the elites should disagree more off the data"
assert model_improvement >= 0, f"the planner should not lose to the policy: {model_improvement}"
assert true_improvement > 0, f"the planned improvement should carry over: {true_improvement}"
assert online_return > zero_return + 500, (online_return, zero_return)
assert sweep[best_std, best_alpha]["mean_true_gain"] > 0, "some setting should gain for real"
mean_gain_at = {std: sum(sweep[std, a]["mean_true_gain"] for a in alphas) / 4 for std in stds}
assert mean_gain_at[3.0] < mean_gain_at[1.0], (
    f"a std beyond the torque limit should lose: {mean_gain_at}"
)
assert (plan["valid"].sum(-1) < 20).any(), "some imagined trajectories should terminate"
assert true_steps["plan"].float().mean() > true_steps["policy"].float().mean(), true_steps
