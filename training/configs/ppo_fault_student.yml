# A student of the privileged teacher for gimbal faults (training/privileged.py): the
# regulator that knows which gimbal sticks and when (info["task"]) labels every state; the
# student sees only the observations, with the last 4 of them (memory: history) to notice
# a gimbal that no longer moves. Behaviour cloning on the teacher's rollouts, then DAgger
# rounds; no RL (n_timesteps 0). The paper's slew from yaw offsets up to 20 deg (the
# benchmark's fault family), a fault in 3 of 4 episodes at a time uniform in 0-150 s.
#   cmg-gym train --algo ppo --config training/configs/ppo_fault_student.yml --seed <S>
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
    episodes: 64
    rounds: 10
    beta: 0.6
    epochs: 8
  env_kwargs:
    scenario: paper_yaw_offset
    max_yaw_offset_deg: 20.0
    fault: {probability: 0.75, time_min: 0.0, time_max: 150.0}
