"""The fault-tolerant regulator (pinv_fdi): it finds the stuck gimbal from observations
alone and steers with the other three, where the plain pseudoinverse regulator fails."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import cmg_gym  # noqa: F401
from baselines.evaluation import evaluate
from baselines.policies import FaultTolerantRegulator, make_policy
from cmg_gym.config import SlewConfig

FAULT = {"probability": 1.0, "time_min": 40.0, "time_max": 40.0}


def test_detects_the_stuck_gimbal_after_the_fault_and_not_before() -> None:
    env = gym.make("CMGSlew-v0", scenario="paper_yaw_offset", fault=FAULT)
    policy = FaultTolerantRegulator(env.unwrapped.config)
    obs, info = env.reset(seed=3)
    stuck_gimbal = int(info["task"]["fault_gimbal"])
    start = True
    for _ in range(150):
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, _, _, info = env.step(action)
        if info["time"] < 40.0:
            assert policy.stuck[0] == -1
    assert policy.stuck[0] == stuck_gimbal
    # a new episode forgets the fault
    obs, _ = env.reset(seed=4)
    policy.predict(obs, episode_start=np.array([True]))
    assert policy.stuck[0] == -1


def test_reaches_the_target_where_the_pseudoinverse_fails() -> None:
    late = {"probability": 1.0, "time_min": 100.0, "time_max": 100.0}
    kwargs = {"fault": late, "max_yaw_offset_deg": 20.0}
    config = SlewConfig(scenario="paper_yaw_offset", **kwargs)
    plain = evaluate(make_policy("pinv", config), "paper_yaw_offset", 8, 0, env_kwargs=kwargs,
                     progress=False)  # fmt: skip
    fdi = evaluate(make_policy("pinv_fdi", config), "paper_yaw_offset", 8, 0, env_kwargs=kwargs,
                   progress=False)  # fmt: skip
    assert plain.aggregate["success_rate"] <= 0.25
    assert fdi.aggregate["success_rate"] >= 0.75
    # with no fault it is the pinv regulator
    nominal = SlewConfig(scenario="paper_yaw_offset")
    a = evaluate(make_policy("pinv", nominal), "paper_yaw_offset", 4, 0, progress=False)
    b = evaluate(make_policy("pinv_fdi", nominal), "paper_yaw_offset", 4, 0, progress=False)
    assert a.episodes == b.episodes
