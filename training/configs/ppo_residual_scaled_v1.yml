# ppo_residual_scaled.yml on CMGSlew-v1, whose log-scaled precision term keeps pulling
# near zero error, where v0's -theta/pi stops: a correction on the paper's reference controller,
# a = clip(a_reference + scale * a_agent, -1, 1) (training.agents.residual), with the
# correction range matched to the reference's own gimbal rates instead of the box: scale
# 0.005 is 0.01 rad/s, where the reference's largest rate in a random slew is 0.005-0.031
# rad/s (ppo_residual.yml's 0.05, 0.1 rad/s, degraded the reference). gamma 0.999 (the
# slew's 400 steps), and the critic learns the reference's values for the first rollouts
# before the actor moves (critic_warmup). RL Zoo layout, see ppo.yml.
CMGSlew-v1:
  n_timesteps: !!float 1e6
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
        base: reference
        scale: 0.005
  env_kwargs:
    scenario: random
