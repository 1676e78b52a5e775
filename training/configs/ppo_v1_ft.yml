# PPO on CMGSlew-v1 random slews, fine-tuning an agent trained from scratch toward the
# paper's controller: the reference labels the states the agent itself visits (DAgger
# rounds with the agent acting, no fitting before RL), and after each PPO rollout a
# decaying behaviour-cloning step pulls the agent's actions toward those labels, while
# the reward keeps the slew succeeding. The network is ppo_v1.yml's (the start agent's).
#   cmg-gym train --algo ppo --config training/configs/ppo_v1_ft.yml \
#     --init-from training/pretrained/ppo_v1_s<S> --seed <S> --max-minutes 28
# The imitation key is cmg-gym's: RL Zoo does not run this file.
CMGSlew-v1:
  n_timesteps: !!float 6e6
  policy: MlpPolicy
  n_envs: 32
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 256
  batch_size: 2048
  n_epochs: 10
  gamma: 0.999
  gae_lambda: 0.98
  learning_rate: lin_1e-4
  clip_range: 0.2
  target_kl: 0.03
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-0.5)"
  imitation:
    expert: reference
    fit: false
    episodes: 128
    rounds: 2
    beta: 0.0
    critic_warmup: 0
    bc_learning_rate: !!float 3e-5
    bc_decay: 0.998
    bc_steps: 4
  env_kwargs:
    scenario: random
