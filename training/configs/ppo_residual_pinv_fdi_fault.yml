# Residual PPO on the fault-tolerant pinv regulator (pinv_fdi), for the benchmark's fault
# family: a = clip(a_pinv_fdi + scale * a_agent, -1, 1) (training.agents.residual) over
# episodes in which one gimbal sticks at a time drawn uniformly over the 150 s maneuver
# (the family's levels: a lead of 0-150 s before its end). pinv_fdi's largest gimbal rate
# in an episode is 0.09 rad/s where it succeeds; scale 0.025 is a correction of at most
# 0.05 rad/s. gamma 0.999, the critic warmed up on pinv_fdi's own rollouts before the
# actor moves (critic_warmup), as in ppo_residual_scaled.yml.
#   cmg-gym train --algo ppo --config training/configs/ppo_residual_pinv_fdi_fault.yml --seed <S>
CMGSlew-v1:
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  n_envs: 16
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 400
  batch_size: 800
  n_epochs: 10
  gamma: 0.999
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  clip_range: 0.1
  ent_coef: 0.0
  max_grad_norm: 0.5
  critic_warmup: 10
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0)"
  env_wrapper:
    - training.residual.ResidualWrapper:
        base: pinv_fdi
        scale: 0.025
  env_kwargs:
    scenario: paper_yaw_offset
    max_yaw_offset_deg: 20.0
    fault: {probability: 1.0, time_min: 0.0, time_max: 150.0}
