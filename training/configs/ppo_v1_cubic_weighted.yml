# ppo_v1_cubic.yml with the terms the nominal targets need weighted up, through
# CMGSlew-v1's own reward kwargs (the env id's defaults are unchanged): effort 100 (v1's
# effort term is -w * mean(a^2) in the env's units, where the reference's a ~ 0.005
# costs 2.5e-3 a step and a 0.2 rad/s rate 1), gimbal return 2 (from 0.5), singularity 2
# with its threshold at m = 0.3 (from 1 and 0.1). A probe of whether the margin, drift and
# effort targets PPO misses through the cubic map are the reward's to set.
#   cmg-gym train --algo ppo --config training/configs/ppo_v1_cubic_weighted.yml --seed <S>
CMGSlew-v1:
  action_map: "dict(kind='cubic', scale=0.02)"
  n_timesteps: !!float 1.5e7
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
    effort_weight: 100.0
    gimbal_return_weight: 2.0
    singularity_weight: 2.0
    singularity_threshold: 0.3
