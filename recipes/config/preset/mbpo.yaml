# MBPO (Janner et al. 2019): the inner loop rolls the policy itself out on the model.
# Base values: those every task shares in jannerm/mbpo examples/config/*/0.py (model_train_freq
# 250, model_retain_epochs 1, rollout_batch_size 100e3, real_ratio 0.05, n_train_repeat 20);
# per-task values (rollout_schedule, n_train_repeat, ...) in preset_task/mbpo/<task>.yaml.
name: mbpo
inner_loop: policy       # policy rollouts on the model; the planner block is not read
planner: null
horizon: 1               # rollout_schedule [epoch_a, epoch_b, length_a, length_b]
start_states: 100000     # rollout_batch_size: rollouts per model round
retain_epochs: 1         # model_retain_epochs: D_MPC is a FIFO of this many epochs of rollouts
reinit_d_mpc: false      # D_MPC retained across rounds (MBPO)
model_train_every: 250   # model_train_freq (real steps)
real_ratio: 0.05
utd_ratio: 20            # n_train_repeat: SAC updates per real step
# Beyond the papers (issue 18 item 2), off: TD3+BC's behaviour-cloning term (Fujimoto & Gu,
# NeurIPS 2021, arXiv 2106.06860) toward the stored actions of D_MPC rows, as TD-M(PC)^2
# (arXiv 2502.03550) uses it for planner data: SAC's loss + weight * mean|Q| *
# ||mu_pi(s) - a||^2 on a batch's imagined rows (torchrl_demorl.objectives.
# PlannedActionConstraint; TD3+BC's alpha 2.5 is weight 0.4). 0: SAC's update unchanged.
planned_action_weight: 0.0
# What the inner loop stores into D_MPC (issue 18; torchrl_demorl.collectors.stored_data).
# Defaults: today's data, the rollout's own labels and actions, all its steps.
labels: selecting        # selecting: the rollout's elite (the one that scored the plan: today);
                         # independent: another random elite (MoPAC, Morgan et al. 2021);
                         # elite_mean: the elites' mean prediction (PETS, Chua et al. 2018);
                         # pessimistic: elite mean, reward - label_penalty x the elites'
                         # disagreement (MOPO, Yu et al. 2020)
label_penalty: 1.0       # MOPO's lambda (1.0 on most of its tasks); read by pessimistic only
stored_actions: plan     # plan: as rolled out; plan_with_policy_noise: the plan plus the policy's
                         # sampling noise at that state (planner only: a policy rollout already
                         # stores sampled actions)
store_steps: null        # store only the first k steps of each rollout (null: all)
