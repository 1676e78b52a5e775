"""Fuzz the batched envs (validation/fuzz.py) with >= 10^5 env-steps of random, bang-bang
and out-of-range actions over every scenario, both versions and every task feature."""

from __future__ import annotations

from validation.fuzz import fuzz


def test_no_nan_and_observations_inside_the_space_under_fuzzing() -> None:
    out = fuzz(env_steps=120_000, num_envs=64, seed=1)
    assert out["env_steps"] >= 100_000
    assert out["failures"] == []
