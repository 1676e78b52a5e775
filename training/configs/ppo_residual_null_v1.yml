# Learned null motion on the paper's reference controller (CMGSlew-v1, random slews):
# a = clip(a_reference + scale * P(a_agent), -1, 1), P the projection onto the null vector
# of the CMG Jacobian at the observed gimbal angles (projection: null,
# training.agents.residual.project). The correction moves the gimbals without making
# torque (to first order), so the reference's pointing is kept by construction and what
# is learned is where the gimbals go: the role of the paper's Eq. (19) null motion,
# paid for by v1's singularity, gimbal-return and effort terms. scale 0.005: at most
# 0.01 rad/s of null motion per gimbal (the projected correction is shrunk into the box
# before scaling; the reference's largest rate in a random slew is 0.005-0.031 rad/s). Otherwise ppo_residual_scaled_v1.yml's settings: gamma 0.999, a
# critic warm-up of 10 rollouts on the reference's own episodes, log_std_init -1.
#   cmg-gym train --algo ppo --config training/configs/ppo_residual_null_v1.yml --seed <S>
CMGSlew-v1:
  n_timesteps: !!float 6e5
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
        projection: "null"
  env_kwargs:
    scenario: random
