"""CMGSlew-v1 and CMGSteering-v0: Gymnasium's checker, determinism, batched == single, each
reward term's sign and scale, and the steering env's exact torque."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import baselines  # noqa: F401  (registers CMGSteering-v0)
import cmg_gym  # noqa: F401
from baselines.policies import RegulatorPolicy
from baselines.steering import limit_gimbal_rates, pseudoinverse_rates
from cmg_gym import kernel as K
from cmg_gym import layout as L
from cmg_gym import physics, transition
from cmg_gym.config import SlewConfigV1


@pytest.mark.parametrize(
    "env_id, scenario",
    [("CMGSlew-v1", "paper"), ("CMGSlew-v1", "random"), ("CMGSteering-v0", "random")],
)
def test_check_env_passes_without_warnings(env_id: str, scenario: str) -> None:
    env = gym.make(env_id, scenario=scenario)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


def _rollout(env_id: str, seed: int, steps: int, **kwargs) -> list[tuple]:
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, info["quaternion"])]
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, r, term, trunc, info = env.step(action)
        out.append((obs, r, info["quaternion"]))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("env_id", ["CMGSlew-v1", "CMGSteering-v0"])
def test_same_seed_same_episode(env_id: str) -> None:
    a = _rollout(env_id, 3, 60, scenario="random")
    b = _rollout(env_id, 3, 60, scenario="random")
    c = _rollout(env_id, 4, 60, scenario="random")
    for (oa, ra, qa), (ob, rb, qb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
        np.testing.assert_array_equal(qa, qb)
    assert not np.array_equal(a[1][0], c[1][0])


def _batched_vs_single(env_id: str, n: int, steps: int, seed: int, exact: bool, **kwargs) -> None:
    rng = np.random.default_rng(seed)
    envs = gym.make_vec(env_id, num_envs=n, **kwargs)
    singles = [gym.make(env_id, **kwargs).unwrapped for _ in range(n)]
    obs, info = envs.reset(seed=seed)
    firsts = [e.reset(seed=seed + i) for i, e in enumerate(singles)]
    shape = envs.single_action_space.shape
    check = np.testing.assert_array_equal if exact else (
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    )  # fmt: skip
    for i in range(n):
        check(obs[i], firsts[i][0])
    ended = np.zeros(n, dtype=bool)
    resets = 0
    for _ in range(steps):
        actions = rng.uniform(-1.2, 1.2, (n, *shape)).astype(np.float32)
        obs, rewards, term, trunc, info = envs.step(actions)
        for i, e in enumerate(singles):
            if ended[i]:  # NEXT_STEP autoreset: this step starts the next episode
                o, inf = e.reset()
                r, te, tr = 0.0, False, False
                resets += 1
            else:
                o, r, te, tr, inf = e.step(actions[i])
            check(obs[i], o)
            check(rewards[i], r)
            check(info["quaternion"][i], inf["quaternion"])
            for name, v in inf["reward_terms"].items():
                check(info["reward_terms"][name][i], v)
            assert (term[i], trunc[i]) == (te, tr)
        ended = term | trunc
    assert resets > 0


def test_v1_batched_equals_single_envs_bit_for_bit() -> None:
    _batched_vs_single("CMGSlew-v1", 5, 45, 11, exact=True, scenario="random", horizon=20.0)


def test_steering_batched_equals_single_envs_bit_for_bit() -> None:
    # the compiled law computes each row alone (numpy's BLAS products did not: equal to
    # 1e-9 only)
    _batched_vs_single("CMGSteering-v0", 4, 45, 12, exact=True, horizon=20.0)


def _y(sigma: np.ndarray, q: np.ndarray, omega: np.ndarray | None = None) -> np.ndarray:
    """Kernel output rows at states with these gimbal angles and attitudes (target: identity)."""
    n = sigma.shape[0]
    omega = np.zeros((n, 3)) if omega is None else omega
    x = np.concatenate([q, omega, sigma], axis=1)
    qt = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return K.measure(x, qt, np.zeros(n), model=SlewConfigV1().kernel_model)[0]


def _terms(y: np.ndarray, sigma0: np.ndarray, action=None, previous=None, steps=400) -> dict:
    cfg = SlewConfigV1()
    n = y.shape[0]
    action = np.zeros((n, 4)) if action is None else action
    previous = np.zeros((n, 4)) if previous is None else previous
    f = transition.v1_features(cfg, y, sigma0)
    steps = np.full(n, steps)
    return transition.v1_outcome(cfg, y, f, steps, action, previous).reward_terms


def _yaw(deg: np.ndarray) -> np.ndarray:
    return physics.euler321_to_quaternion(np.stack([np.radians(deg), 0 * deg, 0 * deg], -1))


def test_v1_reward_terms_have_their_documented_sign_and_scale() -> None:
    cfg = SlewConfigV1()
    zero = np.zeros((4, 4))
    # More attitude error, others equal: a lower attitude term; L is 0 at 0 and 1 at 180 deg.
    errors = np.array([0.0, 0.01, 1.0, 180.0])
    t = _terms(_y(zero, _yaw(errors)), zero)
    assert np.all(np.diff(t["attitude"]) < 0)
    np.testing.assert_allclose(t["attitude"][[0, 3]], [0.0, -cfg.attitude_weight], atol=1e-9)
    # half linear, half log: 0.01 deg costs (0.01/180 + log(2)/log(1 + 18000)) / 2 of the weight,
    # 0.035 of it: the log part keeps pulling near zero
    theta = math.radians(0.01)
    expected = -0.5 * (theta / math.pi + math.log(2.0) / math.log1p(180.0 / cfg.attitude_scale_deg))
    assert t["attitude"][1] == pytest.approx(expected, rel=1e-6)
    assert -t["attitude"][1] > 0.03 * cfg.attitude_weight
    # Lower m, others equal: a lower singularity term, half the weight at m = m_s.
    sigma = np.array(
        [[0.0] * 4, [0.5, -0.5, 0.5, -0.5], [1.2, -1.2, 1.2, -1.2], [-1.5707963, 0, 1.5707963, 0]]
    )
    q = _yaw(np.zeros(4))
    y = _y(sigma, q)
    m = y[:, L.MEASURE]
    t = _terms(y, sigma)
    order = np.argsort(m)
    assert np.all(np.diff(t["singularity"][order]) >= 0) and m.min() < 1e-6
    ms = cfg.singularity_threshold
    np.testing.assert_allclose(t["singularity"], -cfg.singularity_weight * ms / (m + ms))
    # More gimbal drift from the start: a lower gimbal-return term, on target or not.
    drift = np.array([[0.0] * 4, [0.01, 0, 0, 0], [0.2, 0, 0, 0], [1.0, -1.0, 0.5, 0]])
    t = _terms(_y(drift, q), zero)
    assert t["gimbal_return"][0] == 0.0 and np.all(np.diff(t["gimbal_return"]) < 0)
    far = _terms(_y(drift, _yaw(np.full(4, 90.0))), zero)
    np.testing.assert_allclose(far["gimbal_return"], t["gimbal_return"])
    # A faster body: a lower rest term; a slow motion costs nearly what a fast one does.
    omega = np.array([[0.0, 0, 0], [1e-5, 0, 0], [1e-3, 0, 0], [0.1, 0, 0]])
    t = _terms(_y(zero, q, omega), zero)
    assert t["body_rate"][0] == 0.0 and np.all(np.diff(t["body_rate"]) < 0)
    # a motion 100 times slower still costs over a quarter as much
    assert t["body_rate"][2] < 0.25 * t["body_rate"][3] < 0.0
    # Effort and smoothness: bigger and more abrupt actions cost more.
    a = np.array([[0.0] * 4, [0.1] * 4, [0.5] * 4, [1.0] * 4])
    t = _terms(_y(zero, q), zero, action=a, previous=-a)
    assert np.all(np.diff(t["effort"]) < 0) and np.all(np.diff(t["smoothness"]) < 0)
    np.testing.assert_allclose(t["effort"][3], -cfg.effort_weight)
    np.testing.assert_allclose(t["smoothness"][3], -cfg.smoothness_weight)
    for name, v in t.items():
        assert np.all(v <= 0.0), name


def test_v1_observation_extends_v0_and_resolves_small_errors() -> None:
    v0 = gym.make("CMGSlew-v0", scenario="random")
    v1 = gym.make("CMGSlew-v1", scenario="random")
    o0, _ = v0.reset(seed=2)
    o1, _ = v1.reset(seed=2)
    np.testing.assert_array_equal(o1[: L.OBS_SIZE], o0)
    assert o1.shape == (L.OBS_V1.size,)
    np.testing.assert_array_equal(o1[L.OBS_V1.gimbal_offset], 0.0)
    # 0.001 deg off target: the error quaternion reads ~1e-5, the log feature ~0.01
    q = _yaw(np.array([0.001]))[0]
    o1, _ = v1.reset(options={"quaternion": q, "target_quaternion": [1, 0, 0, 0]})
    assert abs(o1[L.OBS_V1.error_log]).max() > 5e-3
    assert abs(o1[L.OBS_V1.error_quaternion][1:]).max() < 2e-5


def test_steering_env_torque_is_the_laws_for_any_action() -> None:
    env = gym.make("CMGSteering-v0", scenario="random").unwrapped
    cfg = env.config
    law = RegulatorPolicy(cfg, "pinv")
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=1)
    checked = 0
    for _ in range(300):
        action = rng.uniform(-3, 3, 1).astype(np.float32)  # out of range on purpose
        tau, decoded = law.torque(obs[None, : L.OBS_V1.size])
        c = physics.cmg_jacobian(decoded["gimbal_angles"], cfg.cluster)
        p = limit_gimbal_rates(pseudoinverse_rates(c, tau), cfg.cluster.max_gimbal_rate)
        sigma_before = info["gimbal_angles"].copy()
        obs, _, term, trunc, info = env.step(action)
        applied = info["gimbal_rates"]
        # the produced torque C sigma_dot equals the pinv law's C p to rounding
        c_true = physics.cmg_jacobian(sigma_before, cfg.cluster)
        np.testing.assert_allclose(
            c_true @ applied, c_true @ p[0], rtol=1e-6, atol=1e-6 * cfg.cluster.wheel_momentum
        )
        unsaturated = np.max(np.abs(pseudoinverse_rates(c, tau))) < cfg.cluster.max_gimbal_rate
        if unsaturated:
            np.testing.assert_allclose(c[0] @ applied, tau[0], rtol=1e-6, atol=1e-3)
            checked += 1
        np.testing.assert_allclose(info["commanded_torque"], tau[0])
        assert np.max(np.abs(applied)) <= cfg.cluster.max_gimbal_rate * (1 + 1e-12)
        if term or trunc:
            break
    assert checked > 100


def _random_rows(rng: np.random.Generator, n: int, cfg: SlewConfigV1) -> tuple[np.ndarray, ...]:
    """Kernel output rows at random states: attitudes and targets anywhere (exactly on
    target too), body rates from 0 past the observation bound, gimbal angles far from the
    start, and m down to singular states."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qt = rng.normal(size=(n, 4))
    qt /= np.linalg.norm(qt, axis=1, keepdims=True)
    qt[: n // 8] = q[: n // 8]  # zero error
    omega = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-8, 0.5, (n, 1))
    omega[n // 8 : n // 4] = 0.0  # at rest
    sigma = rng.uniform(-30, 30, (n, 4))
    sigma[-n // 8 :] = [-np.pi / 2, 0, np.pi / 2, 0]  # the elliptic singular state, m = 0
    x = np.concatenate([q, omega, sigma], axis=1)
    y, obs = K.measure(x, qt, rng.uniform(0, 200, n), model=cfg.kernel_model)
    sigma0 = rng.uniform(-np.pi, np.pi, (n, 4))
    sigma0[: n // 16] = sigma[: n // 16]  # back home
    return y, obs, sigma0


@pytest.mark.parametrize("terminate", [None, 0.2])
def test_compiled_v1_step_equals_the_numpy_reference(terminate: float | None) -> None:
    # bit for bit where numpy's log1p is libm's, as on this project's machines (numpy
    # takes SVML's on AVX-512 machines: then to an ulp of the features)
    cfg = SlewConfigV1(terminate_on_singularity=terminate, smoothness_weight=0.3)
    rng = np.random.default_rng(7)
    n = 4000
    y, obs0, sigma0 = _random_rows(rng, n, cfg)
    # the measured rows: the truth moved (a different row of the same kind)
    y_seen = np.roll(y, 1, axis=0)
    probe = np.abs(y[:, L.ERR_ANGLE]) * 1e3
    libm = np.array_equal(np.log1p(probe), np.array([math.log1p(v) for v in probe]))
    check = np.testing.assert_array_equal if libm else (
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-15, atol=1e-15)
    )  # fmt: skip
    action = rng.uniform(-1.5, 1.5, (n, 4)).astype(np.float32)  # out of range on purpose
    previous = np.clip(rng.uniform(-1.5, 1.5, (n, 4)), -1, 1)
    steps = rng.integers(0, cfg.max_steps + 2, n)
    obs, out, applied = transition.v1_step(cfg, y, obs0, sigma0, action, previous, steps, y_seen)
    a = np.clip(action, -1.0, 1.0).astype(np.float64)
    np.testing.assert_array_equal(applied, a)
    f = transition.v1_features(cfg, y, sigma0)
    ref = transition.v1_outcome(cfg, y, f, steps, a, previous)
    check(out.reward, ref.reward)
    np.testing.assert_array_equal(out.terminated, ref.terminated)
    np.testing.assert_array_equal(out.truncated, ref.truncated)
    assert list(out.reward_terms) == list(ref.reward_terms)
    for name, v in ref.reward_terms.items():
        check(out.reward_terms[name], v)
    ref_obs = transition.v1_observation(cfg, y_seen, obs0, transition.v1_features(
        cfg, y_seen, sigma0), a)  # fmt: skip
    check(obs, ref_obs)
    # the cases the states were drawn for are there: terminal steps, rest, zero error, home
    assert out.truncated.any() and (~out.truncated).any()
    if terminate is not None:
        assert out.terminated.any() and (~out.terminated).any()
        assert (out.reward_terms["termination"] < 0).any()
    assert (out.reward_terms["body_rate"] == 0).any() and (out.reward_terms["attitude"] == 0).any()
    assert (out.reward_terms["gimbal_return"] == 0).any()
    assert np.abs(obs[:, L.OBS_SIZE :]).max() == 1.0
    # without measured rows the observation is made of the truth
    obs_true, _, _ = transition.v1_step(cfg, y, obs0, sigma0, action, previous, steps)
    check(obs_true, transition.v1_observation(cfg, y, obs0, f, a))
    # one row as the single env takes it: Python scalars, the same values
    _, one, _ = transition.v1_step(
        cfg, y[:1], obs0[:1], sigma0[:1], action[:1], previous[:1], steps[:1], single=True
    )
    assert isinstance(one.reward, float) and one.reward == out.reward[0]
    assert one.reward_terms == {k: v[0] for k, v in out.reward_terms.items()}


def _steering_states(n: int, steps: int, seed: int) -> tuple[np.ndarray, object]:
    """v1 observations along random-action steering episodes (singular states included)."""
    envs = gym.make_vec("CMGSteering-v0", num_envs=n, scenario="random", horizon=100.0)
    obs, _ = envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = [obs[:, : L.OBS_V1.size]]
    for _ in range(steps):
        obs, *_ = envs.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
        rows.append(obs[:, : L.OBS_V1.size])
    return np.concatenate(rows), envs.unwrapped.law


def test_compiled_steering_law_equals_the_numpy_law_and_keeps_the_torque() -> None:
    from cmg_gym.config import decode_observation

    obs, law = _steering_states(32, 200, 3)
    cluster = law.config.cluster
    got, ref = law.command(obs), law.reference_command(obs)
    sigma = decode_observation(obs)["gimbal_angles"]
    m = physics.singularity_measure(sigma, cluster.pyramid_angle)
    assert m.min() < 1e-3 < np.median(m)  # near-singular states are among them
    np.testing.assert_allclose(got.torque, ref.torque, rtol=1e-12, atol=1e-12)
    err = np.abs(got.rates - ref.rates).max(axis=1)
    # 1e-12 rad/s; closer to singular states both solves lose digits as the conditioning
    # of C C^T grows (~1/m): there the two agree to that (measured: err * m <= 3e-16)
    assert err[m >= 1e-4].max() <= 1e-12
    assert (err * m).max() <= 1e-15
    np.testing.assert_allclose(got.null_vector, ref.null_vector, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got.measure_slope, ref.measure_slope, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got.base, ref.base, rtol=0, atol=1e-13)
    ok = m >= 1e-4
    np.testing.assert_allclose(got.lower[ok], ref.lower[ok], rtol=1e-11)
    np.testing.assert_allclose(got.upper[ok], ref.upper[ok], rtol=1e-11)
    # for any action, in range or not: the rates add null motion only, so C rates = C p
    rng = np.random.default_rng(0)
    c = physics.cmg_jacobian(sigma, cluster)
    for action in (rng.uniform(-3, 3, (len(obs), 1)), np.full((len(obs), 1), 1.0)):
        rates, s = law.rates(got, action)
        ref_rates, ref_s = law.reference_rates(ref, action)
        assert np.abs(rates - ref_rates).max(axis=1)[ok].max() <= 1e-12
        produced = np.einsum("nij,nj->ni", c, rates)
        law_torque = np.einsum("nij,nj->ni", c, got.rates)
        scale = cluster.wheel_momentum * cluster.max_gimbal_rate
        assert np.abs(produced - law_torque).max() <= 64 * np.finfo(float).eps * scale
        assert np.abs(rates).max() <= cluster.max_gimbal_rate * (1 + 1e-12)
        assert np.all((got.lower <= s) & (s <= got.upper))
    # the steering observation packs the command (float32 of the same numbers)
    previous = rng.uniform(-1, 1, len(obs))
    h, rate = cluster.wheel_momentum, cluster.max_gimbal_rate
    expected = np.concatenate([
        obs, got.null_vector, np.clip(got.measure_slope, -8.0, 8.0)[:, None],
        got.rates / rate, np.clip(got.torque / (h * rate), -4.0, 4.0), previous[:, None],
    ], axis=-1).astype(np.float32)  # fmt: skip
    np.testing.assert_array_equal(law.observation(obs, got, previous), expected)


def test_steering_episodes_with_the_numpy_law_are_the_same_episodes() -> None:
    # the compiled law's rounding (above) does not grow along an episode
    def run(reference: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
        env = gym.make("CMGSteering-v0", scenario="random").unwrapped
        if reference:
            env.law.command, env.law.rates = env.law.reference_command, env.law.reference_rates
        rng = np.random.default_rng(seed)
        _, info = env.reset(seed=seed)
        angles, rewards = [info["gimbal_angles"]], []
        for _ in range(400):
            _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
            angles.append(info["gimbal_angles"])
            rewards.append(r)
            if term or trunc:
                break
        return np.array(angles), np.array(rewards)

    for seed in (0, 7):
        (a, r), (a_ref, r_ref) = run(False, seed), run(True, seed)
        assert len(r) == 400
        np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-11)


def test_compiled_v1_serial_and_threaded_variants_give_the_same_bits() -> None:
    from cmg_gym import kernel_v1

    cfg = SlewConfigV1(terminate_on_singularity=0.2)
    rng = np.random.default_rng(3)
    n = 700  # several blocks and a short last one
    y, obs0, sigma0 = _random_rows(rng, n, cfg)
    action = rng.uniform(-1.5, 1.5, (n, 4))
    previous = rng.uniform(-1, 1, (n, 4))
    outs = []
    for variant in (kernel_v1._chooser.serial, kernel_v1._chooser.parallel):
        out = (np.empty((n, 32), np.float32), np.empty((n, 7)), np.empty(n), np.empty((n, 4)),
               np.empty(n, bool))  # fmt: skip
        variant(y, np.roll(y, 1, axis=0), True, obs0, sigma0, action, previous, cfg.v1_params,
                *out)  # fmt: skip
        outs.append(out)
    for a, b in zip(*outs, strict=True):
        np.testing.assert_array_equal(a, b)


def test_fused_v1_step_is_the_kernel_then_the_v1_rows_bit_for_bit() -> None:
    from cmg_gym import kernel_v1

    cfg = SlewConfigV1()
    model = cfg.kernel_model
    rng = np.random.default_rng(5)
    n = 700
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x = np.concatenate([q, rng.normal(size=(n, 3)) * 1e-2, rng.uniform(-4, 4, (n, 4))], axis=1)
    qt = rng.normal(size=(n, 4))
    qt /= np.linalg.norm(qt, axis=1, keepdims=True)
    time = rng.uniform(0, 200, n)
    action = rng.uniform(-1.5, 1.5, (n, 4)).astype(np.float32)
    sigma0, previous = rng.uniform(-3, 3, (n, 4)), rng.uniform(-1, 1, (n, 4))
    x_ref, y_ref, obs0 = K.step(x, action, qt, time, model=model)
    obs_ref, out_ref, applied_ref = transition.v1_step(
        cfg, y_ref, obs0, sigma0, action, previous, np.zeros(n, dtype=np.int64)
    )
    args = (x, action, qt, time, K.NO_TORQUE, model.substeps, model.phys, model.params,
            model.axes, model.gimbal, K.NO_RATES)  # fmt: skip
    for variant in (kernel_v1._step_chooser.serial, kernel_v1._step_chooser.parallel):
        x_new, applied = np.empty_like(x), np.empty((n, 4))
        out = (np.empty((n, 32)), np.empty((n, 18), np.float32), sigma0, previous, cfg.v1_params,
               np.empty((n, 32), np.float32), np.empty((n, 7)), np.empty(n), applied,
               np.empty(n, bool))  # fmt: skip
        assert variant(*args, x_new, *out) == 0
        y, _, _, _, _, obs, terms, reward, _, terminated = out
        np.testing.assert_array_equal(x_new, x_ref)
        np.testing.assert_array_equal(y, y_ref)
        np.testing.assert_array_equal(obs, obs_ref)
        np.testing.assert_array_equal(reward, out_ref.reward)
        np.testing.assert_array_equal(terminated, out_ref.terminated)
        np.testing.assert_array_equal(applied, applied_ref)
        for j, name in enumerate(transition.V1_TERM_NAMES):
            np.testing.assert_array_equal(terms[:, j], out_ref.reward_terms[name])
    # a NaN action raises and leaves the inputs alone
    bad = action.copy()
    bad[3, 1] = np.nan
    before = (x.copy(), previous.copy())
    with pytest.raises(ValueError, match="row 3"):
        kernel_v1.step(x, bad, qt, time, model, K.NO_TORQUE, sigma0, previous, cfg.v1_params,
                       np.empty_like(x), np.empty((n, 4)))  # fmt: skip
    np.testing.assert_array_equal(x, before[0])
    np.testing.assert_array_equal(previous, before[1])


def test_compiled_steering_law_serial_and_threaded_variants_give_the_same_bits() -> None:
    from baselines import steering_kernel

    obs, law = _steering_states(8, 60, 4)
    outs = []
    for variant in (steering_kernel._chooser.serial, steering_kernel._chooser.parallel):
        out = np.empty((len(obs), steering_kernel.COMMAND_SIZE))
        variant(obs, law.params, out)
        outs.append(out)
    assert len(obs) > 300  # several blocks
    np.testing.assert_array_equal(outs[0], outs[1])


@pytest.mark.parametrize("num_envs", [None, 1, 3])
def test_steering_envs_check_actions_before_stepping(num_envs: int | None) -> None:
    if num_envs is None:
        env = gym.make("CMGSteering-v0").unwrapped
        shape = (1,)
    else:
        env = gym.make_vec("CMGSteering-v0", num_envs=num_envs)
        shape = (num_envs, 1)
    env.reset(seed=0)
    before = env.inner.unwrapped._batch.x.copy()
    bad = np.zeros(shape)
    bad.flat[-1] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        env.step(bad)
    with pytest.raises(ValueError, match="expected shape"):
        env.step(np.zeros((*shape, 2)))
    with pytest.raises(ValueError, match="real numbers"):
        env.step(np.full(shape, "a"))
    np.testing.assert_array_equal(env.inner.unwrapped._batch.x, before)
    out = env.step(np.zeros(shape, dtype=np.float32))  # and a good one steps
    assert np.all(np.isfinite(out[1]))
