"""SB3VecEnv against SB3's own reference implementation of the VecEnv contract
(DummyVecEnv over N single CMGSlew-v0 envs), and the residual wrappers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

import cmg_gym  # noqa: F401  (registers CMGSlew-v0)
from baselines.policy import BatchedPolicy
from training.learning.residual import ResidualPolicy, ResidualVecEnv, ResidualWrapper, combine
from training.learning.vec_env import SB3VecEnv

SHORT = {"scenario": "random", "horizon": 3.0}  # 6 steps per episode: boundaries come fast


def _dummy(n: int, **kwargs) -> DummyVecEnv:
    return DummyVecEnv([lambda: gym.make("CMGSlew-v0", **kwargs) for _ in range(n)])


def _rollout(venv, actions: np.ndarray, seed: int):
    venv.seed(seed)
    out = [venv.reset()]
    for a in actions:
        obs, rew, done, infos = venv.step(a)
        out.append((obs, rew, done, infos))
    return out


@pytest.mark.parametrize("kwargs", [SHORT, {"scenario": "paper", "terminate_on_singularity": 0.95}])
def test_matches_dummy_vec_env_of_single_envs(kwargs):
    """Same seeds and actions: same observations, rewards, dones and end-of-episode infos as
    SB3's DummyVecEnv, across autoresets (the second terminates on its first step, since
    m(0) = 0.933 < 0.95)."""
    n, steps = 3, 14
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, size=(steps, n, 4)).astype(np.float32)
    ours = _rollout(SB3VecEnv(n, **kwargs), actions, seed=7)
    ref = _rollout(_dummy(n, **kwargs), actions, seed=7)
    np.testing.assert_allclose(ours[0], ref[0], rtol=0, atol=1e-6)
    ended = 0
    for (o, r, d, i), (o2, r2, d2, i2) in zip(ours[1:], ref[1:], strict=True):
        np.testing.assert_allclose(o, o2, rtol=0, atol=1e-6)
        np.testing.assert_allclose(r, r2, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(d, d2)
        assert o.dtype == np.float32 and d.dtype == bool and r.shape == (n,)
        for k in range(n):
            assert i[k]["TimeLimit.truncated"] == i2[k]["TimeLimit.truncated"]
            if d[k]:
                ended += 1
                np.testing.assert_allclose(
                    i[k]["terminal_observation"], i2[k]["terminal_observation"], atol=1e-6
                )
                assert i[k]["is_success"] == i2[k]["is_success"]
                assert i[k]["attitude_error_deg"] == pytest.approx(i2[k]["attitude_error_deg"])
    assert ended >= n  # every env went through at least one autoreset


def test_truncation_flags_and_terminal_observation():
    venv = SB3VecEnv(2, **SHORT)
    venv.seed(0)
    first = venv.reset()
    assert first.shape == (2, 18) and venv.observation_space.contains(first[0])
    for step in range(1, 7):
        obs, _, dones, infos = venv.step(np.zeros((2, 4), dtype=np.float32))
        assert dones.all() == (step == 6)
    # Horizon end: truncated, not terminated; the terminal observation shows 0 s left,
    # the new episode's first observation the full horizon.
    assert all(i["TimeLimit.truncated"] for i in infos)
    assert all(i["terminal_observation"][17] == 0.0 for i in infos)
    np.testing.assert_allclose(obs[:, 16:], [[0.0, 3.0], [0.0, 3.0]])


def test_seed_reproduces_single_env_reset():
    venv = SB3VecEnv(4, scenario="paper_yaw_offset")
    assert venv.seed(3) == [3, 4, 5, 6]
    obs = venv.reset()
    for i in range(4):
        single, _ = gym.make("CMGSlew-v0", scenario="paper_yaw_offset").reset(seed=3 + i)
        np.testing.assert_array_equal(obs[i], single)


def test_reset_options_and_attrs():
    venv = SB3VecEnv(2)
    venv.set_options({"gimbal_angles": [0.1, 0.2, 0.3, 0.4]})
    obs = venv.reset()
    np.testing.assert_allclose(obs[:, 7:11], np.sin([[0.1, 0.2, 0.3, 0.4]] * 2), atol=1e-6)
    assert venv.get_attr("dt") == [0.5, 0.5]
    with pytest.raises(AttributeError, match="share one batched env"):
        venv.set_attr("dt", 1.0)


def test_sb3_ppo_trains_on_it_through_vec_monitor_and_vec_normalize():
    """A smoke test: SB3's PPO loop runs on it behind both wrappers (learning is not
    checked: 256 steps teach nothing measurable)."""
    venv = VecNormalize(VecMonitor(SB3VecEnv(4, **SHORT)))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps == 256
    assert len(model.ep_info_buffer) >= 4  # VecMonitor saw episodes end
    # VecNormalize saw the first observations and those of every step (4 envs x 64 steps)
    assert venv.obs_rms.count == pytest.approx(4 * (1 + 64), abs=1e-3)


class _ConstantRates(BatchedPolicy):
    """A base policy that commands fixed gimbal rates (rad/s)."""

    def __init__(self, rates):
        super().__init__(2.0)
        self.rates = np.asarray(rates, dtype=np.float64)

    def act(self, observation, episode_start):
        return np.broadcast_to(self.rates, (observation.shape[0], 4))


def test_residual_vec_env_applies_clipped_sum():
    base = _ConstantRates([1.8, -0.4, 0.0, 1.0])  # normalized: [0.9, -0.2, 0, 0.5]
    scale, n, steps = 0.3, 2, 8
    rng = np.random.default_rng(2)
    a_rl = rng.uniform(-1, 1, size=(steps, n, 4)).astype(np.float32)
    inner = SB3VecEnv(n, **SHORT)
    ours = _rollout(ResidualVecEnv(inner, inner.config, base, scale), a_rl, seed=5)
    # Independently: the same envs stepped with clip(a_base + scale a_rl, -1, 1) by hand.
    a_base = np.array([0.9, -0.2, 0.0, 0.5])
    expected = np.clip(a_base + scale * a_rl, -1.0, 1.0)
    ref = _rollout(_dummy(n, **SHORT), expected, seed=5)
    for (o, r, *_), (o2, r2, *_) in zip(ours[1:], ref[1:], strict=True):
        np.testing.assert_allclose(o, o2, atol=1e-6)
        np.testing.assert_allclose(r, r2, atol=1e-6)


def test_residual_single_env_and_policy_agree_with_combine():
    base = _ConstantRates([1.8, -0.4, 0.0, 1.0])
    env = ResidualWrapper(gym.make("CMGSlew-v0"), base, scale=0.5)
    obs, _ = env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, -1.0, 0.5, 1.0]))
    # clip([0.9 + 0.5, -0.2 - 0.5, 0 + 0.25, 0.5 + 0.5]) times 2 rad/s
    np.testing.assert_allclose(info["gimbal_rates"], [2.0, -1.4, 0.5, 2.0], atol=1e-12)

    class _Agent:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            return np.full((len(observation), 4), -1.0, dtype=np.float32), state

    action, _ = ResidualPolicy(base, _Agent(), 0.5).predict(np.stack([obs, obs]))
    np.testing.assert_allclose(action, [[0.4, -0.7, -0.5, 0.0]] * 2, atol=1e-7)
    np.testing.assert_allclose(combine([0.9], [2.0], 0.5), [1.0])  # a_rl clipped first
    with pytest.raises(ValueError, match="residual scale"):
        ResidualWrapper(gym.make("CMGSlew-v0"), base, scale=0.0)
