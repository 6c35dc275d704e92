# PPO hyperparameters keyed by env id (rl-zoo3's layout). Values are plain data: nothing is eval'd.
# The vector env is train.py's --vec-env (rl-zoo3's option of the same name), not a key here: its
# default, workers (xgo_gym.vec_env.WorkerVecEnv), shares the envs between the training process
# and one worker per spare core (docs/results/bench_env.md has its figures).
# Balance: small exploration noise (std 0.08) matters most: every bit of noise on the speed
# set-point is integrated by the firmware into drift, which the task penalizes.
XGO/RiderBalance-v1:
  n_timesteps: 1000000
  policy: MlpPolicy
  n_envs: 8
  normalize: true
  n_steps: 256              # per env: 2048 transitions per update
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -2.5

XGO/RiderVelocity-v1:
  n_timesteps: 1500000
  policy: MlpPolicy
  n_envs: 8
  normalize: true
  n_steps: 256
  batch_size: 256
  n_epochs: 5
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: [128, 128]
    log_std_init: -1.0

# Waypoints: a longer horizon than velocity tracking (gamma 0.99: a course takes 4-6 s).
XGO/RiderWaypoints-v1:
  n_timesteps: 1000000
  policy: MlpPolicy
  n_envs: 8
  normalize: true
  n_steps: 256
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: [128, 128]
    log_std_init: -1.0
