"""Task features (cmg_gym.tasks): off at size 0, the drawn model in the dynamics, stuck
gimbals, measurement-noise statistics, the acceleration limit, batched == single."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cmg_gym  # noqa: F401
from baselines.reference import ReferencePolicy
from cmg_gym import physics
from tests import v0_digest

ZERO_SIZE = {
    "model_uncertainty": {
        "inertia": 0.0,
        "wheel_momentum": 0.0,
        "pyramid_angle_deg": 0.0,
        "misalignment_deg": 0.0,
    },
    "sensing": {"attitude_noise_deg": 0.0, "rate_noise": 0.0},
    "disturbance": {"constant_torque": 0.0},
    "actuator": {
        "lag_time_constant": 0.0,
        "max_gimbal_acceleration": 0.0,
        "gimbal_inertia": 0.0,
        "max_gimbal_torque": 0.0,
    },
    "fault": {"probability": 0.0},
}


@pytest.mark.parametrize("feature", sorted(ZERO_SIZE))
def test_each_feature_at_size_zero_is_the_nominal_env_bit_for_bit(feature: str) -> None:
    kwargs = {"scenario": "random", feature: ZERO_SIZE[feature]}
    nominal = {"scenario": "random"}
    assert v0_digest.single_digest(kwargs) == v0_digest.single_digest(nominal)
    assert v0_digest.vector_digest(kwargs, "NextStep") == v0_digest.vector_digest(
        nominal, "NextStep"
    )


def _run(env: gym.Env, actions: np.ndarray, seed: int = 0) -> list[dict]:
    obs, info = env.reset(seed=seed)
    out = [dict(info, obs=obs)]
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out.append(dict(info, obs=obs, reward=r))
        if te or tr:
            break
    return out


def test_model_uncertainty_drives_the_dynamics_and_controllers_see_the_nominal() -> None:
    env = gym.make("CMGSlew-v0", scenario="random", model_uncertainty={"inertia": 0.4,
                   "wheel_momentum": 0.2, "pyramid_angle_deg": 3.0})  # fmt: skip
    rng = np.random.default_rng(1)
    hist = _run(env, rng.uniform(-0.05, 0.05, (300, 4)).astype(np.float32), seed=4)
    task = hist[0]["task"]
    inertia, h = task["inertia"], float(task["wheel_momentum"])
    nominal = env.unwrapped.config.spacecraft.inertia
    assert not np.allclose(inertia, nominal)
    # Momentum with the drawn model is conserved (the kernel's total momentum uses it)...
    from cmg_gym.params import CMGCluster

    cluster = CMGCluster(wheel_momentum=h, pyramid_angle=math.radians(task["pyramid_angle_deg"]))
    h0 = hist[0]["total_momentum_inertial"]
    for rec in hist[1:]:
        hc = physics.cmg_momentum(rec["gimbal_angles"], cluster)
        total = physics.total_momentum_inertial(rec["quaternion"], rec["omega"], hc, inertia)
        np.testing.assert_allclose(total, rec["total_momentum_inertial"], atol=1e-9 * h)
        assert np.linalg.norm(rec["total_momentum_inertial"] - h0) < 1e-9 * h
    # ...and with the nominal one it is not.
    last = hist[-1]
    hc = physics.cmg_momentum(last["gimbal_angles"], env.unwrapped.config.cluster)
    wrong = physics.total_momentum_inertial(last["quaternion"], last["omega"], hc, nominal)
    assert np.linalg.norm(wrong - h0) > 1e-3 * h
    # A controller built from the env's config knows only the nominal model.
    policy = ReferencePolicy.for_config(env.unwrapped.config)
    np.testing.assert_array_equal(policy.spacecraft.inertia, nominal)
    assert policy.cluster.wheel_momentum == env.unwrapped.config.cluster.wheel_momentum


def test_stuck_gimbal_stays_fixed_from_the_fault_time() -> None:
    env = gym.make("CMGSlew-v0", fault={"probability": 1.0, "time_min": 20.0, "time_max": 40.0})
    rng = np.random.default_rng(2)
    hist = _run(env, rng.uniform(-1, 1, (200, 4)).astype(np.float32), seed=7)
    g, t_f = int(hist[0]["task"]["fault_gimbal"]), float(hist[0]["task"]["fault_time"])
    assert 0 <= g < 4 and 20.0 <= t_f <= 40.5
    times = np.array([rec["time"] for rec in hist])
    angles = np.array([rec["gimbal_angles"] for rec in hist])
    stuck = times >= t_f
    assert stuck.sum() > 100 and (~stuck).sum() > 30
    first = np.flatnonzero(stuck)[0]
    np.testing.assert_array_equal(angles[stuck, g], angles[first, g])
    assert np.ptp(angles[:first, g]) > 0.1  # it moved before
    others = [k for k in range(4) if k != g]
    assert np.ptp(angles[stuck][:, others], axis=0).min() > 0.1  # the others still move
    # the rate over each interval that starts at or after the fault time is zero
    rates = np.array([rec["gimbal_rates"] for rec in hist[1:]])
    np.testing.assert_array_equal(rates[times[1:] > t_f + 1e-9, g], 0.0)


def test_observation_noise_has_the_documented_statistics() -> None:
    sigma_att, sigma_rate, bias_rate = 0.05, 2e-4, 1e-4
    env = gym.make("CMGSlew-v0", sensing={"attitude_noise_deg": sigma_att,
                   "rate_noise": sigma_rate, "rate_bias": bias_rate})  # fmt: skip
    zeros = np.zeros((399, 4), dtype=np.float32)
    att, rate = [], []
    for seed in range(8):
        hist = _run(env, zeros, seed=seed)
        bias = hist[0]["task"]["rate_bias"]
        assert np.linalg.norm(bias) == pytest.approx(bias_rate)
        for rec in hist:
            # measured minus true: the error quaternion seen against the one of the truth
            e_true = physics.error_quaternion(rec["quaternion"], env.unwrapped.target_quaternion)
            e_seen = rec["obs"][0:4].astype(np.float64)
            d = physics.quaternion_multiply(e_seen, physics.quaternion_conjugate(e_true))
            d = d if d[0] >= 0 else -d
            att.append(2.0 * d[1:])
            rate.append(rec["obs"][4:7] - rec["omega"] - bias)
    att, rate = np.degrees(np.array(att)), np.array(rate)
    n = len(att)
    # zero mean and the documented 1-sigma per axis, to sampling error (float32 obs aside)
    assert np.all(np.abs(att.mean(axis=0)) < 4 * sigma_att / math.sqrt(n))
    np.testing.assert_allclose(att.std(axis=0), sigma_att, rtol=0.05)
    assert np.all(np.abs(rate.mean(axis=0)) < 4 * sigma_rate / math.sqrt(n) + 1e-7)
    np.testing.assert_allclose(rate.std(axis=0), sigma_rate, rtol=0.05)


def test_acceleration_limit_is_never_exceeded() -> None:
    a_max = 0.4
    env = gym.make("CMGSlew-v0", scenario="random", dt=0.25, actuator={
        "max_gimbal_acceleration": a_max, "lag_time_constant": 0.2, "rate_noise": 0.01})  # fmt: skip
    rng = np.random.default_rng(3)
    bang = rng.choice([-1.0, 1.0], size=(800, 4)).astype(np.float32)
    hist = _run(env, bang, seed=1)
    rates = np.array([np.zeros(4)] + [rec["gimbal_rates"] for rec in hist[1:]])
    accel = np.abs(np.diff(rates, axis=0)) / 0.25
    assert accel.max() <= a_max * (1 + 1e-12)
    assert accel.max() > 0.9 * a_max  # bang-bang commands do hit the limit
    assert np.abs(rates).max() <= 2.0


def test_disturbance_torque_changes_the_total_momentum_as_its_impulse() -> None:
    env = gym.make("CMGSlew-v0", scenario="paper", dt=0.1, horizon=20.0,
                   disturbance={"constant_torque": 5.0})  # fmt: skip
    hist = _run(env, np.zeros((200, 4), dtype=np.float32), seed=0)
    tau_body = hist[0]["task"]["constant_torque"]
    h = [rec["total_momentum_inertial"] for rec in hist]
    # d/dt H_inertial = R^T tau_body: over one step, the impulse at the mid attitude
    for k in range(len(h) - 1):
        q_mid = hist[k]["quaternion"]
        impulse = physics.dcm(q_mid).T @ tau_body * 0.1
        np.testing.assert_allclose(h[k + 1] - h[k], impulse, rtol=2e-2, atol=1e-9)


@pytest.mark.parametrize("env_id", ["CMGSlew-v0", "CMGSlew-v1"])
def test_task_features_batched_equal_single(env_id: str) -> None:
    kwargs = {
        "scenario": "paper_yaw_offset",
        "horizon": 12.0,
        "model_uncertainty": {"inertia": 0.3, "wheel_momentum": 0.1},
        "sensing": {"attitude_noise_deg": 0.01, "rate_noise": 1e-4, "attitude_bias_deg": 0.05},
        "disturbance": {"constant_torque": 1.0, "gravity_gradient_rate": 0.0011},
        "actuator": {"lag_time_constant": 0.3, "max_gimbal_acceleration": 1.0, "rate_noise": 1e-3},
        "fault": {"probability": 0.7, "time_min": 2.0, "time_max": 8.0},
    }
    n, rng = 3, np.random.default_rng(0)
    envs = gym.make_vec(env_id, num_envs=n, **kwargs)
    singles = [gym.make(env_id, **kwargs).unwrapped for _ in range(n)]
    obs, _ = envs.reset(seed=10)
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(obs[i], e.reset(seed=10 + i)[0])
    ended = np.zeros(n, dtype=bool)
    for _ in range(60):
        a = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        obs, rew, term, trunc, info = envs.step(a)
        for i, e in enumerate(singles):
            if ended[i]:
                o, inf = e.reset()
                r = 0.0
            else:
                o, r, _, _, inf = e.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r
            np.testing.assert_array_equal(
                info["task"]["fault_gimbal"][i], inf["task"]["fault_gimbal"]
            )
        ended = term | trunc
