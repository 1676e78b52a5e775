# ppo_families_finetune_cubic.yml with a behaviour-cloning term (DAPG-style): the
# privileged teacher labels the states the student visits over the mixture (2 rounds of
# 208 episodes, the student acting, no fitting before RL: imitation.fit false), and after
# each PPO rollout 8 minibatch steps on those labels (in the student's units) at a rate
# of 1e-4 decaying by 0.999 per rollout pull the student back toward its teacher, so that
# the reward may buy margin without losing the pointing. Otherwise the same: RL
# fine-tuning of the cubic families student (ppo_families_student_cubic.yml) on the
# CMGSlew-v1 reward over the families' mixture: the same 13 tasks, the 32 sub-envs split
# among them (tasks: training.learning.vec_env.MixtureVecEnv), so the reward's margin,
# gimbal-return and effort terms, which the student's teacher does not optimise, act on
# every condition it was taught. The critic learns the student's values for 10 rollouts
# before the actor moves (critic_warmup); a small learning rate and clip range keep PPO's
# updates near the student; its observation statistics stay the student's
# (freeze_obs_normalization: running statistics over the mixture shrank the spread of some
# inputs to 0.3x within 1 M steps, and the student failed every evaluation episode).
# Evaluated on the nominal task (env_kwargs).
#   cmg-gym train --algo ppo --config training/configs/ppo_families_finetune_bc_cubic.yml \
#     --init-from runs/<student run> --seed <S> --max-minutes 25
# The tasks, memory, action_map, imitation and freeze_obs_normalization keys are cmg-gym's: RL Zoo does not run this file.
CMGSlew-v1:
  n_timesteps: !!float 1e7
  policy: MlpPolicy
  n_envs: 32
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 256
  batch_size: 2048
  n_epochs: 5
  gamma: 0.999
  gae_lambda: 0.98
  learning_rate: !!float 3e-5
  clip_range: 0.1
  target_kl: 0.01
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[64, 64]), log_std_init=-3.5)"
  memory: history
  freeze_obs_normalization: true
  action_map: "dict(kind='cubic', scale=0.02)"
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
  imitation:
    expert: privileged
    fit: false
    episodes: 208
    rounds: 2
    beta: 0.0
    critic_warmup: 10
    bc_learning_rate: !!float 1e-4
    bc_decay: 0.999
    bc_steps: 8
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
