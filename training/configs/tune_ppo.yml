# Search space of `cmg-gym tune --algo ppo` (RL Zoo's sample_ppo_params, narrowed to the
# 400-step slews of CMGSlew-v0). Not a training config: its one top-level key is the algo.
# Each entry is one hyperparameter of the trained config, sampled as
#   {choices: [a, b, ...]}            one of these values
#   {float: [low, high], log: true}   a float in [low, high] (log scale if log: true)
#   {int: [low, high], log: false}    an integer in [low, high]
# net_width is the width of every hidden layer of policy_kwargs' net_arch (depth kept);
# batch_size is capped at the rollout (n_steps x n_envs); a learning_rate or clip_range that
# the base config gives as lin_<x> stays a linear schedule from the sampled value. Everything
# else in the base config (n_envs, n_epochs, target_kl, normalize, env_kwargs, ...) is kept.
ppo:
  learning_rate: {float: [1.0e-5, 1.0e-3], log: true}
  gamma: {choices: [0.98, 0.99, 0.995, 0.999, 0.9995]}
  n_steps: {choices: [64, 128, 256, 512, 1024]}
  batch_size: {choices: [64, 128, 256, 512, 1024, 2048]}
  gae_lambda: {choices: [0.9, 0.95, 0.98, 0.99, 1.0]}
  ent_coef: {float: [1.0e-8, 1.0e-2], log: true}
  clip_range: {choices: [0.1, 0.2, 0.3]}
  net_width: {choices: [64, 128, 256]}
