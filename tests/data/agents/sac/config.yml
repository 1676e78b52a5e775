CMGSlew-v0:
  n_timesteps: 1000000
  policy: MlpPolicy
  n_envs: 4
  normalize: dict(norm_obs=True, norm_reward=False)
  learning_rate: 0.0003
  buffer_size: 300000
  batch_size: 256
  learning_starts: 4000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: dict(net_arch=[128, 128])
  env_kwargs:
    scenario: paper_yaw_offset
