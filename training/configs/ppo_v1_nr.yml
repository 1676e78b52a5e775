# PPO on CMGSlew-v1 without the gimbal-return term (gimbal_return_weight = 0), 10 M steps:
# in the reward ablation (docs/agents.md) this was the one change that made the agents
# better on every measure, gimbal return included. The env id and every other reward term
# and setting are CMGSlew-v1's (the agent records the kwarg). Shipped as ppo_v1_nr_s<S>:
#   cmg-gym train --algo ppo --config training/configs/ppo_v1_nr.yml --seed <S> --max-minutes 28
CMGSlew-v1:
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
    scenario: random
    gimbal_return_weight: 0.0
