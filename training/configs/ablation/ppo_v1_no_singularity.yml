# Ablation of CMGSlew-v1's singularity term: ppo_v1.yml with singularity_weight = 0 (docs/agents.md).
CMGSlew-v1:
  n_timesteps: 20000000.0
  policy: MlpPolicy
  n_envs: 32
  normalize: dict(norm_obs=True, norm_reward=True)
  n_steps: 256
  batch_size: 2048
  n_epochs: 10
  gamma: 0.999
  gae_lambda: 0.98
  learning_rate: lin_3e-4
  clip_range: 0.2
  target_kl: 0.03
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-0.5)
  env_kwargs:
    scenario: random
    singularity_weight: 0.0
