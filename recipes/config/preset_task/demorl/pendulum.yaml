# @package _global_
# demorl on Pendulum (not in MBPO's or MoPAC's benchmarks; our settings): the model every epoch
# of 200 steps, a short planning horizon
preset:
  model_train_every: 200
  horizon: [1, 5, 3, 10]       # ours: short episodes, a 2,000-step budget
  start_states: 1000
model:
  max_epochs: 20   # ours: bounds the demo's fits on small data (deterministic, unlike seconds)
