# PPO on CMGSlew-v1 with domain randomization over the benchmark's task families
# (baselines/families.py): the true inertia, wheel momentum and pyramid angle, sensor bias
# and noise, a disturbance torque and a gimbal servo lag, drawn per episode at about the
# middle of each family's levels; on the yaw-offset scenario, the families' base.
#   cmg-gym train --algo ppo --config training/configs/ppo_v1_dr.yml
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
    scenario: paper_yaw_offset
    model_uncertainty: {inertia: 0.5, wheel_momentum: 0.125, pyramid_angle_deg: 5.0}
    sensing: {attitude_noise_deg: 0.02, attitude_bias_deg: 0.1, rate_noise: 2.0e-5, rate_bias: 2.0e-6}
    disturbance: {constant_torque: 3.0, gravity_gradient_rate: 0.0011}
    actuator: {lag_time_constant: 1.0, max_gimbal_acceleration: 0.5, rate_noise: 0.002}
