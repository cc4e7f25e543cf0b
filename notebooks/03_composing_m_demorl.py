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
# # Composing M-DeMoRL from its parts, in a plain TorchRL loop
#
# Notebooks 01 and 02 looked at the planner and the world model one at a time. This one
# assembles the whole algorithm (Mishra et al., ICRA 2022, Algorithm 1) from the library's
# parts and TorchRL's own, in a loop short enough to copy, without the Hydra recipe:
#
# ```
# initialise SAC (pi_theta, Q), the model f_phi, the buffers D_ENV and D_MPC
# for every batch of real steps:
#     act with pi_theta in the real env, push the transitions to D_ENV          (Collector)
#     every `model_every` steps:
#         fit f_phi on D_ENV                                            (WorldModelTrainer)
#         sample start states x_{t,0} from D_ENV; DMD-MPC on the model:
#             shift mu~ = pi_theta along its model rollout, sample M sequences around it,
#             score them with rewards + gamma^H V(x_H), mu = (1-alpha) mu~ + alpha g
#         roll mu out on the model, push it to D_MPC        (DMDMPCPlanner + ModelRolloutCollector)
#     SAC updates on batches mixing D_ENV and D_MPC                 (MixedReplayBuffer, SACLoss)
# ```
#
# The same loop without the model half is plain SAC. Both run below from the **same seed
# and the same initial weights**, at the same budget of real steps and updates, on
# `Pendulum-v1`. Besides the learning curves, each planning round reports the planner's
# **true gain**: from 32 of its start states, the planned actions and the policy's own are
# replayed in the real simulator, and the difference of what they earn is what the planner
# really added (its score on the model can flatter it).
#
# The budget is a tutorial's (minutes on a laptop CPU, less when the environment variable
# `CI` is set), not a benchmark's: `benchmarks/learning.py` and the README's tables are the
# place for claims about which algorithm learns faster.

# %%
import copy
import os
import time

import matplotlib.pyplot as plt
import torch
from torchrl.collectors import Collector
from torchrl.envs import GymEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import TRANSITION_KEYS, MixedReplayBuffer, make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.evaluation import SimulatorReplay
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import DMDMPCPlannerConfig

torch.set_num_threads(1)  # small networks: one thread is fastest
NOTEBOOK_START = time.perf_counter()
ON_CI = bool(os.environ.get("CI"))

# %% [markdown]
# ## The budget
#
# `total_steps` real steps: the first `random_steps` with uniform random actions, then
# SAC's actor. Every `model_every` steps the model is refitted and one planning round
# fills $\mathcal{D}_{MPC}$; `updates_per_step` SAC updates follow each real step, and the
# deterministic policy is evaluated on 3 episodes every `eval_every` steps. The planner's
# settings are those of the `demorl` preset (`recipes/config/preset/demorl.yaml`), with
# fewer start states, smaller networks and `action_std` at Pendulum's default (a quarter of
# the torque range, the value notebook 02's sweep picks by true gain).

# %%
BUDGET = dict(
    total_steps=600 if ON_CI else 1200,
    random_steps=200,
    frames_per_batch=50,
    model_every=250,
    eval_every=200,
    lr=1e-3,  # SAC's Adam step (both runs): larger than the recipe's 3e-4 for a short budget
    updates_per_step=5,
    batch_size=256,
    start_states=200,
    horizon=[1, 4, 3, 10],  # MBPO-style schedule over epochs: 3 steps at first, 10 by epoch 4
    real_ratio=0.05,  # MBPO's share of real transitions in SAC's batches
)
SEED = 0
print(BUDGET)


# %% [markdown]
# ## The parts
#
# SAC's actor and critic come from `make_sac_modules` (TorchRL's `ProbabilisticActor`
# with a `TanhNormal` and a `ValueOperator`). They are created **once**: each run starts
# from a deep copy, so SAC and M-DeMoRL start from identical weights.


# %%
def make_env(seed):
    env = GymEnv("Pendulum-v1")
    env.set_seed(seed)
    return env


torch.manual_seed(SEED)
proto_env = make_env(SEED)
obs_dim = proto_env.observation_spec["observation"].shape[-1]
act_dim = proto_env.action_spec.shape[-1]
initial_actor, initial_qvalue = make_sac_modules(
    obs_dim, proto_env.action_spec, hidden_sizes=(64, 64)
)


def make_model_half(env, actor, loss, real_buffer):
    """World model, trainer, model env, planner, imagined-data collector and ``D_MPC``."""
    ensemble = ProbabilisticEnsemble(
        obs_dim + act_dim, obs_dim + 1, num_members=5, num_elites=3, hidden_features=64
    )
    # f_phi predicts [delta observation, reward]; Pendulum never terminates, a task that
    # does gets its known termination function by name (see notebook 02)
    world_model = WorldModel(
        ensemble, observation_dim=obs_dim, action_dim=act_dim, termination_fn="Pendulum-v1"
    )
    # capped in epochs, not seconds, so that the run is the same on any machine
    trainer = WorldModelTrainer(world_model, lr=3e-3, max_epochs=8)
    model_env = EnsembleModelEnv.from_env(env, world_model)
    # the `demorl` preset's planner block (plain values, as in recipes/config/preset/demorl.yaml),
    # chosen on benchmarks/planner_gain.py's diagnostic
    planner_config = DMDMPCPlannerConfig(
        alpha=1.0,  # the full DMD step
        iterations={"steps": 5},  # five DMD iterations per round
        num_candidates=100,
        # a quarter of the torque range (the preset's rule, 0.5 on [-1, 1])
        proposal={"name": "gaussian", "action_std": 1.0},
        # the policy's mean as the shift: less noise in the comparison
        shift={"name": "policy", "sample": False},
    )
    planner = planner_config.make(
        model_env,
        actor,  # the shift: mu~_{t,h} = pi_theta(x_{t,h}) along the model rollout
        SoftStateValue.from_sac_loss(loss),  # terminal term gamma^H V(x_H)
        horizon=3,  # set by the collector's schedule every round
    )
    rollout_collector = ModelRolloutCollector(
        model_env,
        real_buffer,
        planner=planner,
        num_start_states=BUDGET["start_states"],
        horizon=BUDGET["horizon"],
        true_gain=SimulatorReplay("Pendulum-v1", gamma=planner.gamma),
        true_gain_states=32,
    )
    # D_MPC keeps the last 5 rounds (start states x the longest horizon each), as MBPO does
    imagined_buffer = make_transition_buffer(5 * BUDGET["start_states"] * BUDGET["horizon"][3])
    return trainer, rollout_collector, imagined_buffer


@torch.no_grad()
def evaluate(env, actor, episodes=3):
    """Mean return of the deterministic policy over full 200-step episodes."""
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        returns = [env.rollout(200, actor)["next", "reward"].sum().item() for _ in range(episodes)]
    return sum(returns) / episodes


# %% [markdown]
# ## The loop
#
# `train(with_model)` is Algorithm 1; with `with_model=False` the model half is skipped and
# SAC trains on $\mathcal{D}_{ENV}$ alone. TorchRL's `Collector` steps the real env
# (`init_random_frames`: the random warm-up); `SoftUpdate` (from `make_sac_loss`) moves
# the target critics after each update.


# %%
def train(with_model):
    torch.manual_seed(SEED)
    env, eval_env = make_env(SEED), make_env(SEED + 1000)
    actor, qvalue = copy.deepcopy(initial_actor), copy.deepcopy(initial_qvalue)
    loss, target_update = make_sac_loss(actor, qvalue)
    trained = [
        *loss.actor_network_params.values(True, True),
        *loss.qvalue_network_params.values(True, True),
        loss.log_alpha,
    ]
    optimizer = torch.optim.Adam(trained, lr=BUDGET["lr"])
    real_buffer = make_transition_buffer(BUDGET["total_steps"])  # D_ENV
    model_half = make_model_half(env, actor, loss, real_buffer) if with_model else None
    imagined_buffer = model_half[2] if with_model else None  # D_MPC
    sac_batches = MixedReplayBuffer(
        real_buffer,
        imagined_buffer,
        real_ratio=BUDGET["real_ratio"],
        batch_size=BUDGET["batch_size"],
    )
    collector = Collector(
        env,
        actor,
        frames_per_batch=BUDGET["frames_per_batch"],
        total_frames=BUDGET["total_steps"],
        init_random_frames=BUDGET["random_steps"],
        auto_register_policy_transforms=False,  # the actor needs no env transform
    )
    seconds = dict.fromkeys(("real env", "model fit", "planning", "SAC updates", "eval"), 0.0)
    tick = time.perf_counter()
    curve, rounds, steps = [(0, evaluate(eval_env, actor))], [], 0
    for real_batch in collector:
        seconds["real env"] += time.perf_counter() - tick
        real_buffer.extend(real_batch.reshape(-1).select(*TRANSITION_KEYS))  # D_ENV
        steps += real_batch.numel()
        if steps < BUDGET["random_steps"]:
            tick = time.perf_counter()
            continue
        if with_model and steps % BUDGET["model_every"] == 0:
            trainer, rollout_collector, _ = model_half
            t0 = time.perf_counter()
            fit = trainer.fit(real_buffer)  # f_phi on all of D_ENV
            t1 = time.perf_counter()
            rollout_collector.set_epoch(steps // BUDGET["model_every"])  # horizon schedule
            imagined_buffer.extend(rollout_collector.next_batch())  # DMD-MPC -> D_MPC
            seconds["model fit"] += t1 - t0
            seconds["planning"] += time.perf_counter() - t1
            rounds.append(
                dict(
                    steps=steps, model_mse=fit["elite_holdout_mse"], **rollout_collector.last_stats
                )
            )
        t0 = time.perf_counter()
        for _ in range(BUDGET["updates_per_step"] * real_batch.numel()):
            losses = loss(sac_batches.sample())
            optimizer.zero_grad()
            (losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]).backward()
            optimizer.step()
            target_update.step()
        t1 = time.perf_counter()
        seconds["SAC updates"] += t1 - t0
        if steps % BUDGET["eval_every"] == 0 or steps == BUDGET["total_steps"]:
            curve.append((steps, evaluate(eval_env, actor)))
        seconds["eval"] += time.perf_counter() - t1
        tick = time.perf_counter()
    collector.shutdown()
    return curve, rounds, seconds


demorl_curve, demorl_rounds, demorl_seconds = train(with_model=True)
sac_curve, _, sac_seconds = train(with_model=False)
print(f"{'seconds':12s} {'M-DeMoRL':>9s} {'SAC':>6s}")
for stage in demorl_seconds:
    print(f"{stage:12s} {demorl_seconds[stage]:9.1f} {sac_seconds[stage]:6.1f}")

# %% [markdown]
# ## Learning curves

# %%
print(f"{'env steps':>9s} {'M-DeMoRL':>9s} {'SAC':>9s}")
for (step, demorl_return), (_, sac_return) in zip(demorl_curve, sac_curve):
    print(f"{step:9d} {demorl_return:9.1f} {sac_return:9.1f}")

fig, ax = plt.subplots(figsize=(7, 3.8))
ax.plot(*zip(*demorl_curve), marker="o", label="M-DeMoRL (DMD-MPC data + SAC)")
ax.plot(*zip(*sac_curve), marker="s", label="SAC (real data only)")
ax.axvline(BUDGET["random_steps"], color="grey", lw=0.8, ls=":", label="end of random steps")
ax.set_xlabel("real env steps")
ax.set_ylabel("eval return (3 episodes)")
ax.set_title(f"Pendulum-v1, seed {SEED}, {BUDGET['updates_per_step']} SAC updates per step")
ax.legend(loc="upper left")
ax.grid(alpha=0.3)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The planner's true gain, round by round
#
# Per planning round: the model's fit (holdout MSE of the elites, normalised targets), the
# horizon, the share of start states whose plan scored above the policy's own rollout on
# the model and was kept (`plan_used_fraction`; elsewhere the policy's rollout goes to
# $\mathcal{D}_{MPC}$), the gain the model **predicts**, and the **true gain**: the mean
# over 32 start states of (plan's return - policy's return) over the horizon, both
# replayed in the real `Pendulum-v1` (`SimulatorReplay`). `true_data_gain` counts only the
# plans that were kept: the true gain of what SAC actually trains on.

# %%
print(
    f"{'steps':>5s} {'MSE':>7s} {'H':>3s} {'plan used':>9s} {'predicted':>9s} "
    f"{'true gain':>9s} {'true data gain':>14s}"
)
for r in demorl_rounds:
    print(
        f"{r['steps']:5d} {r['model_mse']:7.4f} {r['horizon']:3d} {r['plan_used_fraction']:9.2f} "
        f"{r['predicted_gain']:9.2f} {r['true_gain']:9.2f} {r['true_data_gain']:14.2f}"
    )

fig, ax = plt.subplots(figsize=(7, 3.2))
round_steps = [r["steps"] for r in demorl_rounds]
ax.plot(round_steps, [r["predicted_gain"] for r in demorl_rounds], "o--", label="predicted")
ax.plot(round_steps, [r["true_gain"] for r in demorl_rounds], "s-", label="true (simulator)")
ax.plot(round_steps, [r["true_data_gain"] for r in demorl_rounds], "^-", label="true, data kept")
ax.axhline(0.0, color="k", lw=0.6)
ax.set_xlabel("real env steps")
ax.set_ylabel("gain over the policy (H-step return)")
ax.set_title("DMD-MPC's gain over SAC's policy per planning round")
ax.legend()
ax.grid(alpha=0.3)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## What the curves show
#
# Read the numbers above rather than this paragraph's expectations: one seed and a
# tutorial budget decide nothing (one evaluation is 3 episodes from random start states,
# and Pendulum's returns swing by hundreds between them). The comparison is nevertheless a
# fair one: same seed, same initial weights, same real steps and the same number of SAC
# updates; what differs is that M-DeMoRL's batches are 95 % imagined transitions from
# DMD-MPC's plans. 1,200 real steps are at the edge of what either learns on Pendulum: in
# the README's runs at 5 updates per step (3 seeds, `benchmarks/results/classic_cpu/`),
# the model-based presets reach -200 at a median of 1,600 steps, SAC on one seed of three.
#
# * The true gain is the planner's contribution in the real system. A positive true gain
#   means the plans pushed into $\mathcal{D}_{MPC}$ earn more than the policy would from
#   the same states; a gain the model predicts but the simulator does not confirm is model
#   error that SAC would learn from.
# * `never_worse` (on by default) keeps the policy's own rollout wherever the plan scores
#   lower on the model, so the predicted data gain is never negative; the true one can
#   still be.
#
# To go further: more seeds and steps (`recipes/demorl.py task=pendulum preset=demorl`,
# `benchmarks/learning.py`), `alpha` and `action_std` (notebook 02 shows how to pick them
# by true gain), and `FeedbackShift` (the preset's `execution: feedback`: plans executed as offsets
# around the policy).


# %%
def mean(values):
    return sum(values) / len(values)


final_demorl, final_sac = demorl_curve[-1][1], sac_curve[-1][1]
print(f"final eval return:      M-DeMoRL {final_demorl:8.1f}, SAC {final_sac:8.1f}")
print(
    f"mean over the evals:    M-DeMoRL {mean([r for _, r in demorl_curve[1:]]):8.1f}, "
    f"SAC {mean([r for _, r in sac_curve[1:]]):8.1f}"
)
gains = [r["true_gain"] for r in demorl_rounds]
print(
    f"true gain: mean {mean(gains):.2f} over {len(gains)} rounds, "
    f"positive in {sum(g > 0 for g in gains)} of them"
)
print(f"notebook ran in {time.perf_counter() - NOTEBOOK_START:.1f} s")

# %% [markdown]
# ## Checks
#
# Only what holds whatever the seed: the loop ran its budget, the initial weights were
# shared, every round kept data no worse than the policy's on the model.

# %%
assert demorl_curve[0][1] == sac_curve[0][1], "both runs must start from the same policy"
assert demorl_curve[-1][0] == sac_curve[-1][0] == BUDGET["total_steps"]
assert len(demorl_rounds) == BUDGET["total_steps"] // BUDGET["model_every"]
assert all(r["improvement"] >= 0 for r in demorl_rounds), "never_worse: improvement >= 0"
