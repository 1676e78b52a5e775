# A student of the privileged teacher over the benchmark's task families
# (training/learning/privileged.py, docs/agents.md "Learning from the expert"): the regulator that
# knows each episode's truth (the true model, the disturbance torque, the stuck gimbal and
# when it sticks, the unbiased state) labels every state; the student sees only the
# observations, with the last 4 of them (memory: history) to infer what it cannot see.
# Behaviour cloning on the teacher's rollouts, then DAgger rounds, over a mixture of the
# families (imitation.tasks, 16 episodes of each per round; a 150 s horizon for the
# agile family's first level, where the teacher still succeeds); no RL (n_timesteps 0).
# Disturbances of 1.5 and 2.5 N m beside 1, 2 and 3: without them (11 tasks, 176 episodes
# per round) a seed succeeded in 88% of episodes at 2 N m, with them 98% (our seeds 7000 + i;
# docs/agents.md); 10 fitting epochs instead of 5 made it worse (82%).
#   cmg-gym train --algo ppo --config training/configs/ppo_families_student.yml --seed <S>
# The imitation and memory keys are cmg-gym's: RL Zoo does not run this file.
CMGSlew-v1:
  n_timesteps: 0
  policy: MlpPolicy
  n_envs: 32
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 256
  batch_size: 2048
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[64, 64]), log_std_init=-3.5)"
  memory: history
  imitation:
    expert: privileged
    episodes: 208
    rounds: 10
    beta: 0.6
    epochs: 5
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
