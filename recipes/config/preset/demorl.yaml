# M-DeMoRL: DMD-MPC with CEM elite fractions on the model, SAC outside.
name: demorl
utility: cem
elite_fraction: 0.1
weighting: return
temperature: 1.0
alpha: 0.5              # DMD step size; the paper leaves it open (0.1..1)
num_candidates: 100
action_std: 0.3         # std of the control distribution, in action units (fixed Sigma)
std_source: fixed
optim_steps: 1
sample_shift: true      # mu~ ~ pi(x) sampled (the paper's footnote 1); false: the policy's mean
terminal_value: true    # - gamma^H V(x_H) with SAC's soft value
max_batch_elements: 200000
real_ratio: 0.05        # MBPO's share of real data in SAC batches
