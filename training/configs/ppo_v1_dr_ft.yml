# Fine-tuning of a nominal CMGSlew-v1 agent (ppo_v1_nr_s<S>: random slews, no
# gimbal-return term) under domain randomization: ppo_v1_dr.yml's task features (the true
# inertia, wheel momentum and pyramid angle, sensor bias and noise, a disturbance torque,
# a gimbal servo lag, all drawn per episode at levels where the classical laws still
# succeed), on the yaw-offset scenario, 8 M steps, the reward of ppo_v1_nr.yml. Trained
# from scratch under the same randomization, PPO never learned to come to rest (0-6%
# success in 20 M steps, docs/agents.md). Shipped as ppo_v1_dr_s<S>:
#   cmg-gym train --algo ppo --config training/configs/ppo_v1_dr_ft.yml \
#     --init-from <a ppo_v1_nr.yml run of seed S> --seed <S> --max-minutes 28
# (the ppo_v1_nr_s* and ppo_v1_dr_s* agents are retired: docs/agents.md)
CMGSlew-v1:
  n_timesteps: !!float 8e6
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
    gimbal_return_weight: 0.0
    model_uncertainty: {inertia: 0.25, wheel_momentum: 0.0625, pyramid_angle_deg: 2.5}
    sensing: {attitude_noise_deg: 0.025, attitude_bias_deg: 0.25, rate_noise: 2.5e-5, rate_bias: 5.0e-6}
    disturbance: {constant_torque: 1.0, gravity_gradient_rate: 0.0011}
    actuator: {lag_time_constant: 0.5, max_gimbal_acceleration: 0.5, rate_noise: 0.002}
