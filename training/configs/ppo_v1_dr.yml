# PPO on CMGSlew-v1 with domain randomization over the benchmark's task families
# (baselines/families.py): the true inertia, wheel momentum and pyramid angle, sensor bias
# and noise, a disturbance torque and a gimbal servo lag, drawn per episode, all at once,
# at levels where the classical laws still succeed (the second level of each family, the
# third of model uncertainty: inertia +-25%, 0.25 deg bias, 1 N m, 0.5 s lag); on the
# yaw-offset scenario, the families' base.
# A first run at the middle levels (inertia +-50%, 3 N m, 1 s lag: where the classical laws
# start to fail, all at once) never succeeded in 16 M steps (docs/agents.md).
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
    model_uncertainty: {inertia: 0.25, wheel_momentum: 0.0625, pyramid_angle_deg: 2.5}
    sensing: {attitude_noise_deg: 0.025, attitude_bias_deg: 0.25, rate_noise: 2.5e-5, rate_bias: 5.0e-6}
    disturbance: {constant_torque: 1.0, gravity_gradient_rate: 0.0011}
    actuator: {lag_time_constant: 0.5, max_gimbal_acceleration: 0.5, rate_noise: 0.002}
