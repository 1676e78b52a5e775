"""``cmg-gym bench``: its measuring helpers run and its report states each target honestly."""

from __future__ import annotations

import copy

from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

import cmg_gym  # noqa: F401  (registers CMGSlew-v0)
from cmg_gym import bench


def test_rates_are_measured_for_both_sides() -> None:
    assert bench.single_env_rate("CMGSlew-v0", steps=300, repeats=1) > 0
    n = 8
    rate = bench.vector_env_rate(
        lambda: bench.gym.make_vec("CMGSlew-v0", num_envs=n), n, steps=50, repeats=1
    )
    ref = bench.vector_env_rate(lambda: CartPoleVectorEnv(num_envs=n), n, steps=50, repeats=1)
    assert rate > 0 and ref > 0


RESULT = {
    "threads": {"numba_threads": 2, "threading_layer": "omp", "threaded_from_num_envs": 256},
    "single_env": {
        "cmg_steps_per_s": 150.0,
        "pendulum_steps_per_s": 100.0,
        "ratio": 1.5,
        "target_ratio": 1.0,
    },
    "batched_env": [
        {
            "num_envs": 1024,
            "cmg_env_steps_per_s": 40.0,
            "cartpole_env_steps_per_s": 100.0,
            "ratio": 0.4,
            "target_ratio": 0.5,
        }
    ],
    "extra": [],
}


def test_report_marks_each_target_met_or_not() -> None:
    text = bench.format_report(RESULT)
    assert "1.50x   (target >= 1.0x: met)" in text
    assert "0.40x   (target >= 0.5x: NOT met)" in text
    assert "kernel threads: 2 (omp) from N = 256" in text
    flipped = copy.deepcopy(RESULT)
    flipped["single_env"]["ratio"] = 0.9
    flipped["batched_env"][0]["ratio"] = 0.6
    text = bench.format_report(flipped)
    assert "0.90x   (target >= 1.0x: NOT met)" in text
    assert "0.60x   (target >= 0.5x: met)" in text
