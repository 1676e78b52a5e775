"""Our dynamics against Basilisk's ``vscmgStateEffector`` (see ``validation/basilisk_crosscheck.py``).

The conventions (axes, attitude parameters, kinematics) are checked against
Basilisk's own utilities first; then every case of the harness runs once per
session (~20 s on two cores) and the tests read its numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cmg_gym import physics
from cmg_gym.params import CMGCluster, Spacecraft
from validation import basilisk_crosscheck as X

pytestmark = pytest.mark.basilisk

SKIP_REASON = "Basilisk is not installed (pip install 'cmg-gym[validate]')"
RNG = np.random.default_rng(2024)


def _basilisk() -> None:
    pytest.importorskip("Basilisk", reason=SKIP_REASON)


@pytest.mark.parametrize("delta_deg", [15.0, 30.0, 54.74])
def test_basilisk_axes_reproduce_eq3_and_its_jacobian(delta_deg: float) -> None:
    cluster = CMGCluster(pyramid_angle=math.radians(delta_deg))
    axes = X.cmg_axes(cluster.pyramid_angle)
    for gs0, gt0, gg in axes:
        frame = np.array([gs0, gt0, gg])
        np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(frame) == pytest.approx(1.0)
    sigma = RNG.uniform(-np.pi, np.pi, size=(64, 4))
    h = cluster.wheel_momentum
    # Basilisk: gs(gamma) = cos(gamma) gs0 + sin(gamma) gt0, d gs / d gamma = gt(gamma)
    gs = sum(
        np.cos(sigma[:, [i]]) * axes[i][0] + np.sin(sigma[:, [i]]) * axes[i][1] for i in range(4)
    )
    np.testing.assert_allclose(h * gs, physics.cmg_momentum(sigma, cluster), atol=1e-10 * h)
    jac = physics.cmg_jacobian(sigma, cluster)
    for i in range(4):
        gt = -np.sin(sigma[:, [i]]) * axes[i][0] + np.cos(sigma[:, [i]]) * axes[i][1]
        np.testing.assert_allclose(h * gt, jac[:, :, i], atol=1e-10 * h)
    # Eq. (3)'s z row is +h sin(delta) sin(sigma_i) for every CMG.
    np.testing.assert_allclose(
        physics.cmg_momentum(sigma, cluster)[:, 2],
        h * math.sin(cluster.pyramid_angle) * np.sin(sigma).sum(axis=1),
        atol=1e-10 * h,
    )


def test_attitude_conventions_agree_with_basilisk_utilities() -> None:
    _basilisk()
    from Basilisk.utilities import RigidBodyKinematics as rbk

    for _ in range(20):
        q = RNG.normal(size=4)
        q /= np.linalg.norm(q)
        mrp = X.quaternion_to_mrp(q)
        assert np.linalg.norm(mrp) <= 1.0 + 1e-12
        # Basilisk's [BN] (inertial -> body components) is our dcm(q).
        np.testing.assert_allclose(np.array(rbk.MRP2C(mrp)), physics.dcm(q), atol=1e-12)
        q_back = X.mrp_to_quaternion(mrp)
        np.testing.assert_allclose(q_back, q * np.sign(q[0]), atol=1e-12)
        np.testing.assert_allclose(np.array(rbk.MRP2EP(mrp)), q_back, atol=1e-12)
        # Basilisk's beta_dot = 0.5 B(beta) omega is our Eq. (12), q_dot = 0.5 H(q)^T omega.
        np.testing.assert_allclose(
            np.array(rbk.BmatEP(q)), physics.kinematics_matrix(q).T, atol=1e-15
        )
    shadow = np.array([0.9, -0.7, 0.5])  # |sigma| > 1: Basilisk switches to the shadow set
    np.testing.assert_allclose(
        physics.dcm(X.mrp_to_quaternion(shadow)), np.array(rbk.MRP2C(shadow)), atol=1e-12
    )


_RESULTS: dict[str, X.CrossCheck] = {}


@pytest.fixture(params=list(X.CASES))
def result(request: pytest.FixtureRequest) -> X.CrossCheck:
    """The harness's cross-check of one case, computed once per session."""
    _basilisk()
    name = request.param
    if name == "paper_open_loop":
        pytest.importorskip("baselines.open_loop", reason="baselines.open_loop is not available")
    if name not in _RESULTS:
        _RESULTS[name] = X.crosscheck(X.CASES[name])
    return _RESULTS[name]


def _comparison(r: X.CrossCheck, simulator: str, against: str, dt: float | None = None) -> dict:
    (row,) = [
        c
        for c in r.summary["comparisons"]
        if c["simulator"] == simulator and c["against"] == against and c.get("dt_s") == dt
    ]
    return row


def test_reference_with_gimbal_momentum_matches_basilisk(result: X.CrossCheck) -> None:
    # The same physics on both sides: only integration and interpolation errors remain.
    c = _comparison(result, "reference", "basilisk")
    assert c["attitude_error_max_deg"] < 1e-4
    assert c["body_rate_error_max"] < 1e-8


def test_env_on_fine_dt_matches_basilisk_after_150_s(result: X.CrossCheck) -> None:
    c = _comparison(result, "env", "basilisk", dt=min(X.ENV_DTS))
    # Brief: 0.01 deg and 1e-5 rad/s after 150 s; asserted 5x tighter, over the whole run.
    assert c["attitude_error_final_deg"] < 2e-3
    assert c["attitude_error_max_deg"] < 2e-3
    assert c["body_rate_error_final"] < 2e-6
    assert c["body_rate_error_max"] < 2e-6


def test_total_momentum_is_conserved_in_both_simulators(result: X.CrossCheck) -> None:
    drift = {
        (m["simulator"], m.get("dt_s")): m["momentum_drift_per_h"]
        for m in result.summary["simulators"]
    }
    assert drift[("basilisk", None)] < 2e-7
    assert drift[("reference", None)] < 1e-9
    assert drift[("paper_model", None)] < 1e-9
    assert drift[("env", min(X.ENV_DTS))] < 1e-9
    # RK4 with 2 substeps of 0.25 s: rates up to 0.25 rad/s leave ~5e-8 h
    assert drift[("env", 0.5)] < 1e-6


def test_basilisk_ran_the_profile_with_constant_wheel_momentum(result: X.CrossCheck) -> None:
    s = result.summary
    assert s["gimbal_rate_tracking_error_max"] < 2e-3
    assert s["wheel_momentum_error_max_per_h"] < 1e-8
    # The servo's weak angle loop keeps the angles within a few mrad of the profile's.
    profile = result.case.profile()
    np.testing.assert_allclose(
        result.basilisk.gimbal_angles, profile.gimbal_angles(result.basilisk.time), atol=3e-3
    )


@pytest.mark.parametrize("result", ["sinusoids", "paper_open_loop"], indirect=True)
def test_gimbal_inertia_accounts_for_the_paper_model_difference(result: X.CrossCheck) -> None:
    """With zero total momentum, Eq. (2) gives omega = -I^-1 (h + J G sigma_dot) in
    Basilisk and -I^-1 h in the paper's model at the same gimbal angles: their body
    rates differ by exactly -I^-1 J G sigma_dot."""
    assert not np.any(result.case.omega)
    inertia_inv = Spacecraft().inertia_inv
    gg = np.array([a[2] for a in X.cmg_axes(CMGCluster().pyramid_angle)]).T
    predicted = -(X.GIMBAL_INERTIA * result.basilisk.gimbal_rates @ gg.T) @ inertia_inv.T
    difference = result.basilisk.omega - result.paper_model.omega
    scale = np.abs(predicted).max()
    assert scale > 1e-8
    # 0.5 %: the runs' own integration and interpolation differences (~2e-9 rad/s).
    np.testing.assert_allclose(difference, predicted, atol=5e-3 * scale)


def test_env_zero_order_hold_error_falls_as_dt_squared(result: X.CrossCheck) -> None:
    # Piecewise-linear gimbal angles (rates held over dt) vs the smooth history.
    fine, coarse = sorted(X.ENV_DTS)
    e_fine = _comparison(result, "env", "paper_model", dt=fine)["attitude_error_final_deg"]
    e_coarse = _comparison(result, "env", "paper_model", dt=coarse)["attitude_error_final_deg"]
    assert e_coarse / e_fine == pytest.approx((coarse / fine) ** 2, rel=0.1)


def test_env_difference_to_the_paper_model_is_its_zero_order_hold(result: X.CrossCheck) -> None:
    # RK4 (2 vs 64 substeps on the same held rates) is a small part of it.
    for dt in X.ENV_DTS:
        rk4 = _comparison(result, "env", "env_fine_substeps", dt=dt)["attitude_error_max_deg"]
        zoh = _comparison(result, "env", "paper_model", dt=dt)["attitude_error_max_deg"]
        assert rk4 < 1e-2 * zoh


_GIMBAL: dict[tuple[str, float], dict] = {}


@pytest.fixture(params=[(c, m) for c in ("paper_open_loop", "sinusoids") for m in X.MOTORS],
                ids=lambda p: f"{p[0]}-limit{p[1].max_torque:g}")  # fmt: skip
def gimbal(request: pytest.FixtureRequest) -> dict:
    """The gimbal-dynamics cross-check of one case and motor, computed once per session."""
    _basilisk()
    name, motor = request.param
    if name == "paper_open_loop":
        pytest.importorskip("baselines.open_loop", reason="baselines.open_loop is not available")
    key = (name, motor.max_torque)
    if key not in _GIMBAL:
        _GIMBAL[key] = X.crosscheck_gimbal_dynamics(X.CASES[name], motor)
    return _GIMBAL[key]


def test_env_gimbal_dynamics_match_basilisk_with_the_same_gimbal_inertia(gimbal: dict) -> None:
    """The env's gimbal inertia and rate-loop motor against Basilisk's VSCMG effector running
    the same loop on the same commands (issue 27): after 150 s within 0.01 deg and 1e-5 rad/s
    of Basilisk's step -> 0 limit."""
    assert gimbal["gimbal_inertia"] == X.GIMBAL_INERTIA
    assert gimbal["attitude_error_final_deg"] < 1e-2
    assert gimbal["body_rate_error_final"] < 1e-5
    assert gimbal["body_rate_error_max"] < 1e-4
    # the difference is Basilisk's held servo torque: it shrinks as Basilisk's step does
    coarse, fine = gimbal["per_step"]
    assert fine["gimbal_angle_error_max"] < 0.5 * coarse["gimbal_angle_error_max"]
    assert gimbal["momentum_drift_per_h_env"] < 1e-6
    if gimbal["max_gimbal_torque"] > 0:
        assert gimbal["saturated_fraction"] > 0.1  # the limit acts, in both simulators
    else:
        assert gimbal["saturated_fraction"] == 0.0
