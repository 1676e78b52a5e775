"""The null-motion decomposition of Eqs. (9)-(11)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import null_space

from baselines.null_motion import decompose, open_loop_null_motion
from baselines.open_loop import paper_solution
from cmg_gym import physics
from cmg_gym.params import CMGCluster

CL = CMGCluster()


@pytest.fixture
def random_case() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    sigma = rng.uniform(-np.pi, np.pi, size=(2, 5, 4))
    rates = rng.normal(scale=0.3, size=(2, 5, 4))
    return physics.cmg_jacobian(sigma, CL), rates


def _projections(c: np.ndarray, rates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Without :func:`decompose`: the rates' orthogonal projections on the row space of
    ``C`` (numpy's pinv) and on its null space (scipy's ``null_space``, one column each)."""
    row = np.einsum("...ij,...jk,...k->...i", np.linalg.pinv(c), c, rates)
    basis = np.array([null_space(m) for m in c.reshape(-1, 3, 4)]).reshape(rates.shape)
    return row, basis * np.sum(basis * rates, axis=-1, keepdims=True)


def test_parts_reconstruct_the_rates(random_case: tuple[np.ndarray, np.ndarray]) -> None:
    """The parts are the rates' projections on the row space and on the null space of C,
    computed independently: the null part in the null space, the pseudoinverse part
    orthogonal to it, and the two together the rates."""
    c, rates = random_case
    nm = decompose(c, rates)
    row, null = _projections(c, rates)
    np.testing.assert_allclose(row + null, rates, atol=1e-14)
    np.testing.assert_allclose(nm.pseudoinverse_rates, row, atol=1e-12)
    np.testing.assert_allclose(nm.null_rates, null, atol=1e-12)
    np.testing.assert_allclose(
        nm.unit_null_vector * nm.amount[..., None], nm.null_rates, atol=1e-12
    )


def test_null_part_lies_in_the_null_space(random_case: tuple[np.ndarray, np.ndarray]) -> None:
    c, rates = random_case
    nm = decompose(c, rates)
    scale = np.linalg.norm(c, axis=(-2, -1)) * np.linalg.norm(rates, axis=-1)
    residual = np.linalg.norm(np.einsum("...ij,...j->...i", c, nm.null_rates), axis=-1)
    assert np.all(residual <= 1e-12 * scale)


def test_pseudoinverse_part_is_numpy_pinv(random_case: tuple[np.ndarray, np.ndarray]) -> None:
    c, rates = random_case
    nm = decompose(c, rates)
    expected = np.einsum("...ij,...jk,...k->...i", np.linalg.pinv(c), c, rates)
    np.testing.assert_allclose(nm.pseudoinverse_rates, expected, atol=1e-12)
    # minimum norm: orthogonal to the null direction
    np.testing.assert_allclose(
        np.sum(nm.pseudoinverse_rates * nm.unit_null_vector, -1), 0, atol=1e-12
    )


def test_amount_equals_the_papers_componentwise_division(
    random_case: tuple[np.ndarray, np.ndarray],
) -> None:
    """Eq. (11): a = (any component of [I - C^+ C] sigma_dot) / (that component of n_hat)."""
    c, rates = random_case
    nm = decompose(c, rates)
    eye = np.eye(4)
    projected = np.einsum("...ij,...j->...i", eye - np.linalg.pinv(c) @ c, rates)
    n_hat = physics.null_vector(c)
    n_hat = n_hat / np.linalg.norm(n_hat, axis=-1, keepdims=True)
    i = np.argmax(np.abs(n_hat), axis=-1)[..., None]
    a = np.take_along_axis(projected, i, -1) / np.take_along_axis(n_hat, i, -1)
    np.testing.assert_allclose(nm.amount, a[..., 0], atol=1e-12)


def test_pure_null_motion_has_no_pseudoinverse_part() -> None:
    sigma = np.array([0.2, -0.4, 1.0, 0.3])
    c = physics.cmg_jacobian(sigma, CL)
    n = physics.null_vector(c)
    nm = decompose(c, 0.05 * n / np.linalg.norm(n))
    np.testing.assert_allclose(nm.pseudoinverse_rates, 0.0, atol=1e-14)
    assert nm.amount == pytest.approx(0.05, rel=1e-12)


def test_open_loop_null_motion_reconstructs_the_plan() -> None:
    sol = paper_solution()
    t = np.linspace(0.0, sol.final_time, 301)
    nm = open_loop_null_motion(sol, t)
    # the plan's rates split at the plan's own gimbal angles, independently
    c = physics.cmg_jacobian(sol.gimbal_angles(t), sol.problem.cluster)
    row, null = _projections(c, sol.gimbal_rates(t))
    np.testing.assert_allclose(row + null, sol.gimbal_rates(t), atol=1e-14)
    np.testing.assert_allclose(nm.pseudoinverse_rates, row, atol=1e-12)
    np.testing.assert_allclose(nm.null_rates, null, atol=1e-12)
    # n_hat is continuous along a nonsingular plan, so a(t) is too
    assert np.max(np.abs(np.diff(nm.amount))) < 0.05 * np.max(np.abs(nm.amount))
    assert np.all(np.sum(nm.unit_null_vector[1:] * nm.unit_null_vector[:-1], -1) > 0.99)


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError, match="gimbal_rates"):
        decompose(np.zeros((3, 4)), np.zeros(3))
