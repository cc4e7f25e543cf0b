# M-DeMoRL (Mishra et al. 2022): DMD-MPC with CEM elite fractions on the model, SAC outside.
# Shares MBPO's settings (preset/mbpo.yaml and preset_task/mbpo/<task>.yaml: "we derive the same
# hyperparameters", Sec. IV) and differs only in the inner loop; where the paper names its own
# values they are used: horizon 5 -> 15, 100 rollouts per start state, elite fraction 10 %, up to
# 10,000 start states per round (Sec. IV). The epochs of both schedules (1 -> 20) are ours: the
# paper gives only the ranges.
defaults:
  - mbpo
  - _self_
name: demorl
inner_loop: planner
planner:
  utility: cem
  elite_fraction: 0.1     # paper: 10 %
  weighting: return
  temperature: 1.0        # read by utility mppi only
  # alpha, optim_steps, action_std, sample_shift, scoring, execution and terminal_value were
  # chosen on the true-gain diagnostic (benchmarks/results/planner_gain/README.md: HalfCheetah
  # and InvertedPendulum, untrained and trained actors) and frozen before any learning run.
  alpha: 1.0              # DMD step size (the paper leaves it open): the full step gained most
  num_candidates: 100     # paper: 100 trajectory rollouts
  action_std: null        # std of the control distribution: a quarter of the action range
  std_source: fixed
  optim_steps: 5          # DMD iterations per round: 1 -> 5 is +0.7 -> +2.1 true 5-step gain
  sample_shift: false     # the policy's mean as mu~ (the footnote's sample: noisier, lower gain)
  terminal_value: true    # - gamma^H V(x_H) with SAC's soft value (paper); see the README there
  # V(x_H) from SAC's online critics with one action sample (paper); target: the polyak-averaged
  # critics, so that plans are not selected on the online critic's own errors (issue 18 item 2;
  # TD-M(PC)^2, arXiv 2502.03550, on planner data fed to a SAC-style learner)
  terminal_value_critic: online
  terminal_value_samples: 1       # actions sampled per state in V(x_H) (n: variance / n)
  max_batch_elements: 200000
  # the paper's "deterministic reward estimate": every candidate of a start state on that
  # state's elite, mean predictions (sample: own random elite and sampled next states)
  scoring: mean
  execution: open_loop    # play mu_t open loop into D_MPC, Algorithm 1 (feedback: never better)
  never_worse: true       # keep a start state's plan only where it scores >= the policy's rollout
  # score K more model steps of the policy after the H planned ones before V is read (PolicyTail,
  # issue 18: the paper's score, 0, is myopic on Hopper); the H planned steps are what is stored
  policy_tail_steps: 0
  max_start_states: null  # compute cap on start states per round (scale=cpu sets one)
  # Cost-aware options (issue 20; iCEM, Pinneri et al. CoRL 2020), off: today's planner.
  noise_beta: 0.0                  # colored-noise exponent of the proposal (0: white)
  population_decay: 1.0            # candidates / rate^i at iteration i (1: none)
  elite_carry_fraction: 0.0        # share of elites kept into the next iteration (0: none)
  elite_carry_across_rounds: true  # ... and, shifted one step, into the next round
  early_stop_tolerance: null       # stop iterating when the mean moves less (null: never)
horizon: [1, 20, 5, 15]          # paper: horizon 5 -> 15
start_states: [1, 20, 2000, 10000]  # paper: up to 10,000
# Algorithm 1 writes "Initialize D_MPC" inside the loop; MBPO keeps a FIFO of
# model_retain_epochs. The paper says it uses MBPO's settings: kept (false); true empties it.
reinit_d_mpc: false
