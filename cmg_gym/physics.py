"""Batched pure-numpy physics of a rigid spacecraft with a 4-CMG pyramid.

Every function takes arrays with any number of leading batch axes: gimbal angles
``(..., 4)``, quaternions ``(..., 4)`` scalar first, vectors ``(..., 3)``.
Equation numbers are those of Vadali & Krishnan (1995).

Conventions (README, "Conventions and public contracts"): ``q`` gives the body frame relative to the
inertial frame with ``q_dot = 0.5 H(q)^T omega`` (Eq. 12); ``R = dcm(q)`` maps
inertial components to body components, so the total inertial momentum is
``R^T (I omega + h)`` (Eq. 2).
"""

from __future__ import annotations

import functools

import numpy as np

from cmg_gym.params import CMGCluster

# ---------------------------------------------------------------------------
# CMG cluster
# ---------------------------------------------------------------------------


def _trig(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sigma = np.asarray(sigma, dtype=np.float64)
    return np.sin(sigma), np.cos(sigma)


@functools.lru_cache(maxsize=16)
def _pyramid_coefficients(pyramid_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ks, Kc)``, 3x4, with the unit momenta of Eq. (3) = ``Ks sin(sigma) + Kc cos(sigma)``
    column by column. Precomputed so the batched functions are a few ufunc calls (numpy's
    per-call overhead dominates at small batches)."""
    cd, sd = np.cos(pyramid_angle), np.sin(pyramid_angle)
    ks = np.array([[-cd, 0.0, cd, 0.0], [0.0, -cd, 0.0, cd], [sd, sd, sd, sd]])
    kc = np.array([[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, -1.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    ks.setflags(write=False)
    kc.setflags(write=False)
    return ks, kc


def rotation_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (rad), Rodrigues'
    formula: a vector ``v`` turned about ``rotvec``'s axis by its norm is ``R v``."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.sqrt(np.sum(rotvec * rotvec, axis=-1))[..., None, None]
    k = np.zeros(rotvec.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -rotvec[..., 2], rotvec[..., 1], -rotvec[..., 0]
    k = k - np.swapaxes(k, -1, -2)  # the cross-product matrix of rotvec
    # sin(a)/a and (1 - cos(a))/a^2, by their series below 1e-4 rad (no 0/0 at a = 0)
    small = angle < 1e-4
    a = np.where(small, 1.0, angle)
    s = np.where(small, 1.0 - angle**2 / 6.0, np.sin(a) / a)
    c = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(a)) / a**2)
    return np.eye(3) + s * k + c * (k @ k)


def cmg_axes(
    pyramid_angle: float, rotvec: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Ks, Kc, G)``, each ``(..., 3, 4)``: CMG i's unit momentum is ``Ks[:, i] sin(sigma_i)
    + Kc[:, i] cos(sigma_i)`` (Eq. 3) and ``G[:, i]`` its gimbal axis (``Kc_i x Ks_i``).

    ``rotvec`` ``(..., 4, 3)`` (rad): each CMG's mounting misalignment, a small rotation of
    its whole frame (gimbal axis, and the rotor's reference direction at sigma = 0) in body
    axes; None: the ideal pyramid."""
    ks, kc = _pyramid_coefficients(float(pyramid_angle))
    if rotvec is not None:
        r = rotation_matrix(rotvec)  # (..., 4, 3, 3)
        ks = np.einsum("...iab,bi->...ai", r, ks)
        kc = np.einsum("...iab,bi->...ai", r, kc)
    g = np.cross(kc, ks, axis=-2)
    return np.array(ks), np.array(kc), g


def unit_momenta(sigma: np.ndarray, pyramid_angle: float) -> np.ndarray:
    """Each CMG's unit momentum vector, ``(..., 3, 4)``: column i is CMG i's term of Eq. (3)."""
    s, c = _trig(sigma)
    ks, kc = _pyramid_coefficients(float(pyramid_angle))
    return s[..., None, :] * ks + c[..., None, :] * kc


def cmg_momentum(sigma: np.ndarray, cluster: CMGCluster) -> np.ndarray:
    """Total CMG momentum ``h(sigma)`` in body axes, N m s, ``(..., 3)`` (Eq. 3)."""
    s, c = _trig(sigma)
    ks, kc = _pyramid_coefficients(cluster.pyramid_angle)
    return cluster.wheel_momentum * (s @ ks.T + c @ kc.T)


def unit_jacobian(sigma: np.ndarray, pyramid_angle: float) -> np.ndarray:
    """``Cn = C / h = d h / d sigma / h``, ``(..., 3, 4)``."""
    s, c = _trig(sigma)
    ks, kc = _pyramid_coefficients(float(pyramid_angle))
    return c[..., None, :] * ks - s[..., None, :] * kc


def cmg_jacobian(sigma: np.ndarray, cluster: CMGCluster) -> np.ndarray:
    """``C(sigma) = dh/dsigma`` in N m s / rad, ``(..., 3, 4)``; ``tau = C sigma_dot`` (Eq. 4)."""
    return cluster.wheel_momentum * unit_jacobian(sigma, cluster.pyramid_angle)


def _det3(a: np.ndarray) -> np.ndarray:
    return (
        a[..., 0, 0] * (a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
        - a[..., 0, 1] * (a[..., 1, 0] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 0])
        + a[..., 0, 2] * (a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0])
    )


def _adj3(a: np.ndarray) -> np.ndarray:
    """Adjugate of 3x3 matrices; well defined at singular matrices, unlike the inverse."""
    out = np.empty_like(a)
    for i in range(3):
        for j in range(3):
            r = [k for k in range(3) if k != j]
            c = [k for k in range(3) if k != i]
            minor = (
                a[..., r[0], c[0]] * a[..., r[1], c[1]] - a[..., r[0], c[1]] * a[..., r[1], c[0]]
            )
            out[..., i, j] = (-1) ** (i + j) * minor
    return out


def singularity_measure(sigma: np.ndarray, pyramid_angle: float) -> np.ndarray:
    """Normalized singularity measure ``m = det(Cn Cn^T)``, ``(...)``; 0 at every singular state."""
    cn = unit_jacobian(sigma, pyramid_angle)
    return _det3(cn @ np.swapaxes(cn, -1, -2))


def singularity_gradient(sigma: np.ndarray, pyramid_angle: float) -> np.ndarray:
    """``d m / d sigma``, ``(..., 4)``.

    With ``A = Cn Cn^T``, ``dm = tr(adj(A) dA)``. Only column j of ``Cn`` depends on
    sigma_j, and its derivative is ``-u_j`` (minus that CMG's unit momentum), so
    ``dm/dsigma_j = -2 u_j^T adj(A) c_j``.
    """
    cn = unit_jacobian(sigma, pyramid_angle)
    u = unit_momenta(sigma, pyramid_angle)
    adj = _adj3(cn @ np.swapaxes(cn, -1, -2))
    return -2.0 * np.einsum("...ij,...ik,...kj->...j", u, adj, cn)


def null_vector(jacobian: np.ndarray) -> np.ndarray:
    """Analytic cofactor null vector ``n_i = (-1)^i det(C without column i)``, ``(..., 4)``.

    ``C n = 0`` by Laplace expansion and ``n . n = det(C C^T)`` by Cauchy-Binet; it
    is unnormalized and vanishes only where C loses rank.
    """
    cols = [[k for k in range(4) if k != i] for i in range(4)]
    return np.stack([(-1.0) ** i * _det3(jacobian[..., :, cols[i]]) for i in range(4)], axis=-1)


# ---------------------------------------------------------------------------
# Attitude
# ---------------------------------------------------------------------------


def _kinematics_tensor() -> np.ndarray:
    """``T`` with ``H(q)[i, j] = sum_k q_k T[k, i, j]``."""
    # H(q) of Eq. (12), entries as (index of q, sign):
    # rows (-q1, q0, q3, -q2), (-q2, -q3, q0, q1), (-q3, q2, -q1, q0)
    rows = (
        ((1, -1), (0, 1), (3, 1), (2, -1)),
        ((2, -1), (3, -1), (0, 1), (1, 1)),
        ((3, -1), (2, 1), (1, -1), (0, 1)),
    )
    t = np.zeros((4, 3, 4))
    for i, row in enumerate(rows):
        for j, (k, sign) in enumerate(row):
            t[k, i, j] = sign
    return t


_H_TENSOR = _kinematics_tensor().reshape(4, 12)


def kinematics_matrix(q: np.ndarray) -> np.ndarray:
    """``H(q)`` of Eq. (12), ``(..., 3, 4)``; linear in ``q``, so one matrix product."""
    q = np.asarray(q, dtype=np.float64)
    return (q @ _H_TENSOR).reshape(q.shape[:-1] + (3, 4))


def quaternion_rate(q: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``q_dot = 0.5 H(q)^T omega`` (Eq. 12)."""
    return 0.5 * np.einsum("...ij,...i->...j", kinematics_matrix(q), omega)


def body_rate_from_quaternion_rate(q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
    """``omega = 2 H(q) q_dot`` (Eq. 13), valid for unit ``q``."""
    return 2.0 * np.einsum("...ij,...j->...i", kinematics_matrix(q), q_dot)


def quaternion_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p (x) q``; with Eq. (12), ``q_b = q_a (x) dq`` composes a body-frame rotation."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    p0, p1, p2, p3 = np.moveaxis(p, -1, 0)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
            p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
            p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
            p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
        ],
        axis=-1,
    )


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def _dcm_tensor() -> np.ndarray:
    """``T`` with ``dcm(q)[i, j] = sum_kl q_k q_l T[k, l, i, j]`` (the DCM is quadratic in q)."""
    t = np.zeros((4, 4, 3, 3))
    terms = {
        (0, 0): [((0, 0), 1), ((1, 1), 1), ((2, 2), 1)],
        (1, 1): [((0, 0), 1), ((1, 1), -1), ((2, 2), -1)],
        (2, 2): [((0, 0), -1), ((1, 1), 1), ((2, 2), -1)],
        (3, 3): [((0, 0), -1), ((1, 1), -1), ((2, 2), 1)],
        (1, 2): [((0, 1), 2), ((1, 0), 2)],
        (0, 3): [((0, 1), 2), ((1, 0), -2)],
        (1, 3): [((0, 2), 2), ((2, 0), 2)],
        (0, 2): [((0, 2), -2), ((2, 0), 2)],
        (2, 3): [((1, 2), 2), ((2, 1), 2)],
        (0, 1): [((1, 2), 2), ((2, 1), -2)],
    }
    for (k, m), entries in terms.items():
        for (i, j), coef in entries:
            t[k, m, i, j] = coef
    t.setflags(write=False)
    return t


_DCM_TENSOR = _dcm_tensor().reshape(16, 9)


def dcm(q: np.ndarray) -> np.ndarray:
    """Direction-cosine matrix ``R`` (inertial -> body components), ``(..., 3, 3)``.

    ``R = [[q0^2+q1^2-q2^2-q3^2, 2(q1q2+q0q3), 2(q1q3-q0q2)], [2(q1q2-q0q3),
    q0^2-q1^2+q2^2-q3^2, 2(q2q3+q0q1)], [2(q1q3+q0q2), 2(q2q3-q0q1), q0^2-q1^2-q2^2+q3^2]]``,
    evaluated as one product of ``q q^T`` with a constant tensor.
    """
    q = np.asarray(q, dtype=np.float64)
    outer = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    return (outer @ _DCM_TENSOR).reshape(q.shape[:-1] + (3, 3))


def euler321_to_quaternion(angles: np.ndarray) -> np.ndarray:
    """3-2-1 Euler angles ``(yaw, pitch, roll)`` in rad to a scalar-first quaternion."""
    angles = np.asarray(angles, dtype=np.float64)
    half = 0.5 * angles
    cy, cp, cr = np.moveaxis(np.cos(half), -1, 0)
    sy, sp, sr = np.moveaxis(np.sin(half), -1, 0)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quaternion_to_euler321(q: np.ndarray) -> np.ndarray:
    """Scalar-first quaternion to 3-2-1 Euler angles ``(yaw, pitch, roll)`` in rad."""
    r = dcm(q)
    yaw = np.arctan2(r[..., 0, 1], r[..., 0, 0])
    pitch = -np.arcsin(np.clip(r[..., 0, 2], -1.0, 1.0))
    roll = np.arctan2(r[..., 1, 2], r[..., 2, 2])
    return np.stack([yaw, pitch, roll], axis=-1)


def attitude_error_angle(q: np.ndarray, q_target: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation taking the body frame to the target frame."""
    dot = np.abs(np.sum(np.asarray(q) * np.asarray(q_target), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def error_quaternion(q: np.ndarray, q_target: np.ndarray) -> np.ndarray:
    """``conj(q) (x) q_target``: the target attitude seen from the body, scalar part >= 0."""
    e = quaternion_multiply(quaternion_conjugate(q), q_target)
    return np.where(e[..., :1] < 0.0, -e, e)


# ---------------------------------------------------------------------------
# Dynamics
# ---------------------------------------------------------------------------


def body_acceleration(
    omega: np.ndarray,
    cmg_h: np.ndarray,
    cmg_torque: np.ndarray,
    inertia: np.ndarray,
    inertia_inv: np.ndarray,
) -> np.ndarray:
    """``omega_dot`` from Eq. (14): ``I omega_dot = -omega x (I omega + h) - C sigma_dot``.

    ``cmg_torque`` is the CMG momentum rate ``C sigma_dot`` (Eq. 4).
    """
    total = omega @ inertia.T + cmg_h
    return (-np.cross(omega, total) - cmg_torque) @ inertia_inv.T


def total_momentum_inertial(
    q: np.ndarray, omega: np.ndarray, cmg_h: np.ndarray, inertia: np.ndarray
) -> np.ndarray:
    """Total angular momentum in inertial axes, ``R^T (I omega + h)`` (Eq. 2)."""
    body = omega @ inertia.T + cmg_h
    return np.einsum("...ji,...j->...i", dcm(q), body)


def body_rate_from_momentum(
    q: np.ndarray, total_inertial: np.ndarray, cmg_h: np.ndarray, inertia_inv: np.ndarray
) -> np.ndarray:
    """``omega = I^-1 (R H - h(sigma))``: Eq. (2) solved for the body rate, as used in Eq. (5)."""
    body = np.einsum("...ij,...j->...i", dcm(q), total_inertial)
    return (body - cmg_h) @ inertia_inv.T
