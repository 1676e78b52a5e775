# Search space of `cmg-gym tune --algo td3` (RL Zoo's sample_td3_params, narrowed).
# Format: see tune_ppo.yml; gradient_steps follows train_freq as for SAC (tune_sac.yml).
# noise_std is the Gaussian action noise (noise_type: normal).
td3:
  learning_rate: {float: [1.0e-5, 1.0e-3], log: true}
  batch_size: {choices: [64, 128, 256, 512, 1024]}
  tau: {choices: [0.001, 0.005, 0.01, 0.02, 0.05]}
  gamma: {choices: [0.98, 0.99, 0.995, 0.999]}
  train_freq: {choices: [1, 2, 4, 8, 16]}
  noise_std: {choices: [0.05, 0.1, 0.2, 0.3]}
  net_width: {choices: [64, 128, 256, 400]}
