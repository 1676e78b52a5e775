"""Physics core against independent derivations: finite differences, closed forms,
Cauchy-Binet, and an adaptive ODE solver on the numpy form of Eqs. (12) and (14)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cmg_gym import kernel as K
from cmg_gym import layout as L
from cmg_gym import physics
from cmg_gym.config import SlewConfig
from cmg_gym.params import CMGCluster, Integrator, Maneuver, Spacecraft

CLUSTER = CMGCluster()
DELTA = CLUSTER.pyramid_angle
RNG = np.random.default_rng(12345)
SIGMAS = RNG.uniform(-np.pi, np.pi, size=(50, 4))


def test_momentum_matches_eq3_written_out() -> None:
    s = SIGMAS[0]
    c, d = math.cos(DELTA), math.sin(DELTA)
    expected = CLUSTER.wheel_momentum * np.array(
        [
            -c * math.sin(s[0]) - math.cos(s[1]) + c * math.sin(s[2]) + math.cos(s[3]),
            math.cos(s[0]) - c * math.sin(s[1]) - math.cos(s[2]) + c * math.sin(s[3]),
            d * (math.sin(s[0]) + math.sin(s[1]) + math.sin(s[2]) + math.sin(s[3])),
        ]
    )
    np.testing.assert_allclose(physics.cmg_momentum(s, CLUSTER), expected, rtol=1e-14)


def _central_difference(f, sigma: np.ndarray, j: int, eps: float = 1e-6) -> np.ndarray:
    """``(f(sigma + eps e_j) - f(sigma - eps e_j)) / (2 eps)`` for a batch of gimbal states."""
    dp = sigma.copy()
    dm = sigma.copy()
    dp[:, j] += eps
    dm[:, j] -= eps
    return (f(dp) - f(dm)) / (2 * eps)


def test_jacobian_is_central_difference_of_momentum() -> None:
    jac = physics.cmg_jacobian(SIGMAS, CLUSTER)
    for j in range(4):
        fd = _central_difference(lambda s: physics.cmg_momentum(s, CLUSTER), SIGMAS, j)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-6 * CLUSTER.wheel_momentum)


def test_null_vector_spans_null_space_and_norm_is_det() -> None:
    jac = physics.cmg_jacobian(SIGMAS, CLUSTER)
    n = physics.null_vector(jac)
    h = CLUSTER.wheel_momentum
    np.testing.assert_allclose(np.einsum("bij,bj->bi", jac, n), 0.0, atol=1e-9 * h**4)
    det = np.linalg.det(jac @ np.swapaxes(jac, -1, -2))
    np.testing.assert_allclose(np.einsum("bi,bi->b", n, n), det, rtol=1e-10)


def test_singularity_measure_at_zero_is_closed_form() -> None:
    for delta_deg in (15.0, 30.0, 54.74, 70.0):
        delta = math.radians(delta_deg)
        expected = 16 * math.cos(delta) ** 4 * math.sin(delta) ** 2
        assert physics.singularity_measure(np.zeros(4), delta) == pytest.approx(expected, rel=1e-14)
    assert CLUSTER.zero_angle_singularity_measure == pytest.approx(0.9330127, abs=1e-7)


def test_singularity_measure_is_normalized_det_and_zero_at_singular_states() -> None:
    jac = physics.cmg_jacobian(SIGMAS, CLUSTER)
    det = np.linalg.det(jac @ np.swapaxes(jac, -1, -2)) / CLUSTER.wheel_momentum**6
    np.testing.assert_allclose(physics.singularity_measure(SIGMAS, DELTA), det, rtol=1e-10)
    # Saturation along the pyramid axis, and the elliptic internal singularity of the
    # x-axis pseudoinverse trap (Bedrossian): both have m = 0.
    for sigma in (np.radians([90, 90, 90, 90]), np.radians([-90, 0, 90, 0])):
        assert physics.singularity_measure(sigma, DELTA) == pytest.approx(0.0, abs=1e-15)


def test_singularity_gradient_is_finite_difference() -> None:
    grad = physics.singularity_gradient(SIGMAS, DELTA)
    for j in range(4):
        fd = _central_difference(lambda s: physics.singularity_measure(s, DELTA), SIGMAS, j)
        np.testing.assert_allclose(grad[:, j], fd, atol=1e-8)


def test_quaternion_kinematics_inverse_and_euler_roundtrip() -> None:
    q = RNG.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = RNG.normal(size=(20, 3))
    qdot = physics.quaternion_rate(q, w)
    np.testing.assert_allclose(physics.body_rate_from_quaternion_rate(q, qdot), w, atol=1e-14)
    np.testing.assert_allclose(np.einsum("bi,bi->b", q, qdot), 0.0, atol=1e-14)
    angles = np.column_stack(
        [RNG.uniform(-3, 3, 20), RNG.uniform(-1.4, 1.4, 20), RNG.uniform(-3, 3, 20)]
    )
    back = physics.quaternion_to_euler321(physics.euler321_to_quaternion(angles))
    np.testing.assert_allclose(back, angles, atol=1e-12)


def test_dcm_maps_inertial_to_body_consistently_with_kinematics() -> None:
    # A pure yaw by psi: the body x axis, seen in inertial axes, is (cos psi, sin psi, 0).
    psi = 0.7
    q = physics.euler321_to_quaternion(np.array([psi, 0.0, 0.0]))
    r = physics.dcm(q)
    np.testing.assert_allclose(r.T @ [1, 0, 0], [math.cos(psi), math.sin(psi), 0], atol=1e-15)
    # And Eq. (12) with a constant body rate about z integrates to exactly that rotation.
    sol = solve_ivp(
        lambda t, y: physics.quaternion_rate(y, np.array([0.0, 0.0, 1.0])),
        (0.0, psi),
        [1.0, 0, 0, 0],
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(sol.y[:, -1], q, atol=1e-9)


def _reference_rhs(inertia: np.ndarray, sigma0: np.ndarray, rates: np.ndarray):
    inv = np.linalg.inv(inertia)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        q, w = y[:4], y[4:]
        sigma = sigma0 + rates * t
        hvec = physics.cmg_momentum(sigma, CLUSTER)
        torque = physics.cmg_jacobian(sigma, CLUSTER) @ rates
        wdot = physics.body_acceleration(w, hvec, torque, inertia, inv)
        return np.concatenate([physics.quaternion_rate(q, w), wdot])

    return rhs


def test_kernel_step_matches_adaptive_solver_on_numpy_equations() -> None:
    cfg = SlewConfig(dt=2.0, substeps=64)
    inertia = cfg.spacecraft.inertia
    q0 = physics.euler321_to_quaternion(np.array([0.3, -0.5, 0.2]))
    w0 = np.array([0.01, -0.02, 0.015])
    sigma0 = np.array([0.3, -1.0, 2.0, 0.5])
    actions = np.array([0.3, -0.7, 0.1, 0.9])
    rates = actions * CLUSTER.max_gimbal_rate
    x = np.concatenate([q0, w0, sigma0])[None, :]
    _, y, obs = K.step(x, actions[None], q0[None], np.array([cfg.dt]), model=cfg.kernel_model)
    sol = solve_ivp(
        _reference_rhs(inertia, sigma0, rates),
        (0.0, cfg.dt),
        np.concatenate([q0, w0]),
        method="DOP853",
        rtol=1e-12,
        atol=1e-14,
    )
    np.testing.assert_allclose(y[0, L.Q], sol.y[:4, -1], atol=1e-10)
    np.testing.assert_allclose(y[0, L.OMEGA], sol.y[4:, -1], atol=1e-12)
    np.testing.assert_allclose(y[0, L.SIGMA], sigma0 + rates * cfg.dt, atol=1e-15)
    # Derived columns against the numpy functions at the new state.
    qn, wn, sn = y[0, L.Q], y[0, L.OMEGA], y[0, L.SIGMA]
    hn = physics.cmg_momentum(sn, CLUSTER)
    np.testing.assert_allclose(y[0, L.CMG_H], hn, atol=1e-10)
    np.testing.assert_allclose(y[0, L.MEASURE], physics.singularity_measure(sn, DELTA), atol=1e-12)
    np.testing.assert_allclose(
        y[0, L.TOTAL_H], physics.total_momentum_inertial(qn, wn, hn, inertia), atol=1e-9
    )
    np.testing.assert_allclose(y[0, L.ERR_ANGLE], physics.attitude_error_angle(qn, q0), atol=1e-12)
    np.testing.assert_allclose(obs[0, 0:4], physics.error_quaternion(qn, q0), atol=1e-7)


def _run(actions: np.ndarray, dt: float, substeps: int) -> tuple[np.ndarray, float, float]:
    """Integrate a gimbal-rate sequence from the paper's start; return the final state,
    the largest total-momentum drift (relative to h) and quaternion-norm error."""
    cfg = SlewConfig(dt=dt, substeps=substeps)
    ic = Maneuver.paper()
    x = np.concatenate([ic.initial_attitude, [0.01, -0.005, 0.002], [0.2, -0.4, 0.1, 0.3]])[None]
    qt = ic.target_attitude[None]
    y, _ = K.measure(x, qt, np.zeros(1), model=cfg.kernel_model)
    h0 = y[0, L.TOTAL_H].copy()
    drift = norm_err = 0.0
    for k, a in enumerate(actions):
        _, y, _ = K.step(x, a[None], qt, np.array([(k + 1) * dt]), model=cfg.kernel_model)
        x = y[:, : L.STATE_SIZE].copy()
        drift = max(drift, float(np.linalg.norm(y[0, L.TOTAL_H] - h0)) / CLUSTER.wheel_momentum)
        norm_err = max(norm_err, abs(float(np.linalg.norm(y[0, L.Q])) - 1.0))
    return x[0], drift, norm_err


def test_momentum_conserved_over_150s_of_random_gimbal_rates() -> None:
    rng = np.random.default_rng(7)
    # Controller-like rates (|sigma_dot| <= 0.04 rad/s) at the env's default step.
    gentle = rng.uniform(-0.02, 0.02, size=(300, 4))
    _, drift, norm_err = _run(gentle, dt=0.5, substeps=Integrator().substeps)
    assert drift < 1e-9
    assert norm_err < 1e-12
    # Aggressive random rates (|sigma_dot| <= 0.4 rad/s) need finer substeps for 1e-9.
    brisk = rng.uniform(-0.2, 0.2, size=(300, 4))
    _, drift, norm_err = _run(brisk, dt=0.5, substeps=16)
    assert drift < 1e-9
    assert norm_err < 1e-12


def test_integration_converges_at_fourth_order() -> None:
    rng = np.random.default_rng(3)
    actions = rng.uniform(-0.5, 0.5, size=(40, 4))
    ref, _, _ = _run(actions, dt=0.5, substeps=128)
    errors = []
    for substeps in (2, 4, 8):
        x, _, _ = _run(actions, dt=0.5, substeps=substeps)
        errors.append(np.abs(x[:7] - ref[:7]).max())
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for r in ratios:
        assert 12.0 < r < 20.0, (errors, ratios)  # 2^4 = 16 for RK4


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"inertia": [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]}, "inertia"),
        ({"inertia": [[1, 0, 0], [0, -1, 0], [0, 0, 1]]}, "inertia"),
        ({"inertia": np.eye(2)}, "inertia"),
    ],
)
def test_spacecraft_validation_names_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        Spacecraft(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"pyramid_angle": 0.0}, "pyramid_angle"),
        ({"pyramid_angle": math.radians(90)}, "pyramid_angle"),
        ({"wheel_momentum": 0.0}, "wheel_momentum"),
        ({"wheel_momentum": -5.0}, "wheel_momentum"),
        ({"max_gimbal_rate": float("nan")}, "max_gimbal_rate"),
    ],
)
def test_cluster_validation_names_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        CMGCluster(**kwargs)


def test_integrator_and_maneuver_validation_names_field() -> None:
    with pytest.raises(ValueError, match="dt"):
        Integrator(dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        Integrator(dt=-1.0)
    with pytest.raises(ValueError, match="substeps"):
        Integrator(substeps=0)
    good = Maneuver.paper()
    with pytest.raises(ValueError, match="initial_attitude"):
        Maneuver(initial_attitude=[1, 0.1, 0, 0], target_attitude=good.target_attitude)
    with pytest.raises(ValueError, match="target_attitude"):
        Maneuver(initial_attitude=good.initial_attitude, target_attitude=[0, 0, 0, 0])
    with pytest.raises(ValueError, match="duration"):
        Maneuver(good.initial_attitude, good.target_attitude, duration=0.0)
