# @package _global_
# `make demo`'s budget: Pendulum-v1 in minutes on a 2-core CPU (issue 21; chosen by the rule
# and 5-seed measurement in benchmarks/results/demo_cpu/README.md). Against preset=demorl's
# own Pendulum settings it cuts the work, not the method (same planner, model and SAC loss):
#   - 1,200 env steps, each evaluation the mean of 50 episodes (the run's same initial states
#     each time; 10 episodes left the -200 line inside the draw's noise, s.e. about 30);
#   - 10 SAC updates per real step (the preset: 20): SAC updates were 54 % of the demo's time;
#   - world-model fits capped at 10 epochs (the preset's Pendulum file: 20);
#   - 500 planner start states per round (the preset's Pendulum file: 1,000).
task:
  total_steps: 1200
  eval_episodes: 50
preset:
  utd_ratio: 10
  start_states: 500
model:
  max_epochs: 10
