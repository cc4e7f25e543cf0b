# MoPAC (Morgan et al. 2021, "Model Predictive Actor-Critic"): MPPI on the model around the
# policy's actions, with a terminal value. Settings of the authors' code (dnandha/mopac,
# examples/config/<task>/0.py and mopac/algorithms/mopac.py _init_mppi): rollout_schedule
# [0, 80, 5, 15], ratio_schedule 0.8 real, rollout_batch_size 10,000 start states,
# model_retain_epochs 1, 50 noisy copies per start state (repeats), noise sigma 0.5, lambda 1,
# the full MPPI step (U += weighted noise: alpha 1), the policy's sampled action as the shift.
# Not reproduced: the authors' code stores the first noisy copy's actions plus the weighted
# noise (x_acts[l] += u_delta) rather than the shift plus the weighted noise, and clips actions
# at +-1.4; here mu = mu~ + sum_i w_i eps_i, clipped to the action bounds.
defaults:
  - demorl
  - _self_
name: mopac
planner:
  utility:
    name: mppi
    temperature: 1.0      # lambda_ = 1.0
    elite_fraction: null  # demorl's CEM knobs, unset
    weighting: null
  alpha: 1.0              # x_acts += 1 * u_delta
  num_candidates: 50      # repeats = 50
  proposal:
    action_std: 0.5       # noise_sigma = 0.5
  shift:
    sample: true          # act = policy.actions_np(obs) (stochastic) + noise
  value:                  # valuefunc: True
    target: false
  iterations:
    steps: 1              # one MPPI update per round
  stepper:
    scoring: sample       # rollouts on the model as it propagates (no deterministic estimate)
  never_worse: false      # MoPAC keeps its plans whatever they score
horizon: [0, 80, 5, 15]
start_states: 10000
real_ratio: 0.8
