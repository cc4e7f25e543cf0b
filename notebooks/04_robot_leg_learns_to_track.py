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
# # A robot leg learns to track
#
# The paper's hardware experiment (Mishra et al., ICRA 2022) trains a torque-controlled
# two-link quadruped leg, its hip fixed on a bench, to move its foot along a fixed
# semi-ellipse. This notebook runs the simulated counterpart, `torchrl_demorl/Leg2R-v1`
# (MuJoCo), in four steps:
#
# 1. the task: what the policy observes, what it commands, what it is rewarded for;
# 2. the reference: a joint PD controller on the path's inverse kinematics;
# 3. a learned policy: SAC on the leg, in a loop short enough to copy;
# 4. the robot link: the same leg behind a UDP link, as a real robot would be.
#
# The training budget is a tutorial's: SAC tracks after ~8,000 interactions (a few minutes
# on one core); with the environment variable `CI` set it runs a few hundred, which only
# exercises the code.

# %%
import os
import time

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

import torchrl_demorl.robots  # noqa: F401  (registers the robot tasks with gymnasium)
from torchrl_demorl.data import TRANSITION_KEYS, make_transition_buffer
from torchrl_demorl.evaluation import SeededEvaluator
from torchrl_demorl.objectives import (
    SACUpdate,
    make_sac_loss,
    make_sac_modules,
    make_sac_optimizers,
)
from torchrl_demorl.robots import LEG2R_LINK_V1_ID, LEG2R_V1_ID, LEG2R_V1_KWARGS
from torchrl_demorl.robots.leg2r import LEG2R_OBS_LAYOUT, LEG2R_TRACKING_LAYOUT
from torchrl_demorl.robots.link import link_task_kwargs, start_server_process

torch.set_num_threads(1)  # small networks: one thread is fastest
NOTEBOOK_START = time.perf_counter()
ON_CI = bool(os.environ.get("CI"))  # CI: a few hundred interactions, no tracking

# %% [markdown]
# ## 1. The task: `torchrl_demorl/Leg2R-v1`
#
# `import torchrl_demorl.robots` registers it with gymnasium (class `Leg2REnv`, keyword
# arguments frozen in `LEG2R_V1_KWARGS`). The 500 Hz MuJoCo torque loop runs underneath a
# **100 Hz policy** (`control_substeps=5`: each action is held for five 2 ms steps); an
# action in $[-1, 1]^2$ is the (hip, knee) torque in units of **1 N·m** (`max_torque`). The
# desired foot path is a semi-ellipse (6 cm x 4 cm, period 0.5 s): a swing that lifts the
# foot, then a flat stance. The reward is the paper's
#
# $$ r = 0.8\, e^{-|p - p_d|^2} + 0.2\, e^{-|v - v_d|^2}, $$
#
# with the foot position $p$ in units of **3 cm** and its velocity in units of 0.3 m/s
# (`position_scale`, `velocity_scale`): a 3 cm error still earns $0.8 e^{-1}$, where the
# first version's 1 cm unit gave a learner nothing to follow (`benchmarks/leg2r_design.py`
# has the reasons and the runs). An episode is 1,000 interactions (10 s, 20 gait periods);
# the leg hangs from the bench, so it never terminates, only truncates.
#
# The observation is the 12 entries of `LEG2R_OBS_LAYOUT` (SI units), then the 6 of
# `LEG2R_TRACKING_LAYOUT`: the tracking error $p_d - p$, $v_d - v$ in the reward's units
# (what a network would otherwise have to form from inputs 100x smaller) and the gait
# phase.

# %%
env = gym.make(LEG2R_V1_ID)
leg = env.unwrapped  # the Leg2REnv under gymnasium's TimeLimit
print("LEG2R_V1_KWARGS:", LEG2R_V1_KWARGS)
print(f"policy rate {leg.control_rate:.0f} Hz, {leg.control_substeps} MuJoCo steps of 2 ms each")
print("action:", env.action_space, f"x {leg.max_torque} N·m")
obs, info = env.reset(seed=0)
print(f"{'index':>5s}  {'entry':14s} {'at reset':>9s}")
for i, name in enumerate(LEG2R_OBS_LAYOUT + LEG2R_TRACKING_LAYOUT):
    print(f"{i:5d}  {name:14s} {obs[i]:9.4f}")

# %% [markdown]
# ## 2. The reference: a joint PD controller
#
# `pd_action(obs)` computes the joint angles and velocities that put the foot on the
# desired point (inverse kinematics of `obs[8:12]`) and applies
# $\tau = k_p (q_d - q) + k_d (\dot q_d - \dot q)$, clipped to the 1 N·m range. Its gains
# `pd_gains` depend on the policy rate: a PD with held torques turns unstable at high
# gains as the rate falls. It knows the leg's kinematics and the path; the learner below
# knows neither. One episode, the foot path against the desired ellipse and the foot
# error step by step (`info["tracking_error"]`, m):


# %%
def play(policy, *, seed=0):
    """One whole episode of ``policy(obs) -> action`` (numpy); observations and foot errors."""
    obs, _ = env.reset(seed=seed)
    observations, errors, total = [obs], [], 0.0
    truncated = terminated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        observations.append(obs)
        errors.append(info["tracking_error"])
        total += reward
    return np.array(observations), np.array(errors), total


def plot_foot_path(ax, observations, title):
    """Foot (obs[4:6]) against the desired path (obs[8:10]), in cm."""
    ax.plot(*observations[:, 8:10].T * 100, "--", color="tab:green", lw=2, label="desired")
    ax.plot(*observations[:, 4:6].T * 100, color="tab:blue", lw=0.8, alpha=0.8, label="foot")
    ax.set(xlabel="x (cm)", ylabel="z (cm)", title=title, aspect="equal")
    ax.legend(loc="lower right")


print("PD gains (kp N·m/rad, kd N·m·s/rad):", leg.pd_gains)
pd_obs, pd_errors, pd_return = play(leg.pd_action)
print(
    f"PD, one episode: return {pd_return:.1f} of at most {len(pd_errors)}, "
    f"mean foot error {100 * pd_errors.mean():.2f} cm"
)

fig, (ax_path, ax_err) = plt.subplots(1, 2, figsize=(10, 3.8), width_ratios=[1, 1.6])
plot_foot_path(ax_path, pd_obs, "PD controller")
seconds = np.arange(1, len(pd_errors) + 1) / leg.control_rate
ax_err.plot(seconds, 100 * pd_errors, lw=0.8)
ax_err.set(xlabel="time (s)", ylabel="foot error (cm)", title="PD controller, one episode")
ax_err.grid(alpha=0.3)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 3. A learned policy: SAC on the leg
#
# The recipe `python recipes/demorl.py task=leg2r preset=sac` trains SAC on this task
# (with `preset=demorl`, M-DeMoRL: notebook 03 shows the model half). Below is its core,
# assembled from the same parts: TorchRL's `GymEnv` and `Collector`, the library's SAC
# (`make_sac_modules`: a tanh-Gaussian actor and a critic of 256 x 256; `make_sac_loss`:
# TorchRL's `SACLoss` with two critics and a learned entropy coefficient;
# `make_sac_optimizers` and `SACUpdate`: one gradient step and the target networks' soft
# update), the recipe's leg settings: 1,000 uniform random interactions first, then **2 SAC
# updates per interaction** on batches of 256 (`recipes/config/preset_task/sac/leg2r.yaml`).
#
# Evaluation: `SeededEvaluator` plays the deterministic policy (the actor's mean) on the
# same fixed episodes every time (reset seeds `seed + i`), in lockstep, and with
# `info_keys=["tracking_error"]` returns each episode's mean foot error beside its return.

# %%
BUDGET = dict(
    total_steps=400 if ON_CI else 8000,  # interactions with the leg
    random_steps=200 if ON_CI else 1000,
    frames_per_batch=100 if ON_CI else 250,
    utd_ratio=2,  # SAC updates per interaction
    batch_size=256,
    eval_every=200 if ON_CI else 1000,
    eval_episodes=3 if ON_CI else 10,
)
SEED = 0
print(BUDGET)

# %%
torch.manual_seed(SEED)
train_env = TransformedEnv(GymEnv(LEG2R_V1_ID), DoubleToFloat())
train_env.set_seed(SEED)
obs_dim = train_env.observation_spec["observation"].shape[-1]
actor, qvalue = make_sac_modules(obs_dim, train_env.action_spec, hidden_sizes=(256, 256))
loss, target_update = make_sac_loss(actor, qvalue, gamma=0.99, polyak=0.995)
sac_update = SACUpdate(loss, target_update, make_sac_optimizers(loss, lr=3e-4))
buffer = make_transition_buffer(BUDGET["total_steps"], batch_size=BUDGET["batch_size"])
evaluator = SeededEvaluator(
    LEG2R_V1_ID,
    episodes=BUDGET["eval_episodes"],
    max_steps=1000,
    seed=20_000,
    info_keys=["tracking_error"],
)
collector = Collector(
    train_env,
    actor,
    frames_per_batch=BUDGET["frames_per_batch"],
    total_frames=BUDGET["total_steps"],
    init_random_frames=BUDGET["random_steps"],
    auto_register_policy_transforms=False,  # the actor reads the observation alone
)

curve, steps, updates, start = [], 0, 0, time.perf_counter()
for batch in collector:  # frames_per_batch interactions with the leg
    buffer.extend(batch.reshape(-1).select(*TRANSITION_KEYS))
    steps += batch.numel()
    if steps >= BUDGET["random_steps"]:
        for _ in range(BUDGET["utd_ratio"] * batch.numel()):
            sac_update(buffer.sample())
            updates += 1
    if steps % BUDGET["eval_every"] == 0:
        report = evaluator.rollout(actor)
        curve.append((steps, np.mean(report["returns"]), 100 * np.mean(report["tracking_error"])))
        print(
            f"{steps:5d} interactions, {updates:5d} updates: return {curve[-1][1]:6.1f}, "
            f"foot error {curve[-1][2]:5.2f} cm ({time.perf_counter() - start:4.0f} s)"
        )
collector.shutdown()

# %% [markdown]
# ## The learned policy against the PD reference
#
# Both on the evaluator's fixed episodes (mean over the episodes of each one's mean foot
# error), then one episode each, the foot path against the ellipse. The PD controller as a
# policy of the evaluator: a `TensorDictModule` around `pd_action`.

# %%
pd_policy = TensorDictModule(
    lambda o: torch.as_tensor(leg.pd_action(o.numpy())),
    in_keys=["observation"],
    out_keys=["action"],
)
final = {"PD": evaluator.rollout(pd_policy), "SAC": evaluator.rollout(actor)}
print(f"{'':4s} {'return':>7s} {'foot error (cm)':>16s}   ({BUDGET['eval_episodes']} episodes)")
for name, report in final.items():
    error = 100 * np.mean(report["tracking_error"])
    print(f"{name:4s} {np.mean(report['returns']):7.1f} {error:16.2f}")


@torch.no_grad()
def sac_action(obs):
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # the actor's mean
        td = actor(TensorDict({"observation": torch.as_tensor(obs)}, []))
    return td["action"].numpy()


sac_obs, sac_errors, sac_return = play(sac_action)
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), width_ratios=[1, 1, 1.3])
plot_foot_path(axes[0], pd_obs, f"PD: {100 * pd_errors.mean():.2f} cm")
plot_foot_path(axes[1], sac_obs, f"SAC: {100 * sac_errors.mean():.2f} cm")
evals, _, eval_errors = zip(*curve)
axes[2].plot(evals, eval_errors, marker="o", label="SAC")
axes[2].axhline(100 * np.mean(final["PD"]["tracking_error"]), color="k", ls="--", label="PD")
axes[2].axvline(BUDGET["random_steps"], color="grey", lw=0.8, ls=":", label="end of random")
axes[2].set(xlabel="interactions", ylabel="mean foot error (cm)", yscale="log")
axes[2].set_title(f"{BUDGET['utd_ratio']} SAC updates per interaction, seed {SEED}")
axes[2].legend()
axes[2].grid(alpha=0.3)
fig.tight_layout()
plt.show()

# %% [markdown]
# The numbers above are this run's. In the recipe's diagnostic runs of the same settings
# (`benchmarks/leg2r_design.py`, seeds 100 and 101) SAC tracked at 0.34 and 0.47 cm after
# 8,000 interactions, against the PD's 0.22 cm, without knowing the leg's kinematics or the
# path. With `CI` set it has had a few hundred updates and does not track (its foot error
# stays near the untrained policy's ~10 cm): the numbers then only show that the loop runs.
# For more seeds, the model-based presets and the comparison: `python benchmarks/leg2r.py
# compare`.
#
# ## 4. The robot link
#
# On hardware the leg is not a Python object: a motor controller runs the torque loop and
# talks to the learner over a network. `torchrl_demorl.robots.link` is that link: a
# versioned UDP packet format, and `Leg2RRobotServer`, a reference robot server (the
# simulated leg in real time at 500 Hz, with a watchdog, torque and joint-limit clamps,
# e-stop and a reset routine; a template for a real motor driver). Run it on its own with
# `python -m torchrl_demorl.robots.link.server --port 5600`; here `start_server_process`
# starts one on 127.0.0.1 in a subprocess. On the learner's side, `RobotLinkEnv` is a
# gymnasium env whose every step is a round trip to the robot (`torchrl_demorl/Leg2RLink-v1`:
# this task behind the link, the server's 500 Hz torque loop holding each command for 5
# ticks, the same 18 observations), so TorchRL's `GymEnv` wraps it as any other env and the
# actor trained above drives the robot unchanged. The PD reference and the SAC actor, one
# reset and 200 steps each through the link:

# %%
# the server runs this task's model (`link_task_kwargs("v1")`: Leg2R-v1, its watchdog and
# staleness bound); the watchdog and timeouts are loosened for a busy machine, and the server
# stops by itself if this notebook dies before stopping it
server_kwargs = {**link_task_kwargs("v1"), "watchdog": 0.1, "max_age": 0.5}
server = start_server_process(
    **server_kwargs, idle_exit=30.0, max_duration=300.0, ready_timeout=300.0
)
link_rollouts = {}
try:
    link_env = GymEnv(
        LEG2R_LINK_V1_ID,
        port=server.port,
        max_age=0.5,
        timeout=5.0,
        reset_timeout=30.0,
        max_episode_steps=1000,
    )
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for name, policy in (("PD", pd_policy), ("SAC", actor)):
            # reset (the robot's reset routine), then 200 steps at the policy's 100 Hz
            link_rollouts[name] = link_env.rollout(200, policy).to(torch.float32)
    latency = link_env._env.unwrapped.latency_stats()  # the RobotLinkEnv under GymEnv
    link_env.close()  # latches the robot's e-stop
finally:
    robot_counters = server.stop()

link_errors = {}  # cm, over the last 100 steps: the first ones carry the reset's transient
for name, rollout in link_rollouts.items():
    link_obs = rollout["next", "observation"].numpy()
    foot_error = np.linalg.norm(link_obs[:, 4:6] - link_obs[:, 8:10], axis=-1)
    link_errors[name] = 100 * foot_error[100:].mean()
    print(f"{name}, {len(link_obs)} steps through the link: foot error {link_errors[name]:.2f} cm")
print("round trips:", {k: v if isinstance(v, dict) else round(v, 2) for k, v in latency.items()})
shown = ("ticks", "overruns", "late_commands", "watchdog_trips", "accepted", "stale", "resets")
print("robot counters:", {k: robot_counters[k] for k in shown})
print(f"notebook ran in {time.perf_counter() - NOTEBOOK_START:.1f} s")

# %% [markdown]
# ## Checks
#
# What holds at any budget: the PD tracks, the loop ran its budget, every link step was
# a round trip the robot acknowledged.

# %%
assert obs.shape == (len(LEG2R_OBS_LAYOUT) + len(LEG2R_TRACKING_LAYOUT),)
assert 100 * np.mean(final["PD"]["tracking_error"]) < 0.5, "the PD reference should track"
assert steps == BUDGET["total_steps"]
# updates start after the batch that completes the random interactions
assert updates == BUDGET["utd_ratio"] * (
    steps - BUDGET["random_steps"] + BUDGET["frames_per_batch"]
)
assert all(r["next", "observation"].shape == (200, 18) for r in link_rollouts.values())
assert latency["count"] == 400  # every link step a round trip the robot answered
assert link_errors["PD"] < 1.0, "the PD reference should track through the link"
if not ON_CI:
    assert curve[-1][2] < 1.5, f"SAC should track at the full budget: {curve[-1][2]:.2f} cm"
