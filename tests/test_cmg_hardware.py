"""CMG mounting misalignment (``model_uncertainty.misalignment_deg``) and gimbal inertia with a
torque-limited motor (``actuator.gimbal_inertia``, ``max_gimbal_torque``), issue 27: off is
the nominal env bit for bit; on, each is checked against an independent computation (the
tilted torque with scipy's rotations, the rate loop's closed form, conservation of the total
momentum with the gimbals' own); bad values are refused naming the field and its bound."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import cmg_gym  # noqa: F401
from cmg_gym import physics
from cmg_gym.params import Spacecraft
from tests import v0_digest

H = 542.32
DELTA = math.radians(15.0)


def _paper_columns(sigma: np.ndarray, delta: float = DELTA) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (3) written out: each CMG's unit momentum (3, 4) and its derivative in sigma."""
    cd, sd = math.cos(delta), math.sin(delta)
    s, c = np.sin(sigma), np.cos(sigma)
    u = np.array([
        [-cd * s[0], -c[1], cd * s[2], c[3]],
        [c[0], -cd * s[1], -c[2], cd * s[3]],
        [sd * s[0], sd * s[1], sd * s[2], sd * s[3]],
    ])  # fmt: skip
    du = np.array([
        [-cd * c[0], s[1], cd * c[2], -s[3]],
        [-s[0], -cd * c[1], s[2], cd * c[3]],
        [sd * c[0], sd * c[1], sd * c[2], sd * c[3]],
    ])  # fmt: skip
    return u, du


def _gimbal_axes(delta: float = DELTA) -> np.ndarray:
    """Each CMG's gimbal axis (3, 4): d(u_i)/d(sigma_i) x ... = u(0) x du(0), by hand."""
    u, du = _paper_columns(np.zeros(4), delta)
    return np.cross(u, du, axis=0)


def _run(env: gym.Env, actions: np.ndarray, seed: int = 0, options: dict | None = None) -> list:
    obs, info = env.reset(seed=seed, options=options)
    out = [dict(info, obs=obs)]
    for a in actions:
        obs, _, te, tr, info = env.step(a)
        out.append(dict(info, obs=obs))
        if te or tr:
            break
    return out


# -- off: the nominal env ----------------------------------------------------------------


RECORDED_ENVS = json.loads((Path(__file__).parent / "data" / "env_digest.json").read_text())
ZERO_FIELDS = {
    "model_uncertainty": {"misalignment_deg": 0.0},
    "actuator": {"gimbal_inertia": 0.0, "max_gimbal_torque": 0.0, "rate_loop_bandwidth": 7.0},
}


@pytest.mark.parametrize("feature", sorted(ZERO_FIELDS))
@pytest.mark.parametrize("env_id", ["CMGSlew-v0", "CMGSlew-v1"])
def test_zero_misalignment_and_gimbal_inertia_keep_the_recorded_digests(
    env_id: str, feature: str
) -> None:
    """The recorded task-feature cases (commit 90792fe, before these fields existed) with
    the new fields added at zero: the same trajectories, bit for bit."""
    case = f"feature_{feature}"
    kwargs = dict(v0_digest.ENV_CASES[env_id][case])
    kwargs[feature] = {**kwargs[feature], **ZERO_FIELDS[feature]}
    got = v0_digest.case_digests(env_id, case, kwargs)
    assert got == {key: RECORDED_ENVS[key] for key in got}


# -- misalignment -----------------------------------------------------------------------


def test_misalignment_turns_each_cmg_torque_by_its_rotation() -> None:
    """From rest over a short interval ``I omega(dt) = -sum_i R_i h du_i sigma_dot_i dt``
    (Eq. 14 at omega = 0), with ``R_i`` built by scipy from the reported rotation vectors."""
    dt = 1e-3
    env = gym.make("CMGSlew-v0", dt=dt, substeps=1,
                   model_uncertainty={"misalignment_deg": 4.0})  # fmt: skip
    sigma0 = np.array([0.3, -1.1, 2.0, 0.7])
    _, info = env.reset(seed=5, options={"gimbal_angles": sigma0, "omega": np.zeros(3)})
    rotvec = info["task"]["misalignment_deg"]
    assert rotvec.shape == (4, 3)
    tilt = np.linalg.norm(rotvec, axis=1)
    assert np.all(tilt > 0.05) and np.all(tilt <= 4.0)
    rot = Rotation.from_rotvec(np.radians(rotvec)).as_matrix()  # (4, 3, 3)
    u, du = _paper_columns(sigma0)
    # the truth's CMG momentum is the tilted cluster's
    np.testing.assert_allclose(
        info["cmg_momentum"], H * np.einsum("iab,bi->a", rot, u), rtol=0, atol=1e-11 * H
    )
    rates = np.array([1.0, -0.5, 0.25, 0.8])
    _, _, _, _, info1 = env.step(rates / 2.0)
    inertia = Spacecraft().inertia
    torque_tilted = H * np.einsum("iab,bi,i->a", rot, du, rates)
    torque_ideal = H * du @ rates
    measured = -inertia @ info1["omega"] / dt
    # O(rate dt) from the gimbals' turn over the interval: 1e-3 of the torque
    tol = 2e-3 * np.linalg.norm(torque_tilted)
    assert np.linalg.norm(measured - torque_tilted) < tol
    assert np.linalg.norm(measured - torque_ideal) > 5 * tol  # the tilt is what is seen


def test_misaligned_env_conserves_momentum_and_observes_the_ideal_pyramid() -> None:
    env = gym.make("CMGSlew-v0", scenario="random", model_uncertainty={
        "misalignment_deg": 1.0, "pyramid_angle_deg": 1.0})  # fmt: skip
    rng = np.random.default_rng(3)
    hist = _run(env, rng.uniform(-0.1, 0.1, (200, 4)).astype(np.float32), seed=2)
    task = hist[0]["task"]
    rot = Rotation.from_rotvec(np.radians(task["misalignment_deg"])).as_matrix()
    delta = math.radians(task["pyramid_angle_deg"])
    h0 = hist[0]["total_momentum_inertial"]
    for rec in hist[1:]:
        sigma = rec["gimbal_angles"]
        u, du = _paper_columns(sigma, delta)
        h_true = H * np.einsum("iab,bi->a", rot, u)
        np.testing.assert_allclose(rec["cmg_momentum"], h_true, rtol=0, atol=1e-10 * H)
        assert np.linalg.norm(rec["total_momentum_inertial"] - h0) < 1e-6 * H
        # the observation's m is the untilted pyramid's at the true angles (float32)
        m_ideal = np.linalg.det(du @ du.T)
        assert rec["obs"][15] == pytest.approx(m_ideal, abs=1e-6)
        assert rec["singularity_measure"] == pytest.approx(m_ideal, abs=1e-12)
    # with the ideal cluster the same states would not conserve momentum
    last = hist[-1]
    u, _ = _paper_columns(last["gimbal_angles"], delta)
    wrong = physics.total_momentum_inertial(
        last["quaternion"], last["omega"], H * u.sum(axis=1), Spacecraft().inertia
    )
    assert np.linalg.norm(wrong - h0) > 1e-3 * H


# -- gimbal inertia and motor --------------------------------------------------------------

BIG = Spacecraft(inertia=np.diag([1e10, 1.2e10, 1.1e10]))
"""A body so heavy that the gimbals' reaction barely moves it: the rate loop alone."""


def _gimbal_env(**actuator: float) -> gym.Env:
    return gym.make("CMGSlew-v0", dt=0.1, substeps=4, horizon=20.0, spacecraft=BIG,
                    actuator=actuator).unwrapped  # fmt: skip


def test_rate_loop_follows_the_command_as_a_first_order_lag() -> None:
    k = 3.0
    env = _gimbal_env(gimbal_inertia=2.0, rate_loop_bandwidth=k)
    command = np.array([0.5, -0.25, 1.0, 0.1], dtype=np.float32)
    hist = _run(env, np.tile(command, (60, 1)), options={"omega": np.zeros(3)})
    t = np.array([rec["time"] for rec in hist])
    rates = np.array([rec["gimbal_rates"] for rec in hist])
    r = 2.0 * command.astype(np.float64)
    predicted = r * (1.0 - np.exp(-k * t))[:, None]
    np.testing.assert_allclose(rates, predicted, rtol=0, atol=1e-5)
    angles = np.array([rec["gimbal_angles"] for rec in hist])
    swept = r * (t - (1.0 - np.exp(-k * t)) / k)[:, None]
    np.testing.assert_allclose(angles - angles[0], swept, rtol=0, atol=1e-5)


def test_torque_limit_slows_the_reached_rate_as_the_saturated_loop_predicts() -> None:
    """Saturated, ``J v_dot = u_max`` (the load ``h gt . omega`` ~ 0 on the heavy body): a ramp
    at ``u_max / J`` until ``k (r - v) = u_max / J``, then the loop's exponential."""
    j, k, u_max = 2.0, 3.0, 1.0
    env = _gimbal_env(gimbal_inertia=j, rate_loop_bandwidth=k, max_gimbal_torque=u_max)
    free = _gimbal_env(gimbal_inertia=j, rate_loop_bandwidth=k)
    command = np.ones((100, 4), dtype=np.float32)
    hist = _run(env, command, options={"omega": np.zeros(3)})
    t = np.array([rec["time"] for rec in hist])
    rates = np.array([rec["gimbal_rates"] for rec in hist])
    r, ramp = 2.0, u_max / j
    v1 = r - ramp / k  # where the loop's demand falls below the limit
    t1 = v1 / ramp
    predicted = np.where(t < t1, ramp * t, r - (r - v1) * np.exp(-k * (t - t1)))
    # RK4 across the kink at t1 (once) and the body's 1e-6 reaction
    np.testing.assert_allclose(rates, predicted[:, None] * np.ones(4), rtol=0, atol=2e-4)
    fast = np.array([rec["gimbal_rates"] for rec in _run(free, command)])
    assert np.all(fast[10] > 1.85) and np.all(rates[10] < 0.51)  # at 1 s: 1.9 vs 0.5 rad/s


def test_gimbal_dynamics_conserve_the_total_momentum_with_the_gimbals_own() -> None:
    """ASTREX with a heavy gimbal, a saturating motor and bang-bang commands: the total
    momentum of the body, the rotors and the gimbals ``R^T (I omega + h sum u_i + J G v)``
    (computed here) stays that of the start; without ``J G v`` it would not."""
    j = 0.5
    env = gym.make("CMGSlew-v0", scenario="random", actuator={
        "gimbal_inertia": j, "rate_loop_bandwidth": 4.0, "max_gimbal_torque": 15.0})  # fmt: skip
    free = gym.make("CMGSlew-v0", scenario="random", actuator={
        "gimbal_inertia": j, "rate_loop_bandwidth": 4.0})  # fmt: skip
    rng = np.random.default_rng(4)
    bang = rng.choice([-1.0, 1.0], size=(120, 4)).repeat(2, axis=0).astype(np.float32)
    hist = _run(env, bang, seed=3)
    inertia, g = Spacecraft().inertia, _gimbal_axes()
    h0 = hist[0]["total_momentum_inertial"]
    gimbal_share = []
    for rec in hist[1:]:
        u, _ = _paper_columns(rec["gimbal_angles"])
        body = inertia @ rec["omega"] + H * u.sum(axis=1) + j * g @ rec["gimbal_rates"]
        total = physics.dcm(rec["quaternion"]).T @ body
        np.testing.assert_allclose(total, rec["total_momentum_inertial"], rtol=0, atol=1e-9 * H)
        # RK4 with the rates integrated (8 RK4 steps per interval for the nutation of the
        # saturated gimbals, 7 rad/s): measured 3.7e-5 h
        assert np.linalg.norm(total - h0) < 2e-4 * H
        gimbal_share.append(np.linalg.norm(j * g @ rec["gimbal_rates"]))
    assert max(gimbal_share) > 3 * 2e-4 * H  # the gimbals' momentum is not negligible
    limited = np.array([rec["gimbal_rates"] for rec in hist[1:]])
    unlimited = np.array([rec["gimbal_rates"] for rec in _run(free, bang, seed=3)[1:]])
    assert np.abs(limited - unlimited).max() > 0.1  # the limit does act


@pytest.mark.parametrize("lag", [0.0, 0.2])
@pytest.mark.parametrize("env_id", ["CMGSlew-v0", "CMGSlew-v1"])
def test_misalignment_and_gimbal_dynamics_batched_equal_single(env_id: str, lag: float) -> None:
    """Without a lag the single env takes the nominal fast path with the drawn model (the
    features act in the kernel alone), the batched env the task features' path: the same
    bits either way."""
    kwargs = {
        "scenario": "paper_yaw_offset",
        "horizon": 8.0,
        "model_uncertainty": {"inertia": 0.2, "misalignment_deg": 1.0},
        "actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": 15.0, "lag_time_constant": lag},
    }
    n, rng = 3, np.random.default_rng(0)
    envs = gym.make_vec(env_id, num_envs=n, **kwargs)
    singles = [gym.make(env_id, **kwargs).unwrapped for _ in range(n)]
    obs, info = envs.reset(seed=10)
    for i, e in enumerate(singles):
        o, inf = e.reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], o)
        np.testing.assert_array_equal(info["task"]["misalignment_deg"][i],
                                      inf["task"]["misalignment_deg"])  # fmt: skip
    ended = np.zeros(n, dtype=bool)
    for _ in range(40):  # episodes of 16 steps: two autoresets each
        a = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        obs, rew, term, trunc, info = envs.step(a)
        for i, e in enumerate(singles):
            if ended[i]:
                o, inf = e.reset()
                r = 0.0
            else:
                o, r, _, _, inf = e.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            np.testing.assert_array_equal(info["gimbal_rates"][i], inf["gimbal_rates"])
            assert rew[i] == r
        ended = term | trunc


# -- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"model_uncertainty": {"misalignment_deg": -0.5}},
         r"model_uncertainty\.misalignment_deg: must lie in \[0, 10\] deg, got -0\.5"),
        ({"model_uncertainty": {"misalignment_deg": math.nan}},
         r"model_uncertainty\.misalignment_deg: must lie in \[0, 10\] deg \(finite\), got nan"),
        ({"model_uncertainty": {"misalignment_deg": 12.0}},
         r"model_uncertainty\.misalignment_deg: must lie in \[0, 10\] deg, got 12"),
        ({"actuator": {"gimbal_inertia": -1.0}},
         r"actuator\.gimbal_inertia: must be >= 0 kg m\^2, got -1"),
        ({"actuator": {"gimbal_inertia": math.nan}},
         r"actuator\.gimbal_inertia: must be >= 0 kg m\^2 \(finite\), got nan"),
        ({"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": -2.0}},
         r"actuator\.max_gimbal_torque: must be >= 0 N m, got -2"),
        ({"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": math.nan}},
         r"actuator\.max_gimbal_torque: must be >= 0 N m \(finite\), got nan"),
        ({"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": math.inf}},
         r"actuator\.max_gimbal_torque: must be >= 0 N m \(finite\), got inf"),
        ({"actuator": {"gimbal_inertia": 0.5, "rate_loop_bandwidth": math.nan}},
         r"actuator\.rate_loop_bandwidth: must be >= 0 rad/s \(finite\), got nan"),
        ({"actuator": {"gimbal_inertia": 0.5, "rate_loop_bandwidth": 0.0}},
         r"actuator\.rate_loop_bandwidth: must be > 0 rad/s with gimbal_inertia > 0"),
        ({"actuator": {"max_gimbal_torque": 5.0}},
         r"actuator\.max_gimbal_torque: a torque limit needs gimbal_inertia > 0"),
        ({"actuator": {"gimbal_inertia": 5000.0}},
         r"actuator\.gimbal_inertia: must be < 2951 kg m\^2"),
        ({"actuator": {"gimbal_inertia": 1e-6, "max_gimbal_torque": 5.0}},
         r"actuator\.gimbal_inertia, rate_loop_bandwidth, max_gimbal_torque: .* needs 9984 RK4 "
         r"steps per interval, at most 1000"),
    ],
)  # fmt: skip
def test_bad_misalignment_inertia_or_torque_limit_is_refused_naming_field_and_bound(
    kwargs: dict, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        gym.make("CMGSlew-v0", **kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make_vec("CMGSlew-v0", num_envs=2, **kwargs)


def test_gimbal_dynamics_with_misalignment_match_an_independent_integration() -> None:
    """The env's kernel against scipy's DOP853 on the equations written here from scratch
    (tilted axes from scipy's rotations, Eq. 3 by hand): body, rotors and gimbals of 0.5
    kg m^2 with the rate loop, commands held over each 0.1 s interval."""
    from scipy.integrate import solve_ivp

    j, k, dt = 0.5, 4.0, 0.1
    # 8 substeps: RK4's own error (4th order, measured 17x per halving) below the bounds
    env = gym.make("CMGSlew-v0", dt=dt, substeps=8, model_uncertainty={"misalignment_deg": 3.0},
                   actuator={"gimbal_inertia": j, "rate_loop_bandwidth": k}).unwrapped  # fmt: skip
    _, info = env.reset(seed=1)
    rot = Rotation.from_rotvec(np.radians(info["task"]["misalignment_deg"])).as_matrix()
    u0, du0 = _paper_columns(np.zeros(4))
    ks = np.einsum("iab,bi->ai", rot, du0)  # sin coefficient: the derivative at sigma = 0
    kc = np.einsum("iab,bi->ai", rot, u0)  # cos coefficient: the momentum at sigma = 0
    g = np.cross(kc, ks, axis=0)
    inertia = Spacecraft().inertia
    eff_inv = np.linalg.inv(inertia - j * g @ g.T)

    def rhs(_t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        q, w, s, v = y[:4], y[4:7], y[7:11], y[11:]
        u = ks * np.sin(s) + kc * np.cos(s)
        du = ks * np.cos(s) - kc * np.sin(s)
        force = j * k * (r - v)  # unsaturated: motor plus load
        body = inertia @ w + H * u.sum(axis=1) + j * g @ v
        w_dot = eff_inv @ (-np.cross(w, body) - H * du @ v - g @ force)
        return np.concatenate([physics.quaternion_rate(q, w), w_dot, v, force / j - g.T @ w_dot])

    y = np.concatenate([info["quaternion"], info["omega"], info["gimbal_angles"], np.zeros(4)])
    rng = np.random.default_rng(7)
    for a in rng.uniform(-0.3, 0.3, (40, 4)).astype(np.float32):
        *_, info = env.step(a)
        r = 2.0 * a.astype(np.float64)
        y = solve_ivp(rhs, (0.0, dt), y, args=(r,), rtol=1e-11, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(info["gimbal_angles"], y[7:11], rtol=0, atol=1e-8)
    np.testing.assert_allclose(info["gimbal_rates"], y[11:], rtol=0, atol=4e-8)
    np.testing.assert_allclose(info["omega"], y[4:7], rtol=0, atol=3e-10)
    assert np.abs(np.abs(info["quaternion"] @ y[:4]) - 1.0) < 1e-12
