# Search space of `cmg-gym tune --algo sac` (RL Zoo's sample_sac_params, narrowed).
# Format: see tune_ppo.yml. As in RL Zoo, gradient_steps follows train_freq (one gradient
# step per vector-env step) unless the space samples it too. Everything else in the base
# config (buffer_size, learning_starts, ent_coef, normalize, env_kwargs, ...) is kept.
sac:
  learning_rate: {float: [1.0e-5, 1.0e-3], log: true}
  batch_size: {choices: [64, 128, 256, 512, 1024]}
  tau: {choices: [0.001, 0.005, 0.01, 0.02, 0.05]}
  gamma: {choices: [0.98, 0.99, 0.995, 0.999]}
  train_freq: {choices: [1, 2, 4, 8, 16]}
  net_width: {choices: [64, 128, 256, 400]}
