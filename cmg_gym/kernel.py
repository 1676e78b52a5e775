"""The time-stepping kernel: RK4 over one control interval, numba-compiled and SIMD.

One implementation serves the single env, the batched env and anything else that
simulates (controllers, benchmarks). It integrates Eq. (14) for the body rate and
Eq. (12) for the quaternion with the gimbal rates held constant, so the gimbal
angles are exact (linear in time) and only ``(q, omega)`` is integrated.

Why hand-written code instead of the numpy functions in ``physics``: at
batch size 1 numpy's per-call overhead (~1 us per ufunc) is a hundred times the
arithmetic of a 4-CMG step, and the single env must keep up with Pendulum-v1.
The formulas are the same as in ``physics`` (the tests compare the two); the
sines and cosines of the gimbal angles at the RK4 stage times are advanced by the
angle-addition rule, since the angles move linearly within the interval.

Layout, and why: envs are processed in groups of ``LANES`` (one AVX2 register of
float64) in a scratch array ``W[group, row, lane]`` whose two inner dimensions are
compile-time constants. Every arithmetic loop runs over the lanes with all of its
reads and writes in ``W`` at constant offsets, so LLVM's loop vectorizer proves the
rows independent and computes ``LANES`` envs per instruction (the same loop over a
``(N, 11)`` array, or over rows of runtime length, stays scalar: the vectorizer
gives up on the runtime alias checks). Scalar loops only copy between the caller's
``(N, k)`` arrays and ``W``. A short last group is padded with copies of its last
env, so every env, N = 1 included, runs the same vector instructions and results
do not depend on N. The sines and cosines use a branch-free Cody-Waite reduction
and fdlibm's polynomials (:func:`sincos`) since libm calls do not vectorize.
"""

from __future__ import annotations

import math
import time as _time
import types
from typing import Any

import numba
import numpy as np
from numba import njit, prange

from cmg_gym.layout import (
    AXES_SIZE,
    CMG_H,
    ERR_Q,
    GIM_AXES,
    GIM_BANDWIDTH,
    GIM_EFF_INV,
    GIM_INERTIA,
    GIM_MAX_TORQUE,
    GIM_SIZE,
    GIM_SPLIT,
    MEASURE,
    OBS,
    OBS_SIZE,
    OMEGA,
    OUT_SIZE,
    P_DT,
    P_HORIZON,
    P_M_SAFE,
    P_MAX_RATE,
    P_OMEGA_BOUND,
    P_RATE_SCALE,
    P_W_ATT,
    P_W_EFFORT,
    P_W_RATE,
    P_W_SING,
    PARAM_SIZE,
    PHYS_COS_DELTA,
    PHYS_H,
    PHYS_J,
    PHYS_JINV,
    PHYS_SIN_DELTA,
    PHYS_SIZE,
    RATES,
    REWARD,
    REWARD_TERMS,
    SIGMA,
    STATE_SIZE,
)

PARALLEL_MIN_BATCH = 256
"""From this batch size the kernel may thread over blocks (see :class:`VariantChooser`).
Threads start to pay near 128 envs on 2 cores; below 256 the gain is not worth timing."""

LANES = 4
"""Envs per SIMD group (4 float64 = one 256-bit register)."""

NO_AXES = np.zeros((0, AXES_SIZE))
"""A model's axes rows meaning none: the pyramid of Eq. (3) (read-only)."""
NO_AXES.setflags(write=False)
NO_GIMBAL = np.zeros((0, GIM_SIZE))
"""A model's gimbal rows meaning none: the gimbal rates are held (read-only)."""
NO_GIMBAL.setflags(write=False)

BLOCK = 64
"""Envs per parallel task (a multiple of ``LANES``); its scratch stays in L1/L2."""

# No fast-math flags: with FMA contraction or reassociation allowed, LLVM's choices depend on
# what it inlined where, so the serial and threaded variants, or a fresh compilation and a
# cached one, differed in the last bit (seen in testing). Without them every build gives
# the same bits, and a seed reproduces an episode across processes; it costs ~15% here.

# -- vectorizable elementary functions ---------------------------------------

# pi/2 in three 33-bit parts (fdlibm's pio2_1, pio2_2, pio2_3): k * part is exact for
# |k| < 2**20, so the reduction x - k pi/2 keeps ~99 bits of pi/2 (Cody-Waite).
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_SINCOS_LIMIT = 1.0e5
"""Beyond this |angle| (rad) the reduction loses digits; such lanes are redone with libm."""
# fdlibm __kernel_sin / __kernel_cos coefficients on [-pi/4, pi/4]
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
# fdlibm atan coefficients on |t| <= 7/16
_AT0, _AT1, _AT2 = (
    3.33333333333329318027e-01,
    -1.99999999998764832476e-01,
    1.42857142725034663711e-01,
)
_AT3, _AT4, _AT5 = (
    -1.11111104054623557880e-01,
    9.09088713343650656196e-02,
    -7.69187620504482999495e-02,
)
_AT6, _AT7, _AT8 = (
    6.66107313738753120669e-02,
    -5.83357013379057348645e-02,
    4.97687799461593236017e-02,
)
_AT9, _AT10 = -3.65315727442169155270e-02, 1.62858201153657823623e-02


@njit(cache=True, error_model="numpy")
def sincos(x):
    """(sin x, cos x) to ~1 ulp for finite |x| <= ``_SINCOS_LIMIT`` (NaN gives NaN; the
    kernel hands larger angles, inf included, to libm), without branches or calls.

    Hand-written because libm's sin/cos are opaque calls that keep the loop scalar;
    selects instead of branches let LLVM vectorize it (after inlining it)."""
    k = math.floor(x * 0.63661977236758134308 + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    sn = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    cs = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    quadrant = k - 4.0 * math.floor(0.25 * k)
    odd = quadrant == 1.0 or quadrant == 3.0
    s = cs if odd else sn
    c = sn if odd else cs
    s = -s if quadrant >= 2.0 else s
    c = -c if (quadrant == 1.0 or quadrant == 2.0) else c
    return s, c


@njit(cache=True, error_model="numpy")
def atan2_nonneg(y, x):
    """atan2(y, x) for y >= 0, x >= 0 (not both 0) to ~1 ulp, branch-free (see :func:`sincos`)."""
    u = min(x, y) / max(x, y)
    high = u > 0.41421356237309504880  # tan(pi/8): reduce by atan(u) = pi/4 + atan((u-1)/(u+1))
    t = (u - 1.0) / (u + 1.0) if high else u
    z = t * t
    w = z * z
    s1 = z * (_AT0 + w * (_AT2 + w * (_AT4 + w * (_AT6 + w * (_AT8 + w * _AT10)))))
    s2 = w * (_AT1 + w * (_AT3 + w * (_AT5 + w * (_AT7 + w * _AT9))))
    a = t - t * (s1 + s2)
    a = 0.78539816339744830962 + a if high else a
    a = 1.57079632679489661923 - a if y > x else a
    # min/max drop a NaN; adding 0 * (x + y) brings it back (and is exact otherwise)
    return a + 0.0 * (x + y)


# -- the equations -------------------------------------------------------------


@njit(inline="always", cache=True, error_model="numpy")
def _cmg_terms(s, c, r, h, cd, sd):
    """CMG momentum h(sigma) (Eq. 3) and momentum rate C sigma_dot (Eq. 4) from sin/cos."""
    hx = h * (-cd * s[0] - c[1] + cd * s[2] + c[3])
    hy = h * (c[0] - cd * s[1] - c[2] + cd * s[3])
    hz = h * sd * (s[0] + s[1] + s[2] + s[3])
    tx = h * (-cd * c[0] * r[0] + s[1] * r[1] + cd * c[2] * r[2] - s[3] * r[3])
    ty = h * (-s[0] * r[0] - cd * c[1] * r[1] + s[2] * r[2] + cd * c[3] * r[3])
    tz = h * sd * (c[0] * r[0] + c[1] * r[1] + c[2] * r[2] + c[3] * r[3])
    return hx, hy, hz, tx, ty, tz


@njit(inline="always", cache=True, error_model="numpy")
def _body_momentum(w1, w2, w3, hx, hy, hz, J):
    """I omega + h, with ``J`` the inertia matrix as a row-major 9-tuple."""
    return (
        J[0] * w1 + J[1] * w2 + J[2] * w3 + hx,
        J[3] * w1 + J[4] * w2 + J[5] * w3 + hy,
        J[6] * w1 + J[7] * w2 + J[8] * w3 + hz,
    )


@njit(inline="always", cache=True, error_model="numpy")
def _derivative(q0, q1, q2, q3, w1, w2, w3, g, J, Jinv, e):
    """(q_dot, omega_dot) from Eqs. (12) and (14), given the CMG terms ``g`` and the
    external torque ``e`` (body axes, held over the interval)."""
    hx, hy, hz, tx, ty, tz = g
    # Eq. (14) with an external torque: I omega_dot = -omega x (I omega + h) - (C sigma_dot - e).
    # Written so that e = 0 gives the bits of the torque-free equation (t - 0.0 is t exactly).
    lx, ly, lz = _body_momentum(w1, w2, w3, hx, hy, hz, J)
    bx = -(w2 * lz - w3 * ly) - (tx - e[0])
    by = -(w3 * lx - w1 * lz) - (ty - e[1])
    bz = -(w1 * ly - w2 * lx) - (tz - e[2])
    dw1 = Jinv[0] * bx + Jinv[1] * by + Jinv[2] * bz
    dw2 = Jinv[3] * bx + Jinv[4] * by + Jinv[5] * bz
    dw3 = Jinv[6] * bx + Jinv[7] * by + Jinv[8] * bz
    # Eq. (12): q_dot = 0.5 H(q)^T omega
    dq0 = 0.5 * (-q1 * w1 - q2 * w2 - q3 * w3)
    dq1 = 0.5 * (q0 * w1 - q3 * w2 + q2 * w3)
    dq2 = 0.5 * (q3 * w1 + q0 * w2 - q1 * w3)
    dq3 = 0.5 * (-q2 * w1 + q1 * w2 + q0 * w3)
    return dq0, dq1, dq2, dq3, dw1, dw2, dw3


@njit(inline="always", cache=True, error_model="numpy")
def _rotate(s, c, sp, cp):
    """sin/cos of (sigma + phi) from those of sigma and phi, for the four gimbals."""
    return (
        (s[0] * cp[0] + c[0] * sp[0], s[1] * cp[1] + c[1] * sp[1],
         s[2] * cp[2] + c[2] * sp[2], s[3] * cp[3] + c[3] * sp[3]),
        (c[0] * cp[0] - s[0] * sp[0], c[1] * cp[1] - s[1] * sp[1],
         c[2] * cp[2] - s[2] * sp[2], c[3] * cp[3] - s[3] * sp[3]),
    )  # fmt: skip


@njit(inline="always", cache=True, error_model="numpy")
def _axis_terms(A, i, s, c):
    """CMG i's unit momentum ``gs = ks_i sin + kc_i cos`` and its derivative
    ``gt = ks_i cos - kc_i sin`` from the (tilted) axes ``A`` (:data:`cmg_gym.layout.AXES_KS`,
    :data:`~cmg_gym.layout.AXES_KC` as a 24-tuple): CMG i's column of Eq. (3) and of C / h."""
    ks0, ks1, ks2 = A[i], A[4 + i], A[8 + i]
    kc0, kc1, kc2 = A[12 + i], A[16 + i], A[20 + i]
    return (ks0 * s + kc0 * c, ks1 * s + kc1 * c, ks2 * s + kc2 * c,
            ks0 * c - kc0 * s, ks1 * c - kc1 * s, ks2 * c - kc2 * s)  # fmt: skip


@njit(inline="always", cache=True, error_model="numpy")
def _cmg_terms_axes(s, c, r, h, A):
    """:func:`_cmg_terms` for a cluster of arbitrary axes ``A`` (the misaligned pyramid)."""
    u0, u1 = _axis_terms(A, 0, s[0], c[0]), _axis_terms(A, 1, s[1], c[1])
    u2, u3 = _axis_terms(A, 2, s[2], c[2]), _axis_terms(A, 3, s[3], c[3])
    hx = h * (((u0[0] + u1[0]) + u2[0]) + u3[0])
    hy = h * (((u0[1] + u1[1]) + u2[1]) + u3[1])
    hz = h * (((u0[2] + u1[2]) + u2[2]) + u3[2])
    tx = h * (((u0[3] * r[0] + u1[3] * r[1]) + u2[3] * r[2]) + u3[3] * r[3])
    ty = h * (((u0[4] * r[0] + u1[4] * r[1]) + u2[4] * r[2]) + u3[4] * r[3])
    tz = h * (((u0[5] * r[0] + u1[5] * r[1]) + u2[5] * r[2]) + u3[5] * r[3])
    return hx, hy, hz, tx, ty, tz


@njit(inline="always", cache=True, error_model="numpy")
def _motor(ut, w1, w2, w3, h, jk, r, v, u_max):
    """Gimbal i's net torque about its axis, motor plus gyroscopic load ``h gt . omega``.

    The motor runs a rate loop: it asks for ``J k (r - v)`` (bandwidth k, command r,
    actual rate v) plus the load, so that unsaturated the rate follows
    ``v_dot = k (r - v)`` in the body; the motor's share is clipped to ``+-u_max``."""
    load = h * ((ut[3] * w1 + ut[4] * w2) + ut[5] * w3)
    return min(max(jk * (r - v) - load, -u_max), u_max) + load


@njit(inline="always", cache=True, error_model="numpy")
def _derivative_gimbal(q0, q1, q2, q3, w1, w2, w3, d, v, s0, c0, r, h, A, G, J, Jeff, gp, e):
    """The derivatives of ``(q, omega, d, v)`` with the gimbals' own dynamics: ``d`` the
    gimbal angles less those at the interval's start (whose sin/cos are ``s0``, ``c0``), ``v``
    the gimbal rates, ``r`` the commanded rates, ``gp = (J_g, J_g k, u_max)``.

    Total momentum in body axes ``L = I omega + h sum gs_i + J_g G v`` (Basilisk's
    balanced-wheel VSCMG, equal gimbal-frame inertias across the gimbal axis, which keeps
    the cluster's inertia constant, inside ``I``); ``dL/dt + omega x L = e`` with
    ``J_g (gg_i . omega_dot + v_dot_i) = F_i`` (motor plus gyroscopic load, :func:`_motor`)
    gives ``(I - J_g G G^T) omega_dot = -omega x L - C v - G F + e`` (Eq. 14 with the gimbal
    momentum) and ``v_dot_i = F_i / J_g - gg_i . omega_dot``."""
    jg, jk, u_max = gp
    p0, k0 = sincos(d[0])
    p1, k1 = sincos(d[1])
    p2, k2 = sincos(d[2])
    p3, k3 = sincos(d[3])
    s, c = _rotate(s0, c0, (p0, p1, p2, p3), (k0, k1, k2, k3))
    u0, u1 = _axis_terms(A, 0, s[0], c[0]), _axis_terms(A, 1, s[1], c[1])
    u2, u3 = _axis_terms(A, 2, s[2], c[2]), _axis_terms(A, 3, s[3], c[3])
    # CMG momentum with the gimbals' own, and C v (Eq. 3 and 4 with the tilted axes)
    hx = h * (((u0[0] + u1[0]) + u2[0]) + u3[0]) + jg * (
        ((G[0] * v[0] + G[1] * v[1]) + G[2] * v[2]) + G[3] * v[3])  # fmt: skip
    hy = h * (((u0[1] + u1[1]) + u2[1]) + u3[1]) + jg * (
        ((G[4] * v[0] + G[5] * v[1]) + G[6] * v[2]) + G[7] * v[3])  # fmt: skip
    hz = h * (((u0[2] + u1[2]) + u2[2]) + u3[2]) + jg * (
        ((G[8] * v[0] + G[9] * v[1]) + G[10] * v[2]) + G[11] * v[3])  # fmt: skip
    tx = h * (((u0[3] * v[0] + u1[3] * v[1]) + u2[3] * v[2]) + u3[3] * v[3])
    ty = h * (((u0[4] * v[0] + u1[4] * v[1]) + u2[4] * v[2]) + u3[4] * v[3])
    tz = h * (((u0[5] * v[0] + u1[5] * v[1]) + u2[5] * v[2]) + u3[5] * v[3])
    f0 = _motor(u0, w1, w2, w3, h, jk, r[0], v[0], u_max)
    f1 = _motor(u1, w1, w2, w3, h, jk, r[1], v[1], u_max)
    f2 = _motor(u2, w1, w2, w3, h, jk, r[2], v[2], u_max)
    f3 = _motor(u3, w1, w2, w3, h, jk, r[3], v[3], u_max)
    lx, ly, lz = _body_momentum(w1, w2, w3, hx, hy, hz, J)
    bx = -(w2 * lz - w3 * ly) - tx - (((G[0] * f0 + G[1] * f1) + G[2] * f2) + G[3] * f3) + e[0]
    by = -(w3 * lx - w1 * lz) - ty - (((G[4] * f0 + G[5] * f1) + G[6] * f2) + G[7] * f3) + e[1]
    bz = -(w1 * ly - w2 * lx) - tz - (((G[8] * f0 + G[9] * f1) + G[10] * f2) + G[11] * f3) + e[2]
    dw1 = Jeff[0] * bx + Jeff[1] * by + Jeff[2] * bz
    dw2 = Jeff[3] * bx + Jeff[4] * by + Jeff[5] * bz
    dw3 = Jeff[6] * bx + Jeff[7] * by + Jeff[8] * bz
    inv_j = 1.0 / jg
    a0 = f0 * inv_j - (G[0] * dw1 + G[4] * dw2 + G[8] * dw3)
    a1 = f1 * inv_j - (G[1] * dw1 + G[5] * dw2 + G[9] * dw3)
    a2 = f2 * inv_j - (G[2] * dw1 + G[6] * dw2 + G[10] * dw3)
    a3 = f3 * inv_j - (G[3] * dw1 + G[7] * dw2 + G[11] * dw3)
    # Eq. (12)
    dq0 = 0.5 * (-q1 * w1 - q2 * w2 - q3 * w3)
    dq1 = 0.5 * (q0 * w1 - q3 * w2 + q2 * w3)
    dq2 = 0.5 * (q3 * w1 + q0 * w2 - q1 * w3)
    dq3 = 0.5 * (-q2 * w1 + q1 * w2 + q0 * w3)
    return (dq0, dq1, dq2, dq3), (dw1, dw2, dw3), v, (a0, a1, a2, a3)


@njit(inline="always", cache=True, error_model="numpy")
def _axpy4(x, a, y):
    return (x[0] + a * y[0], x[1] + a * y[1], x[2] + a * y[2], x[3] + a * y[3])


@njit(inline="always", cache=True, error_model="numpy")
def _axpy3(x, a, y):
    return (x[0] + a * y[0], x[1] + a * y[1], x[2] + a * y[2])


@njit(inline="always", cache=True, error_model="numpy")
def _rk4_3(x, k6, a, b, c, d):
    """``x + k6 (a + 2 b + 2 c + d)`` for 3-tuples (one RK4 update)."""
    return (x[0] + k6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0]),
            x[1] + k6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1]),
            x[2] + k6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2]))  # fmt: skip


@njit(inline="always", cache=True, error_model="numpy")
def _rk4_4(x, k6, a, b, c, d):
    """``x + k6 (a + 2 b + 2 c + d)`` for 4-tuples."""
    return (x[0] + k6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0]),
            x[1] + k6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1]),
            x[2] + k6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2]),
            x[3] + k6 * (a[3] + 2.0 * b[3] + 2.0 * c[3] + d[3]))  # fmt: skip


# Rows of the scratch array W[group, row, lane]: inputs, then what the kernel computes.
# Rows 0:11 are x's columns (q, omega, sigma), then the actions and the target quaternion.
_W_SIGMA, _W_ACTION, _W_TARGET = SIGMA.start, STATE_SIZE, STATE_SIZE + 4
_W_SIN, _W_COS, _W_RATE, _W_SIN_PHI, _W_COS_PHI = 19, 23, 27, 31, 35  # phi: half-substep angle
_W_PHYS = 39  # the env's physical row (PHYS_SIZE rows: inertia, its inverse, h, cos/sin delta)
_W_J, _W_JINV = _W_PHYS + PHYS_J.start, _W_PHYS + PHYS_JINV.start
_W_H, _W_CD, _W_SD = _W_PHYS + PHYS_H, _W_PHYS + PHYS_COS_DELTA, _W_PHYS + PHYS_SIN_DELTA
_W_TORQUE = _W_PHYS + PHYS_SIZE  # external torque (3 rows)
_W_OUT = _W_TORQUE + 3  # ERR_Q .. REWARD of ``y`` (21 rows), in y's order
_W_AXES = _W_OUT + OUT_SIZE - ERR_Q.start  # the CMG axes (AXES_SIZE rows)
_W_GIM = _W_AXES + AXES_SIZE  # the gimbal dynamics' row (GIM_SIZE rows)
_W_GIM_INERTIA, _W_GIM_BANDWIDTH = _W_GIM + GIM_INERTIA, _W_GIM + GIM_BANDWIDTH
_W_GIM_MAX_TORQUE = _W_GIM + GIM_MAX_TORQUE
_W_GIM_EFF_INV, _W_GIM_AXES = _W_GIM + GIM_EFF_INV.start, _W_GIM + GIM_AXES.start
# with gimbal dynamics: the gimbal rates (state), the angles less those at the interval's
# start, and that start's sin/cos
_W_GRATE = _W_GIM + GIM_SIZE
_W_DELTA = _W_GRATE + 4
_W_SIN0, _W_COS0 = _W_DELTA + 4, _W_DELTA + 8
_W_ROWS = _W_COS0 + 4
# Observation columns, from the layout (numba reads module-level ints as constants).
_O_ERR_Q, _O_OMEGA = OBS.error_quaternion.start, OBS.omega.start
_O_SIN, _O_COS = OBS.sin_sigma.start, OBS.cos_sigma.start
_O_MEASURE, _O_TIME, _O_TIME_LEFT = OBS.singularity_measure, OBS.time, OBS.time_left


@njit(inline="always", cache=True, error_model="numpy")
def _lane_tuple9(W, g, row, j):
    return (
        W[g, row, j], W[g, row + 1, j], W[g, row + 2, j],
        W[g, row + 3, j], W[g, row + 4, j], W[g, row + 5, j],
        W[g, row + 6, j], W[g, row + 7, j], W[g, row + 8, j],
    )  # fmt: skip


@njit(inline="always", cache=True, error_model="numpy")
def _prepare(W, g, hh, max_rate):
    """Rates from the clipped actions, sin/cos of the gimbal angles and of the half-substep
    rotation, for the lanes of group ``g`` (a vectorized loop)."""
    for j in range(LANES):
        for k in range(4):
            a = min(max(W[g, _W_ACTION + k, j], -1.0), 1.0)
            W[g, _W_ACTION + k, j] = a
            r = a * max_rate
            W[g, _W_RATE + k, j] = r
            s, c = sincos(W[g, _W_SIGMA + k, j])
            W[g, _W_SIN + k, j] = s
            W[g, _W_COS + k, j] = c
            s, c = sincos(hh * r)
            W[g, _W_SIN_PHI + k, j] = s
            W[g, _W_COS_PHI + k, j] = c


@njit(cache=True, error_model="numpy")
def _prepare_fixup(W, g, hh):
    """Redo with libm the sin/cos of angles too large for :func:`sincos`'s reduction
    (a scalar loop, run only for groups that hold such an angle)."""
    for j in range(LANES):
        for k in range(4):
            x = W[g, _W_SIGMA + k, j]
            if abs(x) > _SINCOS_LIMIT:
                W[g, _W_SIN + k, j], W[g, _W_COS + k, j] = math.sin(x), math.cos(x)
            x = hh * W[g, _W_RATE + k, j]
            if abs(x) > _SINCOS_LIMIT:
                W[g, _W_SIN_PHI + k, j], W[g, _W_COS_PHI + k, j] = math.sin(x), math.cos(x)


@njit(inline="always", cache=True, error_model="numpy")
def _lane_tuple4(W, g, row, j):
    return W[g, row, j], W[g, row + 1, j], W[g, row + 2, j], W[g, row + 3, j]


@njit(inline="always", cache=True, error_model="numpy")
def _lane_tuple12(W, g, row, j):
    return (
        W[g, row, j], W[g, row + 1, j], W[g, row + 2, j], W[g, row + 3, j],
        W[g, row + 4, j], W[g, row + 5, j], W[g, row + 6, j], W[g, row + 7, j],
        W[g, row + 8, j], W[g, row + 9, j], W[g, row + 10, j], W[g, row + 11, j],
    )  # fmt: skip


@njit(inline="always", cache=True, error_model="numpy")
def _lane_axes(W, g, j):
    """The 24 CMG-axis entries of lane ``j`` (:data:`cmg_gym.layout.AXES_KS`, ``AXES_KC``)."""
    return _lane_tuple12(W, g, _W_AXES, j) + _lane_tuple12(W, g, _W_AXES + 12, j)


@njit(inline="always", cache=True, error_model="numpy")
def _substep(W, g, hs, misaligned):
    """One RK4 substep for the lanes of group ``g``, in place (a vectorized loop), with the
    gimbal rates held; ``misaligned``: the CMG terms from the axes rows (tilted CMGs), else
    from the pyramid's cos/sin delta (a branch per group, outside the vectorized loop)."""
    if misaligned:
        for j in range(LANES):
            _substep_lane(W, g, j, hs, True)
    else:
        for j in range(LANES):
            _substep_lane(W, g, j, hs, False)


@njit(inline="always", cache=True, error_model="numpy")
def _substep_lane(W, g, j, hs, misaligned):
    hh = 0.5 * hs
    k6 = hs / 6.0
    J, Jinv = _lane_tuple9(W, g, _W_J, j), _lane_tuple9(W, g, _W_JINV, j)
    h, cd, sd = W[g, _W_H, j], W[g, _W_CD, j], W[g, _W_SD, j]
    e = (W[g, _W_TORQUE, j], W[g, _W_TORQUE + 1, j], W[g, _W_TORQUE + 2, j])
    q0, q1, q2, q3 = W[g, 0, j], W[g, 1, j], W[g, 2, j], W[g, 3, j]
    w1, w2, w3 = W[g, 4, j], W[g, 5, j], W[g, 6, j]
    s, c = _lane_tuple4(W, g, _W_SIN, j), _lane_tuple4(W, g, _W_COS, j)
    r = _lane_tuple4(W, g, _W_RATE, j)
    sp, cp = _lane_tuple4(W, g, _W_SIN_PHI, j), _lane_tuple4(W, g, _W_COS_PHI, j)
    # The two mid-point stages share their gimbal terms (the angles are exact).
    sm, cm = _rotate(s, c, sp, cp)
    sf, cf = _rotate(sm, cm, sp, cp)
    if misaligned:
        A = _lane_axes(W, g, j)
        g0 = _cmg_terms_axes(s, c, r, h, A)
        gm = _cmg_terms_axes(sm, cm, r, h, A)
        gf = _cmg_terms_axes(sf, cf, r, h, A)
    else:
        g0 = _cmg_terms(s, c, r, h, cd, sd)
        gm = _cmg_terms(sm, cm, r, h, cd, sd)
        gf = _cmg_terms(sf, cf, r, h, cd, sd)
    a0, a1, a2, a3, a4, a5, a6 = _derivative(q0, q1, q2, q3, w1, w2, w3, g0, J, Jinv, e)
    b0, b1, b2, b3, b4, b5, b6 = _derivative(
        q0 + hh * a0, q1 + hh * a1, q2 + hh * a2, q3 + hh * a3,
        w1 + hh * a4, w2 + hh * a5, w3 + hh * a6, gm, J, Jinv, e,
    )  # fmt: skip
    c0, c1, c2, c3, c4, c5, c6 = _derivative(
        q0 + hh * b0, q1 + hh * b1, q2 + hh * b2, q3 + hh * b3,
        w1 + hh * b4, w2 + hh * b5, w3 + hh * b6, gm, J, Jinv, e,
    )  # fmt: skip
    d0, d1, d2, d3, d4, d5, d6 = _derivative(
        q0 + hs * c0, q1 + hs * c1, q2 + hs * c2, q3 + hs * c3,
        w1 + hs * c4, w2 + hs * c5, w3 + hs * c6, gf, J, Jinv, e,
    )  # fmt: skip
    q0 += k6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
    q1 += k6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
    q2 += k6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
    q3 += k6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
    # one division, four products (written out: without fast-math LLVM keeps 4 divisions)
    inv_norm = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    W[g, 0, j] = q0 * inv_norm
    W[g, 1, j] = q1 * inv_norm
    W[g, 2, j] = q2 * inv_norm
    W[g, 3, j] = q3 * inv_norm
    W[g, 4, j] = w1 + k6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
    W[g, 5, j] = w2 + k6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5)
    W[g, 6, j] = w3 + k6 * (a6 + 2.0 * b6 + 2.0 * c6 + d6)
    for k in range(4):
        W[g, _W_SIN + k, j] = sf[k]
        W[g, _W_COS + k, j] = cf[k]


@njit(inline="always", cache=True, error_model="numpy")
def _start_gimbal(W, g):
    """With gimbal dynamics: keep the interval's starting sin/cos, angles offset 0."""
    for j in range(LANES):
        for k in range(4):
            W[g, _W_SIN0 + k, j] = W[g, _W_SIN + k, j]
            W[g, _W_COS0 + k, j] = W[g, _W_COS + k, j]
            W[g, _W_DELTA + k, j] = 0.0


@njit(inline="always", cache=True, error_model="numpy")
def _substep_gimbal(W, g, hs):
    """One RK4 substep of ``(q, omega, sigma, sigma_dot)`` with the gimbals' inertia and
    motors (:func:`_derivative_gimbal`), for the lanes of group ``g`` (a vectorized loop).
    The angles are integrated as offsets from the interval's start, whose sin/cos are
    turned by each stage's offset (kept small, so :func:`sincos` needs no fixup)."""
    hh = 0.5 * hs
    k6 = hs / 6.0
    for j in range(LANES):
        J, Jeff = _lane_tuple9(W, g, _W_J, j), _lane_tuple9(W, g, _W_GIM_EFF_INV, j)
        G = _lane_tuple12(W, g, _W_GIM_AXES, j)
        A = _lane_axes(W, g, j)
        jg = W[g, _W_GIM_INERTIA, j]
        gp = (jg, jg * W[g, _W_GIM_BANDWIDTH, j], W[g, _W_GIM_MAX_TORQUE, j])
        h = W[g, _W_H, j]
        e = (W[g, _W_TORQUE, j], W[g, _W_TORQUE + 1, j], W[g, _W_TORQUE + 2, j])
        q = _lane_tuple4(W, g, 0, j)
        w = (W[g, 4, j], W[g, 5, j], W[g, 6, j])
        d, v = _lane_tuple4(W, g, _W_DELTA, j), _lane_tuple4(W, g, _W_GRATE, j)
        s0, c0 = _lane_tuple4(W, g, _W_SIN0, j), _lane_tuple4(W, g, _W_COS0, j)
        r = _lane_tuple4(W, g, _W_RATE, j)
        aq, aw, ad, av = _derivative_gimbal(
            q[0], q[1], q[2], q[3], w[0], w[1], w[2], d, v, s0, c0, r, h, A, G, J, Jeff, gp, e
        )
        q1, w1 = _axpy4(q, hh, aq), _axpy3(w, hh, aw)
        bq, bw, bd, bv = _derivative_gimbal(
            q1[0], q1[1], q1[2], q1[3], w1[0], w1[1], w1[2], _axpy4(d, hh, ad),
            _axpy4(v, hh, av), s0, c0, r, h, A, G, J, Jeff, gp, e,
        )  # fmt: skip
        q2, w2 = _axpy4(q, hh, bq), _axpy3(w, hh, bw)
        cq, cw, cd, cv = _derivative_gimbal(
            q2[0], q2[1], q2[2], q2[3], w2[0], w2[1], w2[2], _axpy4(d, hh, bd),
            _axpy4(v, hh, bv), s0, c0, r, h, A, G, J, Jeff, gp, e,
        )  # fmt: skip
        q3, w3 = _axpy4(q, hs, cq), _axpy3(w, hs, cw)
        dq, dw, dd, dv = _derivative_gimbal(
            q3[0], q3[1], q3[2], q3[3], w3[0], w3[1], w3[2], _axpy4(d, hs, cd),
            _axpy4(v, hs, cv), s0, c0, r, h, A, G, J, Jeff, gp, e,
        )  # fmt: skip
        qn = _rk4_4(q, k6, aq, bq, cq, dq)
        wn = _rk4_3(w, k6, aw, bw, cw, dw)
        dn = _rk4_4(d, k6, ad, bd, cd, dd)
        vn = _rk4_4(v, k6, av, bv, cv, dv)
        inv_norm = 1.0 / math.sqrt(qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3])
        for k in range(4):
            W[g, k, j] = qn[k] * inv_norm
            W[g, _W_DELTA + k, j] = dn[k]
            W[g, _W_GRATE + k, j] = vn[k]
        for k in range(3):
            W[g, 4 + k, j] = wn[k]


@njit(inline="always", cache=True, error_model="numpy")
def _finish_gimbal(W, g):
    """With gimbal dynamics: the sin/cos of the interval's end angles, and its end rates
    as the step's rates (what ``y`` reports)."""
    for j in range(LANES):
        for k in range(4):
            sp, cp = sincos(W[g, _W_DELTA + k, j])
            s0, c0 = W[g, _W_SIN0 + k, j], W[g, _W_COS0 + k, j]
            W[g, _W_SIN + k, j] = s0 * cp + c0 * sp
            W[g, _W_COS + k, j] = c0 * cp - s0 * sp
            W[g, _W_RATE + k, j] = W[g, _W_GRATE + k, j]


@njit(inline="always", cache=True, error_model="numpy")
def _to_inertial(q0, q1, q2, q3, lx, ly, lz):
    """``R^T l`` with ``R = dcm(q)``: body components to inertial ones (Eq. 2)."""
    hix = (
        (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * lx
        + 2 * (q1 * q2 - q0 * q3) * ly
        + 2 * (q1 * q3 + q0 * q2) * lz
    )
    hiy = (
        2 * (q1 * q2 + q0 * q3) * lx
        + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * ly
        + 2 * (q2 * q3 - q0 * q1) * lz
    )
    hiz = (
        2 * (q1 * q3 - q0 * q2) * lx
        + 2 * (q2 * q3 + q0 * q1) * ly
        + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * lz
    )
    return hix, hiy, hiz


@njit(inline="always", cache=True, error_model="numpy")
def _derived_momentum(W, g, inertial):
    """The CMG and total momentum of the true cluster, over :func:`_derived`'s pyramid ones:
    the tilted axes' ``h sum gs_i``, and with gimbal dynamics the gimbals' own ``J_g G v``.
    (The singularity measure stays the pyramid's: it is what the observation and the
    controllers see.)"""
    o = _W_OUT - ERR_Q.start
    for j in range(LANES):
        J = _lane_tuple9(W, g, _W_J, j)
        A = _lane_axes(W, g, j)
        h = W[g, _W_H, j]
        s, c = _lane_tuple4(W, g, _W_SIN, j), _lane_tuple4(W, g, _W_COS, j)
        zero = (0.0, 0.0, 0.0, 0.0)
        hx, hy, hz, _, _, _ = _cmg_terms_axes(s, c, zero, h, A)
        if inertial:
            G = _lane_tuple12(W, g, _W_GIM_AXES, j)
            jg = W[g, _W_GIM_INERTIA, j]
            v = _lane_tuple4(W, g, _W_GRATE, j)
            hx += jg * (((G[0] * v[0] + G[1] * v[1]) + G[2] * v[2]) + G[3] * v[3])
            hy += jg * (((G[4] * v[0] + G[5] * v[1]) + G[6] * v[2]) + G[7] * v[3])
            hz += jg * (((G[8] * v[0] + G[9] * v[1]) + G[10] * v[2]) + G[11] * v[3])
        w1, w2, w3 = W[g, 4, j], W[g, 5, j], W[g, 6, j]
        lx, ly, lz = _body_momentum(w1, w2, w3, hx, hy, hz, J)
        hix, hiy, hiz = _to_inertial(W[g, 0, j], W[g, 1, j], W[g, 2, j], W[g, 3, j], lx, ly, lz)
        out = (hx, hy, hz, hix, hiy, hiz)
        for k in range(6):
            W[g, o + CMG_H.start + k, j] = out[k]


@njit(inline="always", cache=True, error_model="numpy")
def _derived(W, g, p):
    """Error quaternion and angle, singularity measure, CMG and total momentum, reward
    terms, into the output rows of group ``g`` (a vectorized loop)."""
    w_att, w_sing, m_safe = p[P_W_ATT], p[P_W_SING], p[P_M_SAFE]
    w_eff, w_rate, rate_scale = p[P_W_EFFORT], p[P_W_RATE], p[P_RATE_SCALE]
    o = _W_OUT - ERR_Q.start  # row of y's column k is o + k
    for j in range(LANES):
        J = _lane_tuple9(W, g, _W_J, j)
        h, cd, sd = W[g, _W_H, j], W[g, _W_CD, j], W[g, _W_SD, j]
        q0, q1, q2, q3 = W[g, 0, j], W[g, 1, j], W[g, 2, j], W[g, 3, j]
        w1, w2, w3 = W[g, 4, j], W[g, 5, j], W[g, 6, j]
        t0, t1 = W[g, _W_TARGET, j], W[g, _W_TARGET + 1, j]
        t2, t3 = W[g, _W_TARGET + 2, j], W[g, _W_TARGET + 3, j]
        s = (W[g, _W_SIN, j], W[g, _W_SIN + 1, j], W[g, _W_SIN + 2, j], W[g, _W_SIN + 3, j])
        c = (W[g, _W_COS, j], W[g, _W_COS + 1, j], W[g, _W_COS + 2, j], W[g, _W_COS + 3, j])
        # unit Jacobian Cn = C / h, rows x, y, z; m = det(Cn Cn^T)
        ax = (-cd * c[0], s[1], cd * c[2], -s[3])
        ay = (-s[0], -cd * c[1], s[2], cd * c[3])
        az = (sd * c[0], sd * c[1], sd * c[2], sd * c[3])
        a00 = ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2] + ax[3] * ax[3]
        a11 = ay[0] * ay[0] + ay[1] * ay[1] + ay[2] * ay[2] + ay[3] * ay[3]
        a22 = az[0] * az[0] + az[1] * az[1] + az[2] * az[2] + az[3] * az[3]
        a01 = ax[0] * ay[0] + ax[1] * ay[1] + ax[2] * ay[2] + ax[3] * ay[3]
        a02 = ax[0] * az[0] + ax[1] * az[1] + ax[2] * az[2] + ax[3] * az[3]
        a12 = ay[0] * az[0] + ay[1] * az[1] + ay[2] * az[2] + ay[3] * az[3]
        m = (
            a00 * (a11 * a22 - a12 * a12)
            - a01 * (a01 * a22 - a12 * a02)
            + a02 * (a01 * a12 - a11 * a02)
        )
        hx = h * (-cd * s[0] - c[1] + cd * s[2] + c[3])
        hy = h * (c[0] - cd * s[1] - c[2] + cd * s[3])
        hz = h * sd * (s[0] + s[1] + s[2] + s[3])
        # conj(q) (x) q_target, scalar part made >= 0
        e0 = q0 * t0 + q1 * t1 + q2 * t2 + q3 * t3
        e1 = q0 * t1 - q1 * t0 - q2 * t3 + q3 * t2
        e2 = q0 * t2 + q1 * t3 - q2 * t0 - q3 * t1
        e3 = q0 * t3 - q1 * t2 + q2 * t1 - q3 * t0
        sign = -1.0 if e0 < 0.0 else 1.0
        e0, e1, e2, e3 = sign * e0, sign * e1, sign * e2, sign * e3
        # 2 atan2(|v|, s) stays accurate near zero error, where acos loses digits
        angle = 2.0 * atan2_nonneg(math.sqrt(e1 * e1 + e2 * e2 + e3 * e3), e0)
        lx, ly, lz = _body_momentum(w1, w2, w3, hx, hy, hz, J)
        hix, hiy, hiz = _to_inertial(q0, q1, q2, q3, lx, ly, lz)
        a = (
            W[g, _W_ACTION, j], W[g, _W_ACTION + 1, j],
            W[g, _W_ACTION + 2, j], W[g, _W_ACTION + 3, j],
        )  # fmt: skip
        # Reward terms (documented in CMGSlewEnv): each <= 0
        r_att = -w_att * angle / math.pi
        r_sing = -w_sing * max(0.0, 1.0 - m / m_safe)
        r_eff = -w_eff * 0.25 * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
        r_rate = -w_rate * math.sqrt(w1 * w1 + w2 * w2 + w3 * w3) / rate_scale
        out = (e0, e1, e2, e3, angle, m, hx, hy, hz, hix, hiy, hiz)
        for k in range(12):
            W[g, o + ERR_Q.start + k, j] = out[k]
        for k in range(4):
            W[g, o + RATES.start + k, j] = W[g, _W_RATE + k, j]
        W[g, o + REWARD_TERMS.start, j] = r_att
        W[g, o + REWARD_TERMS.start + 1, j] = r_sing
        W[g, o + REWARD_TERMS.start + 2, j] = r_eff
        W[g, o + REWARD_TERMS.start + 3, j] = r_rate
        W[g, o + REWARD, j] = r_att + r_sing + r_eff + r_rate


@njit(cache=True, error_model="numpy")
def step_block(lo, hi, x, actions, q_target, time, torque, substeps, phys, p, axes, gim, grate,
               x_out, y, obs):  # fmt: skip
    """Envs ``lo:hi`` of :func:`step`: copy in, compute in SIMD groups, copy out.
    Returns the number of non-finite action entries seen (counting padded lanes).
    Compiled callers that add to the step (:mod:`cmg_gym.kernel_v1`) call it per block.

    ``axes`` ``(0 | 1 | N, AXES_SIZE)``: none (the pyramid), or the CMG axes; ``gim``
    ``(0 | 1 | N, GIM_SIZE)``: none (rates held, the paper's model), or the gimbal
    dynamics (which need ``axes``), with ``grate`` ``(N, 4)`` the gimbal rates at the
    interval's start."""
    ngroups = (hi - lo + LANES - 1) // LANES
    W = np.empty((ngroups, _W_ROWS, LANES))
    dt = p[P_DT]
    hs = dt / max(substeps, 1)
    shared_phys, shared_torque = phys.shape[0] == 1, torque.shape[0] == 1
    has_axes, inertial = axes.shape[0] > 0, gim.shape[0] > 0
    shared_axes, shared_gim = axes.shape[0] == 1, gim.shape[0] == 1
    split = int(gim[0, GIM_SPLIT]) if inertial else 1
    big_rate = 0.5 * hs * p[P_MAX_RATE] > _SINCOS_LIMIT
    nonfinite = 0
    for g in range(ngroups):
        # Copy in (scalar); a short last group repeats its last env.
        large = big_rate  # an angle too large for sincos's reduction
        for j in range(LANES):
            i = min(lo + g * LANES + j, hi - 1)
            for k in range(STATE_SIZE):
                W[g, k, j] = x[i, k]
            for k in range(4):
                W[g, _W_ACTION + k, j] = actions[i, k]
                W[g, _W_TARGET + k, j] = q_target[i, k]
                large |= abs(x[i, SIGMA.start + k]) > _SINCOS_LIMIT
                nonfinite += not math.isfinite(actions[i, k])
            ip = 0 if shared_phys else i
            for k in range(PHYS_SIZE):
                W[g, _W_PHYS + k, j] = phys[ip, k]
            it = 0 if shared_torque else i
            for k in range(3):
                W[g, _W_TORQUE + k, j] = torque[it, k]
            if has_axes:
                ia = 0 if shared_axes else i
                for k in range(AXES_SIZE):
                    W[g, _W_AXES + k, j] = axes[ia, k]
            if inertial:
                ig = 0 if shared_gim else i
                for k in range(GIM_SIZE):
                    W[g, _W_GIM + k, j] = gim[ig, k]
                for k in range(4):
                    W[g, _W_GRATE + k, j] = grate[i, k]
        _prepare(W, g, 0.5 * hs, p[P_MAX_RATE])
        if large:
            _prepare_fixup(W, g, 0.5 * hs)
        if inertial:
            _start_gimbal(W, g)
            for _ in range(substeps * split):
                _substep_gimbal(W, g, hs / split)
            _finish_gimbal(W, g)
        else:
            for _ in range(substeps):
                _substep(W, g, hs, has_axes)
        _derived(W, g, p)
        if has_axes:
            _derived_momentum(W, g, inertial)
    # Copy out (scalar).
    bound, horizon = p[P_OMEGA_BOUND], p[P_HORIZON]
    o = _W_OUT - ERR_Q.start
    for i in range(lo, hi):
        g, j = (i - lo) // LANES, (i - lo) % LANES
        for k in range(SIGMA.start):
            y[i, k] = x_out[i, k] = W[g, k, j]
        for k in range(4):
            s0 = x[i, SIGMA.start + k]
            if inertial:
                sigma = s0 + W[g, _W_DELTA + k, j]
            else:
                sigma = s0 + W[g, _W_RATE + k, j] * dt if substeps > 0 else s0
            y[i, SIGMA.start + k] = x_out[i, SIGMA.start + k] = sigma
        for k in range(ERR_Q.start, OUT_SIZE):
            y[i, k] = W[g, o + k, j]
        for k in range(4):
            obs[i, _O_ERR_Q + k] = W[g, _W_OUT + k, j]
            obs[i, _O_SIN + k] = W[g, _W_SIN + k, j]
            obs[i, _O_COS + k] = W[g, _W_COS + k, j]
        for k in range(3):
            obs[i, _O_OMEGA + k] = min(max(W[g, OMEGA.start + k, j], -bound), bound)
        obs[i, _O_MEASURE] = W[g, o + MEASURE, j]
        tc = min(max(time[i], 0.0), horizon)
        obs[i, _O_TIME] = tc
        obs[i, _O_TIME_LEFT] = horizon - tc
    return nonfinite


def _step_impl(x, actions, q_target, time, torque, substeps, phys, p, axes, gim, grate, x_out,
               y, obs):  # fmt: skip
    # Outputs are arguments: arrays allocated by numpy cost less to hand back than
    # arrays allocated here (~0.4 us each to box), which matters at batch size 1.
    n = x.shape[0]
    nblocks = (n + BLOCK - 1) // BLOCK
    nonfinite = 0
    for b in prange(nblocks):
        lo = b * BLOCK
        hi = min(n, lo + BLOCK)
        nonfinite += step_block(lo, hi, x, actions, q_target, time, torque, substeps, phys, p,
                                axes, gim, grate, x_out, y, obs)  # fmt: skip
    return nonfinite


def compiled_variant(fn, parallel: bool):
    """``fn`` compiled serial or threaded (its ``prange`` loops), cached on disk."""
    # A distinct function object per variant: numba's on-disk cache is keyed by the
    # function's qualified name, so two variants of one function would share a cache file.
    variant = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__)
    variant.__qualname__ = f"{fn.__qualname__}_{'parallel' if parallel else 'serial'}"
    return njit(cache=True, parallel=parallel, error_model="numpy")(variant)


_step_serial = compiled_variant(_step_impl, parallel=False)
_step_parallel = compiled_variant(_step_impl, parallel=True)


class VariantChooser:
    """Picks the serial or the threaded variant of a compiled function (``serial``,
    ``parallel``; the kernel's, and :mod:`cmg_gym.kernel_v1`'s) for a batch by their
    measured speed.

    Threads win on idle cores (~1.9x at 1024 envs on 2 cores) but stall when other work
    holds a core: OpenMP waits for a descheduled thread, and we measured the threaded
    kernel 50x slower than the serial one with a busy loop on the other core. The two
    variants give the same bits (``tests/test_kernel.py``), so the choice is free to
    follow the clock: the median of each variant's last ``WINDOW`` timings (seconds
    per env, per power-of-two batch size and substep count) decides. Every
    ``PROBE_EVERY`` calls or more, a burst of ``PROBE_LENGTH`` calls runs the other
    variant to notice when the situation turns, as long as probes have taken under
    ``PROBE_BUDGET`` of the time so far (a stalled probe is expensive). A call is only
    timed if the call before it used the same variant, so compilation, cache loads
    and threads waking from sleep are not counted. With one numba thread
    (``NUMBA_NUM_THREADS=1``) the serial kernel always runs.
    """

    WINDOW = 7
    PROBE_EVERY = 512
    PROBE_LENGTH = 4
    PROBE_BUDGET = 0.03

    def __init__(self, serial: Any = None, parallel: Any = None) -> None:
        self.serial, self.parallel = serial, parallel  # the two compiled variants
        # (threaded, n.bit_length(), substeps) -> recent seconds per env, and their median
        self.samples: dict[tuple[bool, int, int], list[float]] = {}
        self.medians: dict[tuple[bool, int, int], float] = {}
        self.last: dict[tuple[int, int], bool] = {}  # the variant each key ran last
        self.calls = self.last_probe = self.probe_left = 0
        self.total_time = self.probe_time = 0.0

    def choose(self, key: tuple[int, int]) -> tuple[bool, bool]:
        """(run the threaded variant?, is this a probe?) for a batch of this key."""
        self.calls += 1
        threaded, serial = self.medians.get((True, *key)), self.medians.get((False, *key))
        if threaded is None:  # measure threads first, then the serial kernel
            return True, False
        if serial is None:
            return False, False
        faster = threaded <= serial
        if self.probe_left == 0 and (
            self.calls - self.last_probe >= self.PROBE_EVERY
            and self.probe_time <= self.PROBE_BUDGET * self.total_time
        ):
            self.last_probe, self.probe_left = self.calls, self.PROBE_LENGTH
        if self.probe_left > 0:
            self.probe_left -= 1
            return not faster, True
        return faster, False

    def record(self, threaded: bool, key: tuple[int, int], per_env: float) -> None:
        if self.last.get(key) == threaded:
            k = (threaded, *key)
            s = self.samples.setdefault(k, [])
            s.append(per_env)
            del s[: -self.WINDOW]
            if len(s) >= 3:
                self.medians[k] = sorted(s)[len(s) // 2]
        self.last[key] = threaded

    def run(self, n: int, args: tuple, size: int = 0) -> Any:
        """One variant's result on ``args`` for a batch of ``n`` envs; ``size``: another
        key of the work per env (the kernel's substeps)."""
        if n < PARALLEL_MIN_BATCH or numba.get_num_threads() == 1:
            return self.serial(*args)
        key = (n.bit_length(), size)
        threaded, probe = self.choose(key)
        t0 = _time.perf_counter()
        nonfinite = (self.parallel if threaded else self.serial)(*args)
        elapsed = _time.perf_counter() - t0
        self.total_time += elapsed
        self.probe_time += elapsed if probe else 0.0
        self.record(threaded, key, elapsed / n)
        return nonfinite


_chooser = VariantChooser(_step_serial, _step_parallel)


class KernelModel:
    """What :func:`step` needs beyond the states: the RK4 ``substeps``, the shared
    parameter vector ``params`` ``(PARAM_SIZE,)`` and the physical rows ``phys``
    ``(M, PHYS_SIZE)``, one shared row (``M = 1``) or one per env (``M = N``); see
    :mod:`cmg_gym.layout`. Optional, for the task features of :mod:`cmg_gym.tasks`:
    ``axes`` ``(M, AXES_SIZE)``, the CMG axes of a misaligned cluster (no rows: the
    pyramid of Eq. 3), and ``gimbal`` ``(M, GIM_SIZE)``, the gimbal inertia and motor
    (no rows: the gimbal rates are held, the paper's model; rows need ``axes`` rows).
    Built by :attr:`cmg_gym.config.SlewConfig.kernel_model`; arrays are read-only."""

    __slots__ = ("substeps", "params", "phys", "axes", "gimbal")

    def __init__(
        self,
        substeps: int,
        params: np.ndarray,
        phys: np.ndarray,
        axes: np.ndarray | None = None,
        gimbal: np.ndarray | None = None,
    ) -> None:
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)):
            raise ValueError(f"substeps: must be an integer >= 1, got {substeps!r}")
        if substeps < 1:
            raise ValueError(f"substeps: must be >= 1, got {substeps}")
        params = np.ascontiguousarray(params, dtype=np.float64)
        phys = np.ascontiguousarray(phys, dtype=np.float64)
        axes = NO_AXES if axes is None else np.ascontiguousarray(axes, dtype=np.float64)
        gimbal = NO_GIMBAL if gimbal is None else np.ascontiguousarray(gimbal, dtype=np.float64)
        if params.shape != (PARAM_SIZE,):
            raise ValueError(f"kernel params: expected shape ({PARAM_SIZE},), got {params.shape}")
        if phys.ndim != 2 or phys.shape[1] != PHYS_SIZE or phys.shape[0] < 1:
            raise ValueError(f"kernel phys: expected shape (M, {PHYS_SIZE}), got {phys.shape}")
        if axes.ndim != 2 or axes.shape[1] != AXES_SIZE:
            raise ValueError(f"kernel axes: expected shape (M, {AXES_SIZE}), got {axes.shape}")
        if gimbal.ndim != 2 or gimbal.shape[1] != GIM_SIZE:
            raise ValueError(f"kernel gimbal: expected shape (M, {GIM_SIZE}), got {gimbal.shape}")
        if gimbal.shape[0] and not axes.shape[0]:
            raise ValueError("kernel gimbal: gimbal dynamics need the CMG axes rows (axes)")
        for a in (params, phys, axes, gimbal):
            a.setflags(write=False)
        self.substeps = int(substeps)
        self.params = params
        self.phys = phys
        self.axes = axes
        self.gimbal = gimbal

    @staticmethod
    def physical_row(
        inertia: np.ndarray, inertia_inv: np.ndarray, wheel_momentum: float, pyramid_angle: float
    ) -> np.ndarray:
        """One physical row ``(PHYS_SIZE,)`` of :mod:`cmg_gym.layout`."""
        row = np.empty(PHYS_SIZE)
        row[PHYS_J] = np.asarray(inertia, dtype=np.float64).reshape(9)
        row[PHYS_JINV] = np.asarray(inertia_inv, dtype=np.float64).reshape(9)
        row[PHYS_H] = wheel_momentum
        row[PHYS_COS_DELTA] = math.cos(pyramid_angle)
        row[PHYS_SIN_DELTA] = math.sin(pyramid_angle)
        return row

    @staticmethod
    def axes_rows(ks: np.ndarray, kc: np.ndarray) -> np.ndarray:
        """Axes rows ``(..., AXES_SIZE)`` from the unit-momentum coefficients ``ks``, ``kc``
        ``(..., 3, 4)`` (:func:`cmg_gym.physics.cmg_axes`)."""
        lead = ks.shape[:-2]
        return np.concatenate([ks.reshape(lead + (12,)), kc.reshape(lead + (12,))], axis=-1)

    @staticmethod
    def gimbal_rows(
        inertia: np.ndarray,
        gimbal_axes: np.ndarray,
        gimbal_inertia: float,
        bandwidth: float,
        max_torque: float,
        split: int,
    ) -> np.ndarray:
        """Gimbal rows ``(..., GIM_SIZE)``: body ``inertia`` ``(..., 3, 3)`` (gimbals
        included), ``gimbal_axes`` ``G`` ``(..., 3, 4)``, the gimbal inertia about its axis
        (kg m^2, > 0), the rate loop's bandwidth (rad/s), the motor's torque limit (N m,
        ``inf`` for none) and the RK4 steps per substep (``split``, >= 1)."""
        g = np.asarray(gimbal_axes, dtype=np.float64)
        eff = np.asarray(inertia, dtype=np.float64) - gimbal_inertia * (g @ np.swapaxes(g, -1, -2))
        lead = g.shape[:-2]
        row = np.empty(lead + (GIM_SIZE,))
        row[..., GIM_INERTIA] = gimbal_inertia
        row[..., GIM_BANDWIDTH] = bandwidth
        row[..., GIM_MAX_TORQUE] = max_torque
        row[..., GIM_EFF_INV] = np.linalg.inv(eff).reshape(lead + (9,))
        row[..., GIM_AXES] = g.reshape(lead + (12,))
        row[..., GIM_SPLIT] = split
        return row

    def with_phys(self, phys: np.ndarray) -> KernelModel:
        """The same model with other physical rows (e.g. one per env)."""
        return KernelModel(self.substeps, self.params, phys, self.axes, self.gimbal)

    def with_rows(
        self, phys: np.ndarray, axes: np.ndarray | None, gimbal: np.ndarray | None
    ) -> KernelModel:
        """The same model with other physical, axes and gimbal rows (None: none)."""
        return KernelModel(self.substeps, self.params, phys, axes, gimbal)

    @property
    def has_gimbal_dynamics(self) -> bool:
        """True when the gimbal rates are a state (gimbal inertia and motor)."""
        return self.gimbal.shape[0] > 0


NO_TORQUE = np.zeros((1, 3))
"""The torque argument meaning none (shared, read-only)."""
NO_TORQUE.setflags(write=False)
NO_RATES = np.zeros((0, 4))
"""The gimbal-rate argument of a model without gimbal dynamics."""
NO_RATES.setflags(write=False)


def _batch_size(
    x: np.ndarray,
    actions: np.ndarray | None,
    q_target: np.ndarray,
    time: np.ndarray,
    model: KernelModel,
    torque: np.ndarray,
    gimbal_rates: np.ndarray,
) -> int:
    """N, or ``ValueError`` on mismatched shapes (the compiled loops do not bounds-check)."""
    n = x.shape[0]
    rows = (1, n)
    if (
        x.shape != (n, STATE_SIZE)
        or q_target.shape != (n, 4)
        or time.shape != (n,)
        or (actions is not None and actions.shape != (n, 4))
        or model.phys.shape[0] not in rows
        or torque.shape not in ((1, 3), (n, 3))
        or model.axes.shape[0] not in (0, 1, n)
        or model.gimbal.shape[0] not in (0, 1, n)
        or gimbal_rates.shape != ((n, 4) if model.has_gimbal_dynamics else (0, 4))
    ):
        got = ", ".join(
            f"{name} {None if a is None else a.shape}"
            for name, a in (
                ("x", x), ("actions", actions), ("q_target", q_target), ("time", time),
                ("model.phys", model.phys), ("torque", torque), ("model.axes", model.axes),
                ("model.gimbal", model.gimbal), ("gimbal_rates", gimbal_rates),
            )
        )  # fmt: skip
        raise ValueError(
            "kernel: expected x (N, 11), actions (N, 4), q_target (N, 4), time (N,), "
            f"model.phys (1 or N, {PHYS_SIZE}), torque (1 or N, 3), model.axes and "
            "model.gimbal (0, 1 or N rows), gimbal_rates (N, 4) with gimbal rows and (0, 4) "
            f"without; got {got}"
        )
    return n


def step(
    x: np.ndarray,
    actions: np.ndarray,
    q_target: np.ndarray,
    time: np.ndarray,
    *,
    model: KernelModel,
    torque: np.ndarray | None = None,
    out: np.ndarray | None = None,
    gimbal_rates: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance packed states ``x = [q, omega, sigma]`` ``(N, 11)`` by one control interval.

    ``actions`` ``(N, 4)`` (float32 or float64) are normalized gimbal rates, clipped to
    [-1, 1] and scaled by the max gimbal rate, held over ``dt``: RK4 in
    ``model.substeps`` steps, the quaternion renormalized after each. ``q_target``
    ``(N, 4)``: the target attitudes. ``time`` ``(N,)`` is the time at the end of the
    interval (for the observation). ``torque``: an external torque (N m, body axes)
    held over the interval, ``(1, 3)`` shared or ``(N, 3)``; default none. ``x`` is
    not modified.

    With gimbal dynamics (``model.gimbal`` rows) the scaled actions are the rate loop's
    commands, ``gimbal_rates`` ``(N, 4)`` the actual rates at the interval's start (a
    state the caller keeps: ``y``'s rates are those at its end), and the gimbal angles
    are integrated with the rest.

    Returns ``(x_new, y, obs)``: the new packed state ``(N, 11)`` (written into ``out``
    if given, an array other than ``x``: the envs alternate two buffers), ``y``
    ``(N, 32)`` with the new state in columns 0:11, then the derived quantities, the
    applied rates and the reward terms (:mod:`cmg_gym.layout`), and the float32
    observation ``(N, 18)`` of :class:`cmg_gym.env.CMGSlewEnv`.

    Raises ``ValueError`` on mismatched shapes or a NaN/inf action; the finiteness
    check happens inside the compiled call (cheaper than a numpy pass), so ``out``
    may have been written, but ``x`` never is.
    """
    torque = NO_TORQUE if torque is None else torque
    rates = NO_RATES if gimbal_rates is None else np.ascontiguousarray(gimbal_rates, np.float64)
    n = _batch_size(x, actions, q_target, time, model, torque, rates)
    if out is None:
        out = np.empty((n, STATE_SIZE))
    elif out.shape != (n, STATE_SIZE) or out is x:
        raise ValueError(f"kernel: out must be a new ({n}, {STATE_SIZE}) array")
    return step_checked(x, actions, q_target, time, model, torque, out, rates)


def step_checked(
    x: np.ndarray,
    actions: np.ndarray,
    q_target: np.ndarray,
    time: np.ndarray,
    model: KernelModel,
    torque: np.ndarray,
    out: np.ndarray,
    gimbal_rates: np.ndarray = NO_RATES,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`step` without its argument checks, for callers that built every array to
    the kernel's shapes themselves (:class:`cmg_gym.core.SlewBatch`: at one env the checks
    are a third of a step's cost). Wrong shapes here are undefined behaviour."""
    n = x.shape[0]
    y = np.empty((n, OUT_SIZE))
    obs = np.empty((n, OBS_SIZE), dtype=np.float32)
    args = (x, actions, q_target, time, torque, model.substeps, model.phys, model.params,
            model.axes, model.gimbal, gimbal_rates, out, y, obs)  # fmt: skip
    if _step_serial(*args) if n < PARALLEL_MIN_BATCH else _chooser.run(n, args, model.substeps):
        raise nonfinite_action_error(actions)
    return out, y, obs


def nonfinite_action_error(actions: np.ndarray) -> ValueError:
    """The error for actions ``(N, 4)`` that hold NaN or inf, naming a row."""
    n = actions.shape[0]
    bad = np.flatnonzero(~np.all(np.isfinite(actions), axis=1))
    if n == 1:
        return ValueError(f"action: must be finite, got {actions[0].tolist()}")
    return ValueError(
        f"action: must be finite; {len(bad)} of {n} rows hold NaN/inf, e.g. row "
        f"{bad[0]}: {actions[bad[0]].tolist()}"
    )


def measure(
    x: np.ndarray,
    q_target: np.ndarray,
    time: np.ndarray,
    *,
    model: KernelModel,
    gimbal_rates: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``(y, obs)`` of :func:`step` for states ``x`` without advancing them (zero
    rates, or with gimbal dynamics the ``gimbal_rates`` given): error quaternion
    ``conj(q) (x) q_target`` (scalar part >= 0), attitude error angle (rad), normalized
    singularity measure, CMG momentum (body axes), total inertial momentum (Eq. 2), and
    the reward terms of that state at zero action."""
    rates = NO_RATES if gimbal_rates is None else np.ascontiguousarray(gimbal_rates, np.float64)
    n = _batch_size(x, None, q_target, time, model, NO_TORQUE, rates)
    y = np.empty((n, OUT_SIZE))
    obs = np.empty((n, OBS_SIZE), dtype=np.float32)
    # float32 zeros: the same compiled specialization as the usual float32 actions; serial,
    # since without substeps the call is cheap and would only skew _chooser's timings
    zeros = np.zeros((n, 4), dtype=np.float32)
    _step_serial(x, zeros, q_target, time, NO_TORQUE, 0, model.phys, model.params, model.axes,
                 model.gimbal, rates, np.empty_like(x), y, obs)  # fmt: skip
    return y, obs
