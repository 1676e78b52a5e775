# ppo_v1.yml with the cubic action map a_env = s a + (1 - s) a^3, s = 0.02: slope 0.04
# rad/s at zero (the slews need 0.005-0.03 rad/s), the full 2 rad/s at the edge. The
# map that learned fastest of four at equal budget (docs/agents.md, "The action range:
# learning curves"; experiments/action_range.py).
#   cmg-gym train --algo ppo --config training/configs/ppo_v1_cubic.yml
CMGSlew-v1:
  action_map: "dict(kind='cubic', scale=0.02)"
  n_timesteps: !!float 2e7
  policy: MlpPolicy
  n_envs: 32
  normalize: "dict(norm_obs=True, norm_reward=True)"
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
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-0.5)"
  env_kwargs:
    scenario: random
