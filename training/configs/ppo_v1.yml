# PPO on CMGSlew-v1 (RL Baselines3 Zoo layout; the top-level key is the env id):
#   cmg-gym train --algo ppo --config training/configs/ppo_v1.yml
#   python -m rl_zoo3.train --gym-packages cmg_gym --env CMGSlew-v1 --algo ppo \
#     --conf-file training/configs/ppo_v1.yml
# The v0 PPO settings (ppo.yml: large rollouts, decaying learning rate, target_kl,
# gamma 0.999 so the end-of-episode hold counts) on the v1 reward, on random slews (an
# agent trained on yaw offsets alone fails random slews: v0 PPO 44%).
CMGSlew-v1:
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
