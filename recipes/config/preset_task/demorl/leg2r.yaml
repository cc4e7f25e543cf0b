# @package _global_
# M-DeMoRL on the leg2r robot task (no MBPO settings exist): the paper's horizon 5 -> 15 over
# 10 epochs and up to 5,000 start states (ours: the robot runs are 20-50 epochs long).
preset:
  horizon: [1, 10, 5, 15]
  start_states: [1, 10, 1000, 5000]
