"""CMGSteering-v0's law compiled: the Eq. (18) regulator's torque, the pseudoinverse
(Eq. 9), the unit null vector (Eqs. 10-11), the directional derivative of ``m`` along it,
the Eq. (19) home term, and the steering observation, batched over rows in numba.

Why compiled: in numpy the law is some eighty calls on rows of three and four, 40 times
the cost of the physics step at one env (the single env ran at 0.03x Pendulum-v1). The
formulas are those of :class:`baselines.steering_env.SteeringLaw`'s numpy reference
(``reference_command``, ``reference_rates``; :mod:`baselines.policies`,
:mod:`baselines.steering`, :mod:`cmg_gym.physics`), written out row by row; the results
differ from it by rounding only (numpy's small products go through BLAS and its solve
through LAPACK, here explicit sums and Gaussian elimination with partial pivoting):
within 1e-12 rad/s in the rates (``tests/test_v1.py``). Every row is computed alone, so
a sub-env's rates do not depend on the batch. Only IEEE arithmetic and ``sqrt`` are used
(the sines and cosines of the observed gimbal angles are the observed pairs normalized,
where the reference decodes the angle with ``atan2`` and takes its sine and cosine), and
LAPACK's least squares only at an exactly singular ``C``.

The law's parameters are one float vector (:func:`law_parameters`); a command is one
row of :data:`COMMAND_SIZE` floats (columns :data:`TORQUE` ...).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from cmg_gym.kernel import (
    BLOCK,
    PARALLEL_MIN_BATCH,
    VariantChooser,
    compiled_variant,
)
from cmg_gym.layout import OBS_V1

# -- the law's parameter vector -----------------------------------------------------
P_K, P_K1, P_FRACTION = 0, 1, 2
"""Eq. (18) gains ``k``, ``k1`` and the regulator's momentum fraction."""
P_INERTIA = 3
"""The inertia matrix, row-major (9 entries)."""
P_H, P_COS_DELTA, P_SIN_DELTA = 12, 13, 14
P_MAX_RATE, P_MAX_NULL_RATE, P_RETURN_GAIN = 15, 16, 17
P_AXES = 18
"""The unit gimbal axes, one row of 3 per CMG (12 entries)."""
P_TORQUE_SCALE = 30
"""``h * max_gimbal_rate``, the observed torque's unit."""
PARAM_SIZE = 31

# -- a command row -----------------------------------------------------------------
TORQUE, RATES, NULL_VECTOR = slice(0, 3), slice(3, 7), slice(7, 11)
LOWER, UPPER, MEASURE_SLOPE, BASE = 11, 12, 13, 14
COMMAND_SIZE = 15

GRADIENT_BOUND = 8.0
"""Bound of the observed directional derivative of ``m`` (its size stays below ~4)."""
TORQUE_BOUND = 4.0
"""Bound of the observed torque, in units of ``h * max_gimbal_rate``."""
OBS_SIZE = OBS_V1.size + 13

_SIN, _COS, _OFF = OBS_V1.sin_sigma.start, OBS_V1.cos_sigma.start, OBS_V1.gimbal_offset.start
_TINY = np.finfo(np.float64).tiny
_OTHER_COLUMNS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
"""Row i: the columns of C without column i (the null vector's minors)."""
_OTHER_TWO = np.array([[1, 2], [0, 2], [0, 1]])
"""Row i: the rows (or columns) of a 3x3 matrix other than i (its minors)."""


def law_parameters(
    inertia: np.ndarray,
    wheel_momentum: float,
    pyramid_angle: float,
    max_gimbal_rate: float,
    max_null_rate: float,
    return_gain: float,
    k: float,
    k1: float,
    momentum_fraction: float,
) -> np.ndarray:
    """The parameter vector ``(PARAM_SIZE,)`` of the law for this spacecraft and cluster."""
    p = np.empty(PARAM_SIZE)
    p[P_K], p[P_K1], p[P_FRACTION] = k, k1, momentum_fraction
    p[P_INERTIA : P_INERTIA + 9] = np.asarray(inertia, dtype=np.float64).reshape(9)
    cd, sd = math.cos(pyramid_angle), math.sin(pyramid_angle)
    p[P_H], p[P_COS_DELTA], p[P_SIN_DELTA] = wheel_momentum, cd, sd
    p[P_MAX_RATE], p[P_MAX_NULL_RATE], p[P_RETURN_GAIN] = (
        max_gimbal_rate,
        max_null_rate,
        return_gain,
    )
    # baselines.policies.gimbal_axes
    axes = [[sd, 0.0, cd], [0.0, sd, cd], [-sd, 0.0, cd], [0.0, -sd, cd]]
    p[P_AXES : P_AXES + 12] = np.array(axes).reshape(12)
    p[P_TORQUE_SCALE] = wheel_momentum * max_gimbal_rate
    p.setflags(write=False)
    return p


@njit(inline="always", cache=True, error_model="numpy")
def _qmul(p0, p1, p2, p3, q0, q1, q2, q3):
    """Hamilton product ``p (x) q`` (cmg_gym.physics.quaternion_multiply)."""
    return (
        p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
        p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
        p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
        p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
    )


@njit(inline="always", cache=True, error_model="numpy")
def _det3(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    return (
        a00 * (a11 * a22 - a12 * a21)
        - a01 * (a10 * a22 - a12 * a20)
        + a02 * (a10 * a21 - a11 * a20)
    )


@njit(cache=True, error_model="numpy")
def _solve3(a, b):
    """``a^-1 b`` for a 3x3 ``a`` by Gaussian elimination with partial pivoting (LAPACK's
    ``gesv``, written out); ``a`` and ``b`` are overwritten. False if a pivot is exactly 0."""
    for col in range(3):
        piv = col
        for r in range(col + 1, 3):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if a[piv, col] == 0.0:
            return False
        if piv != col:
            for c in range(3):
                a[col, c], a[piv, c] = a[piv, c], a[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, 3):
            f = a[r, col] / a[col, col]
            for c in range(col + 1, 3):
                a[r, c] = a[r, c] - f * a[col, c]
            b[r] = b[r] - f * b[col]
    for r in range(2, -1, -1):
        acc = b[r]
        for c in range(r + 1, 3):
            acc = acc - a[r, c] * b[c]
        b[r] = acc / a[r, r]
    return True


@njit(cache=True, error_model="numpy")
def _command_rows(lo, hi, observation, p, out):
    """Rows ``lo:hi`` of :func:`command`."""
    k, k1, fraction = p[P_K], p[P_K1], p[P_FRACTION]
    inertia = p[P_INERTIA : P_INERTIA + 9]
    h, cd, sd = p[P_H], p[P_COS_DELTA], p[P_SIN_DELTA]
    max_rate, gain = p[P_MAX_RATE], p[P_RETURN_GAIN]
    s, c = np.empty(4), np.empty(4)
    cn = np.empty((3, 4))  # unit Jacobian Cn = C / h
    cm = np.empty((3, 4))  # C = h Cn
    a, adj = np.empty((3, 3)), np.empty((3, 3))
    y, torque = np.empty(3), np.empty(3)
    pr, n_hat = np.empty(4), np.empty(4)  # the pseudoinverse rates and the null vector
    for row in range(lo, hi):
        o = observation[row]
        # decode_observation: the error quaternion normalized, omega, sigma = atan2(sin, cos)
        e0, e1, e2, e3 = np.float64(o[0]), np.float64(o[1]), np.float64(o[2]), np.float64(o[3])
        w0, w1, w2 = np.float64(o[4]), np.float64(o[5]), np.float64(o[6])
        for j in range(4):
            # sin and cos of atan2(s, c): the observed pair normalized (no atan2 and sincos)
            sj, cj = np.float64(o[_SIN + j]), np.float64(o[_COS + j])
            r = math.sqrt(sj * sj + cj * cj)
            s[j], c[j] = sj / r, cj / r
        norm = math.sqrt(((e0 * e0 + e1 * e1) + e2 * e2) + e3 * e3)
        e0, e1, e2, e3 = e0 / norm, e1 / norm, e2 / norm, e3 / norm
        # RegulatorPolicy.intermediate_error: the commanded body momentum I (k / k1) e_v
        # reduced to momentum_fraction of the cluster's capacity along it
        f = k / k1
        v0, v1, v2 = f * e1, f * e2, f * e3
        d0 = v0 * inertia[0] + v1 * inertia[1] + v2 * inertia[2]
        d1 = v0 * inertia[3] + v1 * inertia[4] + v2 * inertia[5]
        d2 = v0 * inertia[6] + v1 * inertia[7] + v2 * inertia[8]
        size = math.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
        u0, u1, u2 = (d0 / size, d1 / size, d2 / size) if size > 0.0 else (0.0, 0.0, 0.0)
        capacity = 0.0
        for i in range(4):
            g = P_AXES + 3 * i
            dot = u0 * p[g] + u1 * p[g + 1] + u2 * p[g + 2]
            capacity += math.sqrt(max(1.0 - dot * dot, 0.0))  # momentum_capacity
        budget = fraction * (h * capacity)
        scale = budget / size if size > budget else 1.0
        v0, v1, v2 = e1 * scale, e2 * scale, e3 * scale
        r0 = math.sqrt(1.0 - ((v0 * v0 + v1 * v1) + v2 * v2))
        # target frame: the body at conj(e), the intermediate target at conj(e) (x) e'
        b0, b1, b2, b3 = e0, -e1, -e2, -e3
        q0, q1, q2, q3 = _qmul(b0, b1, b2, b3, r0, v0, v1, v2)
        if b0 * q0 + b1 * q1 + b2 * q2 + b3 * q3 < 0.0:  # nearest_hemisphere
            q0, q1, q2, q3 = -q0, -q1, -q2, -q3
        _, hq0, hq1, hq2 = _qmul(e0, e1, e2, e3, q0, q1, q2, q3)  # H(q) q_ref
        # CMG momentum (Eq. 3) and the unit Jacobian
        hx = h * ((-cd * s[0] - c[1]) + cd * s[2] + c[3])
        hy = h * ((c[0] - cd * s[1]) - c[2] + cd * s[3])
        hz = h * (sd * s[0] + sd * s[1] + sd * s[2] + sd * s[3])
        for j in range(4):
            cn[2, j] = sd * c[j]
        cn[0, 0], cn[0, 1], cn[0, 2], cn[0, 3] = -cd * c[0], s[1], cd * c[2], -s[3]
        cn[1, 0], cn[1, 1], cn[1, 2], cn[1, 3] = -s[0], -cd * c[1], s[2], cd * c[3]
        for r in range(3):
            for j in range(4):
                cm[r, j] = h * cn[r, j]
        # Eq. (18) with a constant target: tau = -k I H(q) q_ref + k1 I omega - omega x (I omega + h)
        lx = inertia[0] * w0 + inertia[1] * w1 + inertia[2] * w2 + hx
        ly = inertia[3] * w0 + inertia[4] * w1 + inertia[5] * w2 + hy
        lz = inertia[6] * w0 + inertia[7] * w1 + inertia[8] * w2 + hz
        gx, gy, gz = w1 * lz - w2 * ly, w2 * lx - w0 * lz, w0 * ly - w1 * lx
        for r in range(3):
            i0, i1, i2 = inertia[3 * r], inertia[3 * r + 1], inertia[3 * r + 2]
            kq = (-k * hq0) * i0 + (-k * hq1) * i1 + (-k * hq2) * i2
            kw = (k1 * w0) * i0 + (k1 * w1) * i1 + (k1 * w2) * i2
            torque[r] = kq + kw - (gx if r == 0 else (gy if r == 1 else gz))
        # Eq. (9): p = C^T (C C^T)^-1 tau, C = h Cn
        for r in range(3):
            for col in range(3):
                acc = 0.0
                for j in range(4):
                    acc += cm[r, j] * cm[col, j]
                a[r, col] = acc
            y[r] = torque[r]
        if _solve3(a, y):
            for j in range(4):
                pr[j] = cm[0, j] * y[0] + cm[1, j] * y[1] + cm[2, j] * y[2]
        else:  # an exactly singular C: least squares, as the reference
            pinv = np.linalg.pinv(cm)
            for j in range(4):
                pr[j] = pinv[j, 0] * torque[0] + pinv[j, 1] * torque[1] + pinv[j, 2] * torque[2]
        # limit_gimbal_rates: scale uniformly to the rate limit
        peak = max(max(abs(pr[0]), abs(pr[1])), max(abs(pr[2]), abs(pr[3])))
        shrink = min(1.0, max_rate / max(peak, _TINY))
        for j in range(4):
            pr[j] = pr[j] * shrink
        # the cofactor null vector n_i = (-1)^i det(C without column i), normalized
        nn = 0.0
        for i in range(4):
            j0, j1, j2 = _OTHER_COLUMNS[i, 0], _OTHER_COLUMNS[i, 1], _OTHER_COLUMNS[i, 2]
            det = _det3(
                cm[0, j0], cm[0, j1], cm[0, j2],
                cm[1, j0], cm[1, j1], cm[1, j2],
                cm[2, j0], cm[2, j1], cm[2, j2],
            )  # fmt: skip
            n_hat[i] = -det if i % 2 == 1 else det
            nn += n_hat[i] * n_hat[i]
        nn = math.sqrt(nn)
        for i in range(4):
            n_hat[i] = n_hat[i] / nn if nn > 0.0 else 0.0
        # |p_i + s n_i| <= max_rate for every gimbal: an interval of s that holds 0
        lo, hi = -math.inf, math.inf
        for i in range(4):
            if n_hat[i] != 0.0:
                x1 = (-max_rate - pr[i]) / n_hat[i]
                x2 = (max_rate - pr[i]) / n_hat[i]
                lo = max(lo, x1 if n_hat[i] > 0.0 else x2)
                hi = min(hi, x2 if n_hat[i] > 0.0 else x1)
        lo, hi = min(lo, 0.0), max(hi, 0.0)
        # grad m . n_hat, with dm/dsigma_j = -2 u_j^T adj(Cn Cn^T) c_j (singularity_gradient)
        for r in range(3):
            for col in range(3):
                acc = 0.0
                for j in range(4):
                    acc += cn[r, j] * cn[col, j]
                a[r, col] = acc
        for i in range(3):
            for j in range(3):  # the adjugate, as cmg_gym.physics._adj3
                ra, rb = _OTHER_TWO[j, 0], _OTHER_TWO[j, 1]
                ca, cb = _OTHER_TWO[i, 0], _OTHER_TWO[i, 1]
                minor = a[ra, ca] * a[rb, cb] - a[ra, cb] * a[rb, ca]
                adj[i, j] = -minor if (i + j) % 2 == 1 else minor
        slope = 0.0
        for j in range(4):
            # CMG j's unit momentum u_j (Eq. 3)
            if j == 0:
                m0, m1 = -cd * s[0], c[0]
            elif j == 1:
                m0, m1 = -c[1], -cd * s[1]
            elif j == 2:
                m0, m1 = cd * s[2], -c[2]
            else:
                m0, m1 = c[3], cd * s[3]
            m2 = sd * s[j]
            grad = 0.0
            for kk in range(3):
                t = m0 * adj[0, kk] + m1 * adj[1, kk] + m2 * adj[2, kk]
                grad += t * cn[kk, j]
            slope += (-2.0 * grad) * n_hat[j]
        # Eq. (19) with sigma_R the episode's start: a = -k2 n_hat^T (sigma - sigma_0)
        home = 0.0
        for j in range(4):
            home += n_hat[j] * (np.float64(o[_OFF + j]) * math.pi)
        out[row, 0], out[row, 1], out[row, 2] = torque[0], torque[1], torque[2]
        for j in range(4):
            out[row, RATES.start + j] = pr[j]
            out[row, NULL_VECTOR.start + j] = n_hat[j]
        out[row, LOWER], out[row, UPPER] = lo, hi
        out[row, MEASURE_SLOPE] = slope
        out[row, BASE] = -gain * home


def _command_impl(observation, p, out):
    n = observation.shape[0]
    for b in prange((n + BLOCK - 1) // BLOCK):
        lo = b * BLOCK
        _command_rows(lo, min(n, lo + BLOCK), observation, p, out)


_chooser = VariantChooser(
    compiled_variant(_command_impl, parallel=False),
    compiled_variant(_command_impl, parallel=True),
)


def command(observation: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """The law's command at each observed state: ``observation`` ``(N, >= 32)`` (v1
    observations, float32 or float64) in, rows of ``out`` ``(N, COMMAND_SIZE)`` written.
    Rows are independent; from :data:`cmg_gym.kernel.PARALLEL_MIN_BATCH` rows the work may
    be threaded over blocks (:class:`cmg_gym.kernel.VariantChooser`), with the same bits."""
    n = observation.shape[0]
    args = (observation, p, out)
    _chooser.serial(*args) if n < PARALLEL_MIN_BATCH else _chooser.run(n, args)


@njit(cache=True, error_model="numpy")
def rates(cmd, action, p, out, null_amount):
    """Gimbal rates ``out`` ``(N, 4)`` = ``p + s n_hat`` and the applied null-motion
    amounts ``null_amount`` ``(N,)``, ``s = clip(base + a max_null_rate, lower, upper)``,
    for agent actions ``action`` ``(N, 1)`` (clipped to [-1, 1])."""
    max_null = p[P_MAX_NULL_RATE]
    for row in range(cmd.shape[0]):
        a = np.float64(action[row, 0])
        a = -1.0 if a < -1.0 else (1.0 if a > 1.0 else a)
        s = min(max(cmd[row, BASE] + a * max_null, cmd[row, LOWER]), cmd[row, UPPER])
        null_amount[row] = s
        for j in range(4):
            out[row, j] = cmd[row, RATES.start + j] + s * cmd[row, NULL_VECTOR.start + j]


@njit(cache=True, error_model="numpy")
def observation(obs_v1, cmd, previous, p, out):
    """The steering observation ``out`` ``(N, OBS_SIZE)`` float32: the v1 observation, then
    ``n_hat``, the clipped ``grad m . n_hat``, ``p / max_rate``, the clipped torque in units of
    ``h max_rate`` and the previous action ``previous`` ``(N,)``."""
    base = obs_v1.shape[1]
    max_rate, scale = p[P_MAX_RATE], p[P_TORQUE_SCALE]
    for row in range(cmd.shape[0]):
        for k in range(base):
            out[row, k] = obs_v1[row, k]
        for j in range(4):
            out[row, base + j] = cmd[row, NULL_VECTOR.start + j]
            out[row, base + 5 + j] = cmd[row, RATES.start + j] / max_rate
        slope = cmd[row, MEASURE_SLOPE]
        out[row, base + 4] = -GRADIENT_BOUND if slope < -GRADIENT_BOUND else (
            GRADIENT_BOUND if slope > GRADIENT_BOUND else slope)  # fmt: skip
        for r in range(3):
            t = cmd[row, r] / scale
            out[row, base + 9 + r] = -TORQUE_BOUND if t < -TORQUE_BOUND else (
                TORQUE_BOUND if t > TORQUE_BOUND else t)  # fmt: skip
        out[row, base + 12] = previous[row]
