# PPO on CMGSlew-v0, RL Baselines3 Zoo layout: also usable as
#   python -m rl_zoo3.train --gym-packages cmg_gym --env CMGSlew-v0 --algo ppo \
#     --conf-file training/configs/ppo.yml
# Trained on the yaw-offset scenario (offsets up to 40 deg; the paper's slew is offset 0).
# Large rollouts, a decaying learning rate and target_kl keep PPO from collapsing once its
# action noise gets small (a first run with constant 3e-4, 16 x 256 rollouts and no
# target_kl peaked at 2.4 M steps, then degraded). gamma 0.999 (horizon ~1000 steps, the
# episode is 400) makes the end-of-episode hold count: with gamma 0.995 the same settings
# slew as fast but drift to ~4 deg while holding (ppo_gamma995, retired: docs/agents.md).
CMGSlew-v0:
  n_timesteps: !!float 1e7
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
    scenario: paper_yaw_offset
    singularity_weight: 1.0
