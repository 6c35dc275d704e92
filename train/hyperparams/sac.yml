# SAC hyperparameters keyed by env id (rl-zoo3's layout). Values are plain data: nothing is eval'd.
XGO/RiderBalance-v1:
  n_timesteps: 300000
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  learning_rate: 3.0e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.98
  tau: 0.02
  train_freq: 8
  gradient_steps: 4
  policy_kwargs:
    net_arch: [128, 128]

XGO/RiderVelocity-v1:
  n_timesteps: 500000
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  learning_rate: 3.0e-4
  buffer_size: 500000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.98
  tau: 0.02
  train_freq: 8
  gradient_steps: 4
  policy_kwargs:
    net_arch: [256, 256]

XGO/RiderWaypoints-v1:
  n_timesteps: 500000
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  learning_rate: 3.0e-4
  buffer_size: 500000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.02
  train_freq: 8
  gradient_steps: 4
  policy_kwargs:
    net_arch: [256, 256]
