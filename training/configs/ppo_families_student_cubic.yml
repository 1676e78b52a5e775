# The families student (ppo_families_student.yml) acting through the cubic action map
# of ppo_v1_cubic.yml, f(a) = 0.02 a + 0.98 a^3: the privileged teacher's actions are its
# labels in the student's units (ActionMap.inverse; the dataset stays in env units), the
# student acts through the map in the DAgger rounds, and RL fine-tuning starts from it in
# the agent's units (ppo_families_finetune_cubic.yml). huber_delta 0.2: the map turns an
# env action of 3e-3 into 0.15 and the rate limit into 1, so the families student's 0.01
# (in env units) becomes ~0.2 here; otherwise the families student's settings.
#   cmg-gym train --algo ppo --config training/configs/ppo_families_student_cubic.yml --seed <S>
# The imitation, memory and action_map keys are cmg-gym's: RL Zoo does not run this file.
CMGSlew-v1:
  n_timesteps: 0
  policy: MlpPolicy
  n_envs: 32
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 256
  batch_size: 2048
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[64, 64]), log_std_init=-3.5)"
  memory: history
  action_map: "dict(kind='cubic', scale=0.02)"
  imitation:
    expert: privileged
    episodes: 208
    rounds: 10
    beta: 0.6
    epochs: 5
    huber_delta: 0.2
    tasks:
      - {}
      - {max_yaw_offset_deg: 120.0}
      - {fault: {probability: 1.0, time_min: 0.0, time_max: 150.0}}
      - {disturbance: {constant_torque: 1.0, gravity_gradient_rate: 0.0011}}
      - {disturbance: {constant_torque: 1.5, gravity_gradient_rate: 0.0011}}
      - {disturbance: {constant_torque: 2.0, gravity_gradient_rate: 0.0011}}
      - {disturbance: {constant_torque: 2.5, gravity_gradient_rate: 0.0011}}
      - {disturbance: {constant_torque: 3.0, gravity_gradient_rate: 0.0011}}
      - {model_uncertainty: {inertia: 0.5, wheel_momentum: 0.125, pyramid_angle_deg: 5.0}}
      - {actuator: {lag_time_constant: 1.0, max_gimbal_acceleration: 0.5, rate_noise: 0.002}}
      - {sensing: {attitude_noise_deg: 0.05, attitude_bias_deg: 0.5, rate_noise: 5.0e-5, rate_bias: 1.0e-5}}
      - {sensing: {attitude_noise_deg: 0.075, attitude_bias_deg: 0.75, rate_noise: 7.5e-5, rate_bias: 1.5e-5}}
      - {horizon: 150.0}
  env_kwargs:
    scenario: paper_yaw_offset
    max_yaw_offset_deg: 20.0
