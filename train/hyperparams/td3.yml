# TD3 hyperparameters keyed by env id (rl-zoo3's layout). Values are plain data: nothing is eval'd.
# Exploration: Gaussian action noise (rl-zoo3's noise_type and noise_std), small on balance for
# the reason ppo.yml gives: noise on the speed set-point is integrated into drift.
XGO/RiderBalance-v1:
  n_timesteps: 300000
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  noise_type: normal
  noise_std: 0.05
  learning_rate: 1.0e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.98
  train_freq: 8
  gradient_steps: 4
  policy_kwargs:
    net_arch: [128, 128]

XGO/RiderVelocity-v1:
  n_timesteps: 500000
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  noise_type: normal
  noise_std: 0.1
  learning_rate: 1.0e-3
  buffer_size: 500000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.98
  train_freq: 8
  gradient_steps: 4
  policy_kwargs:
    net_arch: [256, 256]

XGO/RiderWaypoints-v1:
  n_timesteps: 500000
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  noise_type: normal
  noise_std: 0.1
  learning_rate: 1.0e-3
  buffer_size: 500000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  train_freq: 8
  gradient_steps: 4
  policy_kwargs:
    net_arch: [256, 256]
