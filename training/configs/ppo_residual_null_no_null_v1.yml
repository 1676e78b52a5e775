# Learned null motion where the base has none: ppo_residual_null_v1.yml's residual
# (a = clip(a_base + scale * P(a_agent), -1, 1), P the projection onto the null vector of
# the CMG Jacobian, training.agents.residual.project) on reference_no_null, the paper's
# plan tracked by Eq. (18) without the Eq. (19) null motion. That base misses the nominal
# targets on margin and gimbal drift only (it points to 2e-3 deg), so the correction has
# the paper's null motion's job to learn, paid for by v1's singularity and gimbal-return
# terms (the reference's null motion is worth +10 of v1 return over the same episodes).
# scale 0.01: at most 0.02 rad/s of null motion per gimbal. A documented negative result
# (docs/agents.md): PPO's return falls from the base's.
#   cmg-gym train --algo ppo --config training/configs/ppo_residual_null_no_null_v1.yml --seed <S>
CMGSlew-v1:
  n_timesteps: !!float 1.5e6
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
        base: reference_no_null
        scale: 0.01
        projection: "null"
  env_kwargs:
    scenario: random
