# @package _global_
# `make demo`'s budget: Pendulum-v1 in minutes on a 2-core CPU (issue 21; chosen by the rule
# and 5-seed measurement in benchmarks/results/demo_cpu/README.md). Against preset=demorl's
# own Pendulum settings it cuts the work, not the method (same planner, model and SAC loss):
#   - 1,200 env steps, each evaluation the mean of 50 episodes (the run's same initial states
#     each time; 10 episodes left the -200 line inside the draw's noise, s.e. about 30);
#   - 10 SAC updates per real step (the preset: 20): SAC updates were 54 % of the demo's time;
#   - world-model fits capped at 7 epochs (the preset's Pendulum file: 20);
#   - 350 planner start states per round (the preset's Pendulum file: 1,000).
# (7 and 350, from 10 and 500, by the 2026-12-18 afternoon rule: 5 of 5 seeds 1-5 >= -200 and
# make demo <= 8 min on the 2-core AMD EPYC.)
task:
  total_steps: 1200
  eval_episodes: 50
preset:
  utd_ratio: 10
  start_states: 350
model:
  max_epochs: 7
