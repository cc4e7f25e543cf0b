# @package _global_
# The learning-benchmark budget for 1,000-step MuJoCo tasks on a 2-core CPU machine
# (benchmarks/learning.py): one run in ~6 min with one thread, so that 4 presets x 3 seeds
# x 2 tasks fit in about an hour with two runs at a time. Cut from MBPO's settings (the presets'
# inner loops and schedules stay as they are):
#   - 1,000 random steps, then 1,500 learning steps (MBPO: 5,000 random, 100k+ learning);
#   - 5 SAC updates per real step (MBPO: 20-40): SAC updates are the slowest stage on CPU
#     (~25 ms each with one thread), 7,500 of them are ~3 min;
#   - evaluation, model fit and inner loop every 250 steps (MBPO's model period),
#     so that "env steps to a threshold" has a 250-step resolution;
#   - at most 500 start states per planner round (paper: up to 10,000, ~77 s a round here);
#   - world-model fits capped at 40 epochs (deterministic, unlike a cap in seconds).
task:
  total_steps: 2500
  init_random_steps: 1000
  epoch_steps: 250
  frames_per_batch: 250
  eval_episodes: 3
preset:
  model_train_every: 250
  utd_ratio: 5
  planner:
    max_start_states: 500
model:
  max_epochs: 40
