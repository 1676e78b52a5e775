"""An SBX (JAX) SAC agent exported to the safe format acts as SBX's own ``predict``,
through the compiled path and rebuilt in SB3 (needs the ``sbx`` extra)."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecNormalize

from training.agents.format import read_agent
from training.agents.inference import rounding_bound
from training.agents.loading import load_policy
from training.learning.vec_env import SB3VecEnv

sbx = pytest.importorskip("sbx")

ENV_KWARGS = {"scenario": "paper_yaw_offset", "horizon": 20.0}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """An SBX SAC of 300 steps on two normalized envs (100 of them learning)."""
    venv = VecNormalize(SB3VecEnv(2, **ENV_KWARGS), norm_reward=False)
    model = sbx.SAC("MlpPolicy", venv, policy_kwargs={"net_arch": [32, 24]}, learning_starts=200,
                    buffer_size=1000, seed=0, verbose=0)  # fmt: skip
    model.learn(300)
    return model, venv


def test_sbx_sac_exports_and_acts_as_sbx(trained, tmp_path):
    from training.agents.sbx import export_sbx_sac

    model, venv = trained
    export_sbx_sac(model, tmp_path, env_id="CMGSlew-v0", env_kwargs=ENV_KWARGS)
    policy = load_policy(tmp_path)
    assert policy.metadata.algo == "sac" and policy.metadata.num_timesteps == model.num_timesteps
    low, high = policy.metadata.observation_space.low, policy.metadata.observation_space.high
    obs = np.random.default_rng(0).uniform(low, high, (10_000, 18)).astype(np.float32)
    expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    got, _ = policy.predict(obs)
    # XLA's float32 sums run in yet another order: within float32 rounding of each other.
    assert np.all(np.abs(got - expected) <= rounding_bound(policy.actor, obs))
    _, sb3, norm = read_agent(tmp_path)
    rebuilt, _ = sb3.predict(norm.apply(obs).astype(np.float32), deterministic=True)
    assert np.all(np.abs(rebuilt - expected) <= rounding_bound(policy.actor, obs))
    # The critics came along too: SB3's rebuilt Q-values equal SBX's.
    import jax.numpy as jnp
    import torch

    x, a = norm.apply(obs[:64]).astype(np.float32), expected[:64]
    q_sbx = np.asarray(
        model.policy.qf.apply(model.policy.qf_state.params, jnp.asarray(x), jnp.asarray(a))
    )
    with torch.no_grad():
        q_sb3 = torch.cat(sb3.critic(torch.as_tensor(x), torch.as_tensor(a)), dim=1).numpy()
    np.testing.assert_allclose(q_sb3, q_sbx[..., 0].T, rtol=1e-4, atol=1e-5)


def test_what_sb3_cannot_hold_is_refused(trained, tmp_path):
    from training.agents.sbx import export_sbx_sac

    model, _ = trained
    model.policy.layer_norm = True
    try:
        with pytest.raises(ValueError, match="layer norm or dropout have no SB3 equivalent"):
            export_sbx_sac(model, tmp_path, env_id="CMGSlew-v0", env_kwargs=ENV_KWARGS)
    finally:
        model.policy.layer_norm = False
    import flax.linen as nn

    original = model.policy.activation_fn
    model.policy.activation_fn = nn.gelu
    try:
        with pytest.raises(ValueError, match="activation 'gelu' has no SB3 equivalent"):
            export_sbx_sac(model, tmp_path, env_id="CMGSlew-v0", env_kwargs=ENV_KWARGS)
    finally:
        model.policy.activation_fn = original
    assert not (tmp_path / "agent.json").exists()
