# PPO on CMGSlew-v1 random slews, started from the paper's controller (training/imitation.py):
# behaviour cloning on the reference's rollouts (with small action noise, so its labels
# show how it corrects a deviation), DAgger rounds, then PPO fine-tuning with a decaying
# behaviour-cloning step after each rollout. The student also sees its episode's first
# observation (memory: first_observation), which the reference's plan depends on.
#   cmg-gym train --algo ppo --config training/configs/ppo_v1_bc.yml --seed <S> --max-minutes 28
# The imitation and memory keys are cmg-gym's: RL Zoo does not run this file.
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
  learning_rate: lin_1e-4
  clip_range: 0.2
  target_kl: 0.02
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[256, 256]), log_std_init=-3.5)"
  memory: first_observation
  imitation:
    expert: reference
    episodes: 160
    rounds: 4
    beta: 0.5
    noise_std: 0.0
    epochs: 10
    critic_warmup: 10
    bc_learning_rate: !!float 3e-4
    bc_decay: 0.998
    bc_steps: 8
  env_kwargs:
    scenario: random
