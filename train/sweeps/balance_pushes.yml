# A sweep of the balance task for drift under pushes (format: xgo_gym/sweep_file.py).
#   python train/sweep.py train/sweeps/balance_pushes.yml
# 8 configurations x 1 seed x 250k steps, a trial per core: docs/results/sweep_balance_pushes.md.
env_id: XGO/RiderBalance-v1
algo: ppo                       # base entry: train/hyperparams/ppo.yml
total_timesteps: 250000         # per seed
seeds: [1]
trials: 8
max_concurrent: 2               # one trial per core
eval_freq: 25000
eval_episodes: 3
objective:
  family: pushes                # the evaluation suite's family ...
  metric: drift_m               # ... and metric the sweep minimizes
  episodes: 10
search_space:
  hyperparams:
    learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
    n_epochs: {choice: [5, 10]}
  rewards:
    drift: {uniform: [2.0, 20.0]}               # the drift penalty's weight
    hold_position.sigma: {uniform: [0.1, 0.4]}  # m
  randomization:
    push_impulse: {choice: [[0.05, 0.25], [0.1, 0.35]]}
asha:
  grace_period: 100000          # env steps before a trial can be stopped
  reduction_factor: 2
