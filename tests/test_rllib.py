"""RLlib's PPO (current API stack) on CMGSlew-v1 through its Gymnasium id (training.learning.rllib)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines.evaluation import evaluate
from training.learning.rllib import RLlibPolicy, train_ppo


@pytest.mark.slow
def test_a_few_ppo_iterations_train_and_the_checkpoint_loads(ray_local, tmp_path):
    # 20 s episodes (40 steps), so that episodes end within every iteration's batch.
    summary = train_ppo(
        3, tmp_path / "ckpt", ray=True, env_kwargs={"scenario": "random", "horizon": 20.0},
        envs_per_runner=4, rollout_length=100, train_batch=400, minibatch=100, epochs=2,
        hidden=(16, 16), log=lambda line: None,
    )  # fmt: skip
    assert summary["env_steps"] >= 3 * 400
    assert all(r is not None and math.isfinite(r) for r in summary["episode_return_mean"])
    policy = RLlibPolicy(summary["checkpoint"])
    result = evaluate(policy, "random", 3, 0, env_kwargs={"horizon": 20.0}, progress=False,
                      env_id="CMGSlew-v1")  # fmt: skip
    returns = [e["episode_return"] for e in result.episodes]
    assert np.all(np.isfinite(returns))
    action, _ = policy.predict(np.zeros(32, dtype=np.float32))
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)


@pytest.mark.slow
def test_an_rllib_run_with_an_action_map_records_it_and_acts_with_it(ray_local, tmp_path):
    from training.agents.action_map import IDENTITY, ActionMap
    from training.learning.rllib import RECORD_FILE

    amap = {"kind": "cubic", "scale": 0.02}
    summary = train_ppo(
        1, tmp_path / "ckpt", ray=True, env_kwargs={"scenario": "random", "horizon": 20.0},
        envs_per_runner=4, rollout_length=100, train_batch=400, minibatch=100, epochs=1,
        hidden=(16, 16), log=lambda line: None, action_map=amap,
    )  # fmt: skip
    assert summary["action_map"] == amap
    policy = RLlibPolicy(summary["checkpoint"])
    assert policy.action_map == ActionMap(**amap)
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 32)).astype(np.float32)
    mapped, _ = policy.predict(obs)
    policy.action_map = IDENTITY
    plain, _ = policy.predict(obs)
    assert np.array_equal(mapped, ActionMap(**amap).apply(plain))
    with pytest.raises(ValueError, match=RECORD_FILE):
        RLlibPolicy(summary["checkpoint"], action_map={"kind": "linear", "scale": 0.5})
