"""Properties that hold for every input, searched by hypothesis.

Over random gimbal angles, pyramid angles, wheel momenta, inertias (symmetric
positive definite: a random rotation of principal moments that satisfy the
triangle inequality), initial states and gimbal-rate sequences:

* the cofactor null vector: ``C n = 0`` and ``n . n = det(C C^T)`` (Cauchy-Binet);
* the singularity measure lies in ``[0, (4/3)^3]`` (trace of ``Cn Cn^T`` is 4, AM-GM);
* the env never produces NaN or inf, its observations stay in its observation
  space and its quaternion stays unit, for any in-range action sequence;
* total inertial momentum is conserved, to the accuracy the step size allows:
  RK4's error depends on how far the gimbals and the body turn per substep, so
  each bound below comes with the step, rate range and start it holds for, and
  the worst drift a targeted search (``hypothesis.target``) found there;
* ``make_vec`` == ``make``: each sub-env of the batched env reproduces the single
  env reset with ``seed + i``, bit for bit, across autoresets.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from hypothesis import assume, given, settings, target
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import cmg_gym  # noqa: F401 (registers CMGSlew-v0)
from cmg_gym import physics
from cmg_gym.params import CMGCluster, Spacecraft

PROPERTY_SETTINGS = settings(max_examples=300, deadline=None)
ENV_SETTINGS = settings(max_examples=100, deadline=None)

finite = {"allow_nan": False, "allow_infinity": False}
gimbal_angles = arrays(np.float64, 4, elements=st.floats(-10.0, 10.0, **finite))
pyramid_angles = st.floats(math.radians(1.0), math.radians(89.0))
wheel_momenta = st.floats(1.0, 5000.0)
actions = arrays(np.float64, 4, elements=st.floats(-1.0, 1.0, **finite))


@st.composite
def unit_quaternions(draw: st.DrawFn) -> np.ndarray:
    q = draw(arrays(np.float64, 4, elements=st.floats(-1.0, 1.0, **finite)))
    assume(np.linalg.norm(q) > 0.1)
    return q / np.linalg.norm(q)


@st.composite
def inertias(draw: st.DrawFn) -> np.ndarray:
    """``R^T diag(J) R``: principal moments of ASTREX's order (5e3 to 3e4 kg m^2)
    obeying the triangle inequality of a rigid body, in a random orientation."""
    j1 = draw(st.floats(5e3, 3e4))
    j2 = draw(st.floats(5e3, 3e4))
    j3 = draw(st.floats(max(5e3, abs(j1 - j2)), min(3e4, j1 + j2)))
    r = physics.dcm(draw(unit_quaternions()))
    return r.T @ np.diag([j1, j2, j3]) @ r


@st.composite
def rate_sequences(draw: st.DrawFn, scale: float = 1.0) -> tuple[np.ndarray, int]:
    """A list of 1 to 20 actions, each held for ``hold`` control intervals, cycled."""
    seq = draw(st.lists(actions, min_size=1, max_size=20))
    hold = draw(st.integers(1, 10))
    return scale * np.array(seq), hold


def _action(seq: tuple[np.ndarray, int], k: int) -> np.ndarray:
    a, hold = seq
    return a[(k // hold) % len(a)]


# -- the cluster ---------------------------------------------------------------


@PROPERTY_SETTINGS
@given(sigma=gimbal_angles, delta=pyramid_angles, h=wheel_momenta)
def test_null_vector_is_in_the_null_space_and_its_norm_is_the_gram_determinant(
    sigma: np.ndarray, delta: float, h: float
) -> None:
    cluster = CMGCluster(wheel_momentum=h, pyramid_angle=delta)
    c = physics.cmg_jacobian(sigma, cluster)
    n = physics.null_vector(c)
    # n is cubic in C, C n quartic: compare at the scale of h^4
    np.testing.assert_allclose(c @ n, 0.0, atol=1e-12 * h**4)
    gram = np.linalg.det(c @ c.T)
    np.testing.assert_allclose(n @ n, gram, rtol=1e-9, atol=1e-12 * h**6)


@PROPERTY_SETTINGS
@given(sigma=gimbal_angles, delta=pyramid_angles)
def test_singularity_measure_is_in_zero_to_four_thirds_cubed(
    sigma: np.ndarray, delta: float
) -> None:
    m = float(physics.singularity_measure(sigma, delta))
    assert -1e-14 <= m <= (4.0 / 3.0) ** 3 + 1e-12
    cn = physics.unit_jacobian(sigma, delta)
    # trace(Cn Cn^T) = sum of the four unit columns' squares = 4, the AM-GM premise
    assert abs(np.trace(cn @ cn.T) - 4.0) < 1e-12
    # and m is the null vector's squared norm (Cauchy-Binet, unit wheel momentum)
    n = physics.null_vector(cn)
    assert abs(m - n @ n) <= 1e-12


# -- the env -------------------------------------------------------------------


def _env(
    inertia: np.ndarray, delta: float, dt: float = 0.5, substeps: int = 2, **kwargs
) -> gym.Env:
    return gym.make(
        "CMGSlew-v0",
        spacecraft=Spacecraft(inertia),
        cluster=CMGCluster(pyramid_angle=delta),
        dt=dt,
        substeps=substeps,
        **kwargs,
    )


def _reset(env: gym.Env, q: np.ndarray, omega: np.ndarray, sigma: np.ndarray) -> dict:
    options = {"quaternion": q, "omega": omega, "gimbal_angles": sigma, "target_quaternion": q}
    return env.reset(seed=0, options=options)[1]


@ENV_SETTINGS
@given(
    inertia=inertias(),
    delta=pyramid_angles,
    q=unit_quaternions(),
    omega=arrays(np.float64, 3, elements=st.floats(-0.5, 0.5, **finite)),
    sigma=gimbal_angles,
    dt=st.sampled_from([0.1, 0.5, 1.0]),
    substeps=st.integers(1, 4),
    seq=rate_sequences(),
)
def test_env_stays_finite_in_its_spaces_with_a_unit_quaternion(
    inertia: np.ndarray,
    delta: float,
    q: np.ndarray,
    omega: np.ndarray,
    sigma: np.ndarray,
    dt: float,
    substeps: int,
    seq: tuple[np.ndarray, int],
) -> None:
    # Every configuration and start the env accepts stays finite; what it refuses (the
    # integrator's documented bounds, cmg_gym.config) is not generated.
    try:
        env = _env(inertia, delta, dt=dt, substeps=substeps, horizon=100.0)
        _reset(env, q, omega, sigma)
    except ValueError:
        assume(False)
    space = env.observation_space
    truncated, k = False, 0
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(_action(seq, k).astype(np.float32))
        k += 1
        assert space.contains(obs), obs
        assert math.isfinite(reward)
        for key in ("quaternion", "omega", "gimbal_angles", "cmg_momentum"):
            assert np.all(np.isfinite(info[key])), key
        assert abs(np.linalg.norm(info["quaternion"]) - 1.0) < 1e-12
    assert k == math.ceil(100.0 / dt - 1e-9)


def _momentum_drift(
    inertia: np.ndarray,
    delta: float,
    q: np.ndarray,
    omega: np.ndarray,
    sigma: np.ndarray,
    seq: tuple[np.ndarray, int],
    substeps: int,
) -> float:
    """Largest |H(t) - H(0)| / h over a 150 s episode at dt = 0.5 s."""
    env = _env(inertia, delta, substeps=substeps, horizon=150.0)
    h0 = _reset(env, q, omega, sigma)["total_momentum_inertial"].copy()
    drift, truncated, k = 0.0, False, 0
    while not truncated:
        _, _, _, truncated, info = env.step(_action(seq, k))
        k += 1
        drift = max(drift, float(np.linalg.norm(info["total_momentum_inertial"] - h0)))
    drift /= env.unwrapped.config.cluster.wheel_momentum
    # Steer the search toward the largest drift, so the bound meets its worst cases.
    target(drift, label="momentum drift / h")
    return drift


_momentum_cases = {
    "inertia": inertias(),
    "delta": pyramid_angles,
    "q": unit_quaternions(),
    "omega": arrays(np.float64, 3, elements=st.floats(-0.05, 0.05, **finite)),
    "sigma": gimbal_angles,
}


_from_rest = {**_momentum_cases, "omega": st.just(np.zeros(3)), "sigma": st.just(np.zeros(4))}


@ENV_SETTINGS
@given(**_from_rest, seq=rate_sequences(scale=0.02))
def test_momentum_conserved_from_rest_at_the_default_step_for_slow_gimbals(**case) -> None:
    # The paper's start (at rest, gimbals at 0, H = 0), |sigma_dot| <= 0.04 rad/s,
    # dt = 0.5 s in 2 substeps: worst found by a 400-example targeted search 1e-8 h
    # (1.6e-9 h with the ASTREX inertia and pyramid).
    assert _momentum_drift(**case, substeps=2) < 1e-7


@ENV_SETTINGS
@given(**_momentum_cases, seq=rate_sequences())
def test_momentum_conserved_with_fine_substeps_at_full_gimbal_rate(**case) -> None:
    # Any start, |sigma_dot| <= 2 rad/s, dt = 0.5 s in 32 substeps: worst found 3e-7 h.
    assert _momentum_drift(**case, substeps=32) < 1e-5


@ENV_SETTINGS
@given(**_momentum_cases, seq=rate_sequences())
def test_momentum_drift_at_the_default_step_and_full_gimbal_rate_is_bounded(**case) -> None:
    # The default step is coarse for 2 rad/s (1 rad of gimbal travel per interval) and
    # for the ~0.4 rad/s body rates that random gimbal angles (up to 3.9 h stored) can
    # leave: worst found 5e-3 h (9e-4 h from rest with ASTREX; 2e-4 h at 0.04 rad/s).
    assert _momentum_drift(**case, substeps=2) < 2e-2


@ENV_SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    num_envs=st.integers(1, 4),
    scenario=st.sampled_from(["paper", "paper_yaw_offset", "random"]),
    horizon=st.sampled_from([1.0, 2.5, 4.0]),
    steps=st.integers(1, 20),
    action_list=st.lists(actions, min_size=1, max_size=20),
)
def test_batched_env_equals_single_envs_seeded_seed_plus_i(
    seed: int,
    num_envs: int,
    scenario: str,
    horizon: float,
    steps: int,
    action_list: list[np.ndarray],
) -> None:
    venv = gym.make_vec("CMGSlew-v0", num_envs=num_envs, scenario=scenario, horizon=horizon)
    singles = [gym.make("CMGSlew-v0", scenario=scenario, horizon=horizon) for _ in range(num_envs)]
    vobs, _ = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(vobs[i], env.reset(seed=seed + i)[0])
    ended = np.zeros(num_envs, dtype=bool)
    for k in range(steps):
        a = np.array([action_list[(k + i) % len(action_list)] for i in range(num_envs)])
        a = a.astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(a)
        for i, env in enumerate(singles):
            # Gymnasium's next-step autoreset: the step after an episode's end resets it.
            if ended[i]:
                obs, info = env.reset()
                rew, term, trunc = 0.0, False, False
            else:
                obs, rew, term, trunc, info = env.step(a[i])
            np.testing.assert_array_equal(vobs[i], obs)
            assert (vrew[i], vterm[i], vtrunc[i]) == (rew, term, trunc)
            np.testing.assert_array_equal(vinfo["omega"][i], info["omega"])
            np.testing.assert_array_equal(vinfo["gimbal_angles"][i], info["gimbal_angles"])
        ended = vterm | vtrunc
