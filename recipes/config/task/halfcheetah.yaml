# MBPO's settings for HalfCheetah-v5 (epoch of 1,000 real steps, model every 250); the paper's
# DMD-MPC horizon schedule 5 -> 15 and up to 10,000 start states per round.
name: halfcheetah
env_id: HalfCheetah-v5
total_steps: 100000
epoch_steps: 1000
init_random_steps: 5000
frames_per_batch: 250
model_train_every: 250
utd_ratio: 40
batch_size: 256
buffer_size: 1000000
eval_episodes: 5
max_episode_steps: 1000
num_start_states: [1, 20, 2000, 10000]
horizon: [1, 20, 5, 15]
retain_epochs: 5
target_entropy: -3
model_max_seconds: 60   # cap on each world-model fit
