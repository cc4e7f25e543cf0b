# @package _global_
# sac on Pendulum (not in MBPO's or MoPAC's benchmarks; our settings): the model every epoch
# of 200 steps
preset:
  model_train_every: 200

model:
  max_epochs: 20   # ours: bounds the demo's fits on small data (deterministic, unlike seconds)
