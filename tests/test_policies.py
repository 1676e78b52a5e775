"""Classical policies: the regulator's torque against Eq. (18) written out, its rate
saturation against a brute-force momentum envelope, SB3 compatibility, the new
scenarios, and the open-loop trap through the env's kernel."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cmg_gym  # noqa: F401
from baselines.evaluation import evaluate
from baselines.policies import (
    POLICY_NAMES,
    ConstantTorquePolicy,
    RegulatorPolicy,
    make_policy,
    momentum_capacity,
)
from baselines.policy import BatchedPolicy
from cmg_gym import physics
from cmg_gym.config import SlewConfig
from cmg_gym.params import ASTREX_INERTIA, CMGCluster

CONFIG = SlewConfig()
CLUSTER = CONFIG.cluster
INERTIA = np.array(ASTREX_INERTIA)


def _observation(e: np.ndarray, omega: np.ndarray, sigma: np.ndarray, t: float = 10.0):
    """A CMGSlew-v0 observation (float64) of the given error quaternion, rate and angles."""
    m = physics.singularity_measure(sigma, CLUSTER.pyramid_angle)
    return np.concatenate(
        [e, omega, np.sin(sigma), np.cos(sigma), [m, t, CONFIG.horizon - t]]
    ).astype(np.float64)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def test_regulator_torque_is_eq18_with_a_constant_target() -> None:
    # Small error: the rate saturation is inactive and the law is the paper's.
    rng = np.random.default_rng(0)
    policy = RegulatorPolicy(CONFIG, "pinv")
    for _ in range(5):
        e = _rotation(rng.normal(size=3), math.radians(rng.uniform(1, 5)))
        omega = rng.normal(size=3) * 1e-3
        sigma = rng.uniform(-1, 1, size=4)
        rates = policy.act(_observation(e, omega, sigma)[None], np.zeros(1, bool))[0]
        h = physics.cmg_momentum(sigma, CLUSTER)
        # Eq. (18) with beta_ref fixed, omega_ref = 0, omega_dot_ref = 0, written in
        # the body frame: H(beta) beta_ref is the vector part of conj(beta) (x) beta_ref
        expected = (
            -0.02 * INERTIA @ e[1:] + 0.1 * INERTIA @ omega - np.cross(omega, INERTIA @ omega + h)
        )
        np.testing.assert_allclose(
            physics.cmg_jacobian(sigma, CLUSTER) @ rates, expected, rtol=1e-9, atol=1e-9
        )


def test_regulator_gives_zero_rates_at_rest_on_target() -> None:
    policy = make_policy("sda", CONFIG)
    obs = _observation(np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(4))
    action, state = policy.predict(obs)
    assert state is None and action.shape == (4,) and action.dtype == np.float32
    np.testing.assert_allclose(action, 0.0, atol=1e-12)


def test_momentum_capacity_matches_a_brute_force_envelope() -> None:
    rng = np.random.default_rng(1)
    d = rng.normal(size=(20, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d = np.vstack([d, np.eye(3)])
    # Each wheel independently maximizes its component along d: a fine grid per gimbal.
    grid = np.linspace(-np.pi, np.pi, 20001)
    sigma = np.zeros((grid.size, 4))
    brute = np.zeros(d.shape[0])
    for i in range(4):
        s = sigma.copy()
        s[:, i] = grid
        u = physics.unit_momenta(s, CLUSTER.pyramid_angle)[:, :, i]
        brute += (u @ d.T).max(axis=0)
    np.testing.assert_allclose(
        momentum_capacity(d, CLUSTER), CLUSTER.wheel_momentum * brute, rtol=1e-7
    )
    h, delta = CLUSTER.wheel_momentum, CLUSTER.pyramid_angle
    assert momentum_capacity(np.array([0, 0, 1.0]), CLUSTER) == pytest.approx(
        4 * h * math.sin(delta)
    )
    assert momentum_capacity(np.array([1.0, 0, 0]), CLUSTER) == pytest.approx(
        2 * h * (1 + math.cos(delta))
    )


@pytest.mark.parametrize("fraction", [0.3, 0.6])
def test_large_errors_saturate_the_commanded_body_momentum(fraction: float) -> None:
    policy = RegulatorPolicy(CONFIG, "pinv", momentum_fraction=fraction)
    axis = np.array([0.5, 0.1, 0.86])
    e = _rotation(axis, math.radians(150))
    sigma = np.zeros(4)
    rates = policy.act(_observation(e, np.zeros(3), sigma)[None], np.zeros(1, bool))[0]
    tau = physics.cmg_jacobian(sigma, CLUSTER) @ rates
    # At rest Eq. (18) is tau = -k I e_v' (k1 I omega and the gyroscopic term vanish),
    # so the commanded body rate is (k / k1) e_v' = -tau / (k1 I) ...
    omega_c = -np.linalg.solve(INERTIA, tau) / 0.1
    demand = INERTIA @ omega_c
    # ... along the eigenaxis, with its momentum at the budget
    np.testing.assert_allclose(np.cross(omega_c, e[1:]), 0.0, atol=1e-12)
    assert omega_c @ e[1:] > 0
    unit = demand / np.linalg.norm(demand)
    assert np.linalg.norm(demand) == pytest.approx(
        fraction * momentum_capacity(unit, CLUSTER), rel=1e-9
    )
    unsaturated = RegulatorPolicy(CONFIG, "pinv", momentum_fraction=None)
    full = unsaturated.act(_observation(e, np.zeros(3), sigma)[None], np.zeros(1, bool))[0]
    tau_full = physics.cmg_jacobian(sigma, CLUSTER) @ full
    np.testing.assert_allclose(tau_full, -0.02 * INERTIA @ e[1:], rtol=1e-9)


@pytest.mark.parametrize("name", POLICY_NAMES)
def test_every_policy_runs_in_sb3_evaluate_policy(name: str) -> None:
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    kwargs = {"horizon": 20.0}
    env = Monitor(gym.make("CMGSlew-v0", **kwargs))
    policy = make_policy(name, env.unwrapped.config)
    assert isinstance(policy, BatchedPolicy)
    returns, lengths = evaluate_policy(
        policy, env, n_eval_episodes=1, deterministic=True, return_episode_rewards=True
    )
    assert lengths == [40]
    # The same episode by hand (SB3 resets its DummyVecEnv unseeded; the paper scenario
    # is deterministic) gives the same return.
    single = gym.make("CMGSlew-v0", **kwargs)
    fresh = make_policy(name, single.unwrapped.config)
    obs, _ = single.reset()
    total, done, start = 0.0, False, True
    while not done:
        action, _ = fresh.predict(obs[None], episode_start=np.array([start]))
        obs, reward, terminated, truncated, _ = single.step(action[0])
        total += reward
        done, start = terminated or truncated, False
    assert returns[0] == pytest.approx(total, rel=1e-6)
    assert total > -40.0  # 40 steps, each reward >= -(1 + 0.5 + 0.01 + 0.1 * |omega| / 0.05)


def test_regulator_completes_the_paper_slew_in_the_maneuver_time() -> None:
    result = evaluate(make_policy("pinv", CONFIG), "paper", 1, 0, progress=False, record=True)
    ep = result.episodes[0]
    assert ep["success"]
    assert ep["settling_time_s"] < 150.0
    assert ep["min_singularity_measure"] > 0.5


def test_capture_scenarios_store_the_stated_momentum() -> None:
    h, delta = CLUSTER.wheel_momentum, CLUSTER.pyramid_angle
    for name, expected in (
        ("x_axis_capture", [3 * h, 0, 0]),
        ("z_axis_saturation", [0, 0, 0.9 * 4 * h * math.sin(delta)]),
    ):
        env = gym.make("CMGSlew-v0", scenario=name)
        _, info = env.reset(seed=3)
        np.testing.assert_allclose(info["gimbal_angles"], 0.0)
        np.testing.assert_allclose(INERTIA @ info["omega"], expected, atol=1e-9)
        assert info["attitude_error_deg"] == pytest.approx(0.0, abs=1e-9)
        # total momentum at rest at the target is what the CMGs must hold at the end
        r = physics.dcm(info["quaternion"])
        np.testing.assert_allclose(r @ info["total_momentum_inertial"], expected, atol=1e-9)


def test_damped_laws_ride_through_saturation_where_the_pseudoinverse_fails() -> None:
    # The capture's overshoot reaches the saturation (90, 90, 90, 90) deg along z.
    results = {
        name: evaluate(make_policy(name, CONFIG), "z_axis_saturation", 1, 0, progress=False)
        for name in ("pinv", "sr")
    }
    assert results["sr"].episodes[0]["success"]
    assert not results["pinv"].episodes[0]["success"]
    for r in results.values():
        assert r.episodes[0]["min_singularity_measure"] < 1e-4


def test_constant_torque_through_the_kernel_reproduces_the_trap() -> None:
    kwargs = {"dt": 0.1, "substeps": 1, "horizon": 30.0}
    config = SlewConfig(**kwargs)
    tau = np.array([100.0, 0.0, 0.0])
    h = CLUSTER.wheel_momentum
    out = {}
    for name in ("pinv", "gsr"):
        result = evaluate(
            ConstantTorquePolicy(config, name, tau),
            "paper",
            1,
            0,
            env_kwargs=kwargs,
            progress=False,
            record=True,
        )
        out[name] = result.trajectories[0]["gimbal_angles"][-1]
    hp = physics.cmg_momentum(out["pinv"], CLUSTER)
    # the pseudoinverse dithers at the elliptic state (-90, 0, 90, 0) deg: 2 h cos(delta)
    assert hp[0] == pytest.approx(2 * h * math.cos(CLUSTER.pyramid_angle), rel=0.01)
    np.testing.assert_allclose(np.degrees(out["pinv"][[1, 3]]), 0.0, atol=0.1)
    hg = physics.cmg_momentum(out["gsr"], CLUSTER)
    assert hg[0] > 1.9 * h * (1 + math.cos(CLUSTER.pyramid_angle))


def test_bad_names_and_inputs() -> None:
    with pytest.raises(ValueError, match="'lqr' is not a classical policy .known: reference, "):
        make_policy("lqr", CONFIG)
    with pytest.raises(ValueError, match="config"):
        make_policy("pinv", {"scenario": "paper"})
    with pytest.raises(ValueError, match="steering law"):
        RegulatorPolicy(CONFIG, "nope")
    with pytest.raises(ValueError, match="gains"):
        RegulatorPolicy(CONFIG, "sr", k=0.0)
    with pytest.raises(ValueError, match="momentum_fraction"):
        RegulatorPolicy(CONFIG, "sr", momentum_fraction=-0.1)
    with pytest.raises(ValueError, match="torque"):
        ConstantTorquePolicy(CONFIG, "sr", [1.0, 2.0])
    policy = make_policy("gsr", CONFIG)
    with pytest.raises(ValueError, match="observation"):
        policy.predict(np.zeros(17))
    with pytest.raises(ValueError, match="lambda0"):
        RegulatorPolicy(CONFIG, "sr", steering_params={"lambda0": -1.0}).predict(
            _observation(np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(4))
        )


def test_policy_follows_the_config_cluster() -> None:
    slow = SlewConfig(cluster=CMGCluster(max_gimbal_rate=0.5))
    policy = make_policy("pinv", slow)
    e = _rotation([0, 0, 1.0], math.radians(90))
    rates = policy.act(_observation(e, np.array([0, 0, 0.8]), np.zeros(4))[None], np.zeros(1, bool))
    assert np.abs(rates).max() == pytest.approx(0.5)
