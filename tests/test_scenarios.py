"""Scenario samplers: the compiled random-slew sampler against the numpy reference it
replaced, its contract (zero momentum, m bound, wrapping), and batched resets drawing each
sub-env's episode as the single env seeded ``seed + i`` does, for every scenario and task
feature."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cmg_gym  # noqa: F401
from cmg_gym import physics, scenarios
from cmg_gym.params import CMGCluster
from cmg_gym.scenarios import ScenarioSettings
from tests.v0_digest import FEATURE_CASES

CFG, CLUSTER = ScenarioSettings(), CMGCluster()


def reference_zero_momentum_gimbal_angles(
    rng: np.random.Generator, cluster: CMGCluster, min_measure: float, max_tries: int = 200
) -> np.ndarray:
    """The numpy sampler the compiled one replaced (cmg_gym 90792fe), kept as the reference:
    numpy's sin/cos, LAPACK's solve and BLAS's products, whose bits depend on the CPU."""
    delta = cluster.pyramid_angle
    for _ in range(max_tries):
        sigma = rng.uniform(-np.pi, np.pi, size=4)
        for _ in range(30):
            residual = physics.unit_momenta(sigma, delta).sum(axis=-1)
            if np.linalg.norm(residual) < 1e-13:
                break
            cn = physics.unit_jacobian(sigma, delta)
            sigma = sigma - cn.T @ np.linalg.solve(cn @ cn.T, residual)
        if np.linalg.norm(physics.unit_momenta(sigma, delta).sum(axis=-1)) > 1e-12:
            continue
        if physics.singularity_measure(sigma, delta) >= min_measure:
            return np.mod(sigma + np.pi, 2 * np.pi) - np.pi
    raise RuntimeError("no state found")


def reference_random_slew(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """``(q0, q_target, sigma0)`` of the numpy ``random_slew`` of cmg_gym 90792fe."""
    q0 = rng.normal(size=4)
    q0 /= np.linalg.norm(q0)
    q0 = q0 if q0[0] >= 0 else -q0
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = float(rng.uniform(0.0, CFG.random_max_angle))
    rot = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
    qt = physics.quaternion_multiply(q0, rot)
    return q0, qt, reference_zero_momentum_gimbal_angles(rng, CLUSTER, CFG.random_min_measure)


def test_compiled_random_slew_follows_the_numpy_reference() -> None:
    # Same draws from the generator in the same order; the arithmetic differs by rounding
    # (the kernel's sin/cos, an explicit 3x3 solve), which the Newton iteration carries to
    # the converged angles: where its early steps are ill-conditioned it lands elsewhere
    # along the one-dimensional zero-momentum set (measured over 10^4 seeds: median
    # difference 1e-15 rad, 99th percentile 3e-11, largest 1.2e-6; one seed in 10^4 takes
    # another candidate). The distribution and the algorithm are the same.
    seeds = 1000
    diffs, other_draws = [], 0
    for seed in range(seeds):
        ref_rng, rng = np.random.default_rng(seed), np.random.default_rng(seed)
        q0, qt, sigma0 = reference_random_slew(ref_rng)
        ic = scenarios.random_slew(rng, CFG, CLUSTER)
        if ref_rng.bit_generator.state != rng.bit_generator.state:
            other_draws += 1
            continue
        np.testing.assert_allclose(ic.quaternion, q0, rtol=0, atol=1e-15)
        np.testing.assert_allclose(ic.target_quaternion, qt, rtol=0, atol=1e-15)
        diffs.append(np.abs(ic.gimbal_angles - sigma0).max())
    diffs = np.array(diffs)
    assert other_draws <= seeds // 100
    assert np.median(diffs) < 1e-14
    assert np.quantile(diffs, 0.95) < 1e-11
    assert diffs.max() < 1e-4


def test_sampled_gimbal_angles_have_zero_momentum_and_the_measure_bound() -> None:
    for min_measure in (0.0, 0.4, 0.8):
        rng = np.random.default_rng(int(min_measure * 10))
        sigma = np.array(
            [scenarios.zero_momentum_gimbal_angles(rng, CLUSTER, min_measure) for _ in range(300)]
        )
        h = physics.unit_momenta(sigma, CLUSTER.pyramid_angle).sum(axis=-1)
        assert np.abs(h).max() < 1e-12
        assert physics.singularity_measure(sigma, CLUSTER.pyramid_angle).min() >= min_measure
        assert sigma.min() >= -math.pi and sigma.max() < math.pi
        # the draw is spread over the circle (not stuck near one root)
        assert np.all(np.std(sigma, axis=0) > 1.0)
    with pytest.raises(RuntimeError, match="no zero-momentum gimbal state"):
        scenarios.zero_momentum_gimbal_angles(np.random.default_rng(0), CLUSTER, 0.99, 3)


def test_random_quaternion_is_a_unit_quaternion_with_nonnegative_scalar() -> None:
    rng = np.random.default_rng(0)
    q = np.array([scenarios.random_quaternion(rng) for _ in range(2000)])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert q[:, 0].min() >= 0.0
    # uniform on the half sphere: each vector component averages 0
    assert np.all(np.abs(q[:, 1:].mean(axis=0)) < 0.05)


def _reset_cases() -> list[tuple[str, dict]]:
    cases = [(f"scenario_{name}", {"scenario": name}) for name in scenarios.SCENARIOS]
    return cases + sorted(FEATURE_CASES.items())


@pytest.mark.parametrize("env_id", ["CMGSlew-v0", "CMGSlew-v1"])
@pytest.mark.parametrize("case, kwargs", _reset_cases(), ids=[c for c, _ in _reset_cases()])
def test_batched_reset_draws_each_sub_env_as_the_single_env(
    env_id: str, case: str, kwargs: dict
) -> None:
    n, seed = 7, 40
    envs = gym.make_vec(env_id, num_envs=n, **kwargs)
    singles = [gym.make(env_id, **kwargs).unwrapped for _ in range(n)]

    def check(obs: np.ndarray, info: dict, rows: np.ndarray, got: list) -> None:
        for i, (o, inf) in zip(rows, got, strict=True):
            np.testing.assert_array_equal(obs[i], o)
            for key in ("quaternion", "omega", "gimbal_angles", "total_momentum_inertial"):
                np.testing.assert_array_equal(info[key][i], inf[key])
            for key, v in inf.get("task", {}).items():
                np.testing.assert_array_equal(info["task"][key][i], v)
            # the sub-env's generator has drawn exactly what the single env's has
            assert envs.unwrapped._rngs[i].bit_generator.state == (
                singles[i].np_random.bit_generator.state
            )

    obs, info = envs.reset(seed=seed)
    check(obs, info, np.arange(n), [e.reset(seed=seed + i) for i, e in enumerate(singles)])
    # a second reset of some sub-envs draws each one's next episode
    mask = np.array([True, False, True, True, False, False, True])
    obs, info = envs.reset(options={"reset_mask": mask})
    rows = np.flatnonzero(mask)
    check(obs, info, rows, [singles[i].reset() for i in rows])
