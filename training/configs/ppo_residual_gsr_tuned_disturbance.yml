# Residual PPO on gsr_tuned at the benchmark's disturbance level 5 (5 N m constant torque
# plus gravity gradient, the paper's slew from yaw offsets of up to 20 deg), where
# gsr_tuned succeeds in 60% of the benchmark's episodes and no other classical policy in
# any: a = clip(a_gsr_tuned + scale * a_agent, -1, 1) (training.agents.residual), scale
# 0.025 (at most 0.05 rad/s), otherwise ppo_residual_pinv_fdi_fault.yml's settings
# (gamma 0.999, the critic warmed up on the base's own rollouts). Its base,
# gsr_tuned_disturbance (gsr_tuned with the disturbance family's gains), is registered by
# the script that runs it:
#   python experiments/residual_gsr_tuned.py --seed <S> --out runs/res_gsr_s<S>
CMGSlew-v1:
  n_timesteps: !!float 2e6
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
        base: gsr_tuned_disturbance
        scale: 0.025
  env_kwargs:
    scenario: paper_yaw_offset
    max_yaw_offset_deg: 20.0
    disturbance: {constant_torque: 5.0, gravity_gradient_rate: 0.0011}
