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
  # DMDMPCPlannerConfig (torchrl_demorl/planners/config.py): DMDMPCPlanner's parameters, each
  # section the keyword arguments of the object it builds (name: which class), every bound
  # checked by that object. alpha, iterations.steps, proposal.action_std, shift.sample,
  # stepper.scoring, shift: feedback and value were chosen on the true-gain diagnostic
  # (benchmarks/results/planner_gain/README.md: HalfCheetah and InvertedPendulum, untrained and
  # trained actors) and frozen before any learning run.
  alpha: 1.0              # DMD step size (the paper leaves it open): the full step gained most
  num_candidates: 100     # paper: 100 trajectory rollouts
  utility:                # CEMEliteUtility (name: mppi, MPPIUtility: temperature)
    name: cem
    elite_fraction: 0.1   # paper: 10 %
    weighting: return
  # PolicyShift: the policy's mean as mu~ (sample: true, the footnote's sample: noisier, lower
  # gain); mu_t played open loop into D_MPC, Algorithm 1 (name: feedback: never better)
  shift:
    name: policy
    sample: false
    policy_candidates: 0
  proposal:               # GaussianProposal (name: colored_noise, with beta: iCEM's noise)
    name: gaussian
    action_std: null      # std of the control distribution: a quarter of the action range
    std_source: fixed
    covariance_step: 0.0
  # the paper's "deterministic reward estimate": every candidate of a start state on that
  # state's elite, mean predictions (sample: own random elite and sampled next states)
  stepper:
    scoring: mean
    max_batch_elements: 200000
  # DMDIterations; its cost-aware options (issue 20; iCEM, Pinneri et al. CoRL 2020) off:
  # population: {rate} (candidates / rate^i at iteration i), elite_carry: {fraction,
  # across_rounds} (elites kept into the next iteration and round), early_stop: {tolerance}
  iterations:
    steps: 5              # DMD iterations per round: 1 -> 5 is +0.7 -> +2.1 true 5-step gain
    population: null
    elite_carry: null
    early_stop: null
  # PolicyTail: {steps: K} scores K more model steps of the policy after the H planned ones
  # before V is read (issue 18: the paper's score, null, is myopic on Hopper)
  tail: null
  never_worse: true       # keep a start state's plan only where it scores >= the policy's rollout
  # - gamma^H V(x_H) with SAC's soft value (paper; see the README there), from the online
  # critics with one action sample; target: true, the polyak-averaged critics, so that plans are
  # not selected on the online critic's own errors (issue 18 item 2; TD-M(PC)^2, arXiv
  # 2502.03550); num_samples: actions sampled per state (n: variance / n); null: no value
  value:
    target: false
    num_samples: 1
  max_start_states: null  # compute cap on start states per round (scale=cpu sets one)
horizon: [1, 20, 5, 15]          # paper: horizon 5 -> 15
start_states: [1, 20, 2000, 10000]  # paper: up to 10,000
# Algorithm 1 writes "Initialize D_MPC" inside the loop; MBPO keeps a FIFO of
# model_retain_epochs. The paper says it uses MBPO's settings: kept (false); true empties it.
reinit_d_mpc: false
