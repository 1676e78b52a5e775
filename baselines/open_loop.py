"""Open-loop gimbal-rate command generation (the paper's Formulation, Eqs. 1-8).

This module owns the open-loop problem (:class:`OpenLoopProblem`), the one
propagation of its kinematics (:func:`propagate_attitude`), the planned maneuver
(:class:`OpenLoopSolution`), the optimizer of Eq. (8) (:func:`multistart`,
:func:`refine_candidate` and :func:`optimize` on top of them) and the shipped plan
of the paper's slew (:func:`paper_solution`).

With no external torque the total inertial momentum ``H`` is constant (Eq. 2), so
the body rate is a function of the attitude and the gimbal angles alone,
``omega = I^-1 (R(q) H - h(sigma))`` (Eq. 5), and a maneuver is planned from the
kinematics only. The gimbal rates are polynomials in normalized time
``tau = t / T`` (Eq. 6),

    d sigma_i / d tau = sum_{k=1..N} p_ki tau^k,     sum_k p_ki = 0    (Eq. 7),

so they vanish at both ends (rest to rest, zero torque at the ends). The
parameters maximize the smallest singularity measure along the maneuver (Eq. 8),
solved by SLSQP in epigraph form: maximize ``z`` subject to ``m(sigma(tau_j)) >= z``
on a grid, the final attitude equal to the target, and (optionally, on by
default) the gimbals at given final angles (by default back at their initial
ones). The linear conditions (Eq. 7, gimbal end angles) are eliminated by an
orthonormal basis of their null space (plus a particular solution when the end
angles differ from the initial ones).

For ``H = 0`` (the paper's case) the kinematics ``q' = 0.5 T W(omega(sigma)) q``
are linear in ``q`` along a known ``sigma(tau)``, so one RK4 step is a 4x4 matrix
and the whole maneuver a product of them: every finite-difference perturbation of
the parameters is propagated in the same few batched numpy calls.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import null_space
from scipy.optimize import minimize

from cmg_gym import physics
from cmg_gym.params import CMGCluster, Maneuver, Spacecraft, unit_quaternion

FORMAT = "cmg-gym open-loop solution"
FORMAT_VERSION = 1
BOUNDARY_TOL = 1e-6
"""Largest boundary-condition residual a loaded or returned solution may have."""

START_SCALE = 0.3
"""Standard deviation of the random starts, in radians RMS of each basis profile."""
COARSE_STEPS = 50
"""RK4 steps (and grid of Eq. 8) of phase 1 of the multistart (at most the problem's)."""
COARSE_FTOL = 1e-6
COARSE_MAXITER = 100
"""SLSQP tolerance and iteration limit of phase 1: loose, to sort the local optima."""
FINE_FTOL = 1e-10
FINE_MAXITER = 300
"""SLSQP tolerance and iteration limit of phase 2, on the problem's own grid."""
FEASIBILITY_TOL = 1e-9
"""Largest final-attitude residual (and rate-limit violation per s of T) of a feasible run."""

_FD_STEP = 1e-7
_PROJECTION_TOL = 1e-10
"""Final-attitude residual (rad) at which :func:`plan_from_parameters` stops."""
_X_BOUND = 5.0


# ---------------------------------------------------------------------------
# The problem
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class OpenLoopProblem:
    """A rest-to-rest maneuver to plan, and how.

    Attitudes are scalar-first unit quaternions (body relative to inertial),
    ``duration`` T in s, ``total_momentum`` the constant inertial ``H`` (N m s, Eq. 2).
    ``degree`` N >= 4 is the highest power of tau in Eq. (6); ``steps`` the number of
    RK4 steps of the attitude propagation, whose nodes are also the grid of Eq. (8).
    ``return_gimbals`` adds ``sigma(T) = final_gimbal_angles``, by default (None) the
    initial angles; a re-plan from a mid-maneuver state sets the angles where the
    maneuver comes to rest (``h(sigma(T)) = R(q_T) H``). ``rate_limit`` (rad/s) adds
    ``|sigma_dot| <= rate_limit`` on the grid. ``final_time_bounds`` (s) makes T a free
    parameter in those bounds (``duration`` is then its initial guess); with
    ``min_measure`` set as well, the objective becomes the shortest T with
    ``m >= min_measure`` everywhere, since for ``H = 0`` a longer maneuver needs less
    CMG momentum and max-min m alone would only push T to its upper bound.
    """

    initial_attitude: np.ndarray
    target_attitude: np.ndarray
    duration: float = 150.0
    initial_gimbal_angles: np.ndarray = field(default_factory=lambda: np.zeros(4))
    total_momentum: np.ndarray = field(default_factory=lambda: np.zeros(3))
    spacecraft: Spacecraft = field(default_factory=Spacecraft)
    cluster: CMGCluster = field(default_factory=CMGCluster)
    degree: int = 4
    steps: int = 200
    return_gimbals: bool = True
    final_gimbal_angles: np.ndarray | None = None
    rate_limit: float | None = None
    final_time_bounds: tuple[float, float] | None = None
    min_measure: float | None = None

    def __post_init__(self) -> None:
        for name in ("initial_attitude", "target_attitude"):
            object.__setattr__(self, name, unit_quaternion(getattr(self, name), name))
        for name, size in (("initial_gimbal_angles", 4), ("total_momentum", 3)):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != (size,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: expected {size} finite numbers, got {arr.tolist()}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.final_gimbal_angles is not None:
            if not self.return_gimbals:
                raise ValueError("final_gimbal_angles: only used with return_gimbals")
            arr = np.array(self.final_gimbal_angles, dtype=np.float64)
            if arr.shape != (4,) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"final_gimbal_angles: expected 4 finite numbers, got {arr.tolist()}"
                )
            arr.setflags(write=False)
            object.__setattr__(self, "final_gimbal_angles", arr)
        if not (isinstance(self.duration, (int, float)) and math.isfinite(self.duration)):
            raise ValueError(f"duration: must be a finite number, got {self.duration!r}")
        if self.duration <= 0:
            raise ValueError(f"duration: must be > 0, got {self.duration}")
        object.__setattr__(self, "duration", float(self.duration))
        if isinstance(self.degree, bool) or not isinstance(self.degree, (int, np.integer)):
            raise ValueError(f"degree: must be an integer >= 4, got {self.degree!r}")
        if self.degree < 4:
            raise ValueError(f"degree: must be an integer >= 4, got {self.degree}")
        if isinstance(self.steps, bool) or not isinstance(self.steps, (int, np.integer)):
            raise ValueError(f"steps: must be an integer >= 10, got {self.steps!r}")
        if self.steps < 10:
            raise ValueError(f"steps: must be an integer >= 10, got {self.steps}")
        if self.rate_limit is not None and not self.rate_limit > 0:
            raise ValueError(f"rate_limit: must be > 0 rad/s or None, got {self.rate_limit}")
        if self.final_time_bounds is not None:
            lo, hi = (float(v) for v in self.final_time_bounds)
            if not 0 < lo < hi or not math.isfinite(hi):
                raise ValueError(f"final_time_bounds: need 0 < low < high, got {(lo, hi)}")
            object.__setattr__(self, "final_time_bounds", (lo, hi))
        if self.min_measure is not None:
            if self.final_time_bounds is None:
                raise ValueError("min_measure: only used with final_time_bounds (minimum time)")
            if not 0 < self.min_measure < self.cluster.max_singularity_measure:
                raise ValueError(f"min_measure: must lie in (0, 64/27), got {self.min_measure}")

    @classmethod
    def from_maneuver(cls, maneuver: Maneuver, **kwargs: Any) -> OpenLoopProblem:
        """The problem of a :class:`cmg_gym.params.Maneuver` (at rest at the start, so
        ``H = R^T h(sigma_0)``), other fields from ``kwargs``."""
        cluster = kwargs.get("cluster", CMGCluster())
        spacecraft = kwargs.get("spacecraft", Spacecraft())
        h0 = physics.cmg_momentum(maneuver.initial_gimbal_angles, cluster)
        total = physics.total_momentum_inertial(
            maneuver.initial_attitude, maneuver.initial_omega, h0, spacecraft.inertia
        )
        return cls(
            initial_attitude=maneuver.initial_attitude,
            target_attitude=maneuver.target_attitude,
            duration=maneuver.duration,
            initial_gimbal_angles=maneuver.initial_gimbal_angles,
            total_momentum=total,
            **kwargs,
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready fields (as a solution file stores them)."""
        return {
            "initial_attitude": self.initial_attitude.tolist(),
            "target_attitude": self.target_attitude.tolist(),
            "duration_s": self.duration,
            "initial_gimbal_angles": self.initial_gimbal_angles.tolist(),
            "total_momentum": self.total_momentum.tolist(),
            "inertia": self.spacecraft.inertia.tolist(),
            "wheel_momentum": self.cluster.wheel_momentum,
            "pyramid_angle": self.cluster.pyramid_angle,
            "max_gimbal_rate": self.cluster.max_gimbal_rate,
            "degree": self.degree,
            "steps": self.steps,
            "return_gimbals": self.return_gimbals,
            "final_gimbal_angles": (
                None if self.final_gimbal_angles is None else self.final_gimbal_angles.tolist()
            ),
            "rate_limit": self.rate_limit,
            "final_time_bounds_s": (
                None if self.final_time_bounds is None else list(self.final_time_bounds)
            ),
            "min_measure": self.min_measure,
        }

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> OpenLoopProblem:
        """The problem of :meth:`to_dict`'s fields."""
        bounds = p["final_time_bounds_s"]
        return cls(
            initial_attitude=p["initial_attitude"],
            target_attitude=p["target_attitude"],
            duration=p["duration_s"],
            initial_gimbal_angles=p["initial_gimbal_angles"],
            total_momentum=p["total_momentum"],
            spacecraft=Spacecraft(np.array(p["inertia"])),
            cluster=CMGCluster(p["wheel_momentum"], p["pyramid_angle"], p["max_gimbal_rate"]),
            degree=p["degree"],
            steps=p["steps"],
            return_gimbals=bool(p["return_gimbals"]),
            # absent from files written before re-planning existed
            final_gimbal_angles=p.get("final_gimbal_angles"),
            rate_limit=p["rate_limit"],
            final_time_bounds=None if bounds is None else tuple(bounds),
            min_measure=p["min_measure"],
        )

    @property
    def gimbal_target(self) -> np.ndarray:
        """The gimbal angles ``return_gimbals`` asks for at T (rad)."""
        if self.final_gimbal_angles is None:
            return self.initial_gimbal_angles
        return self.final_gimbal_angles

    @property
    def free_final_time(self) -> bool:
        """True when the final time is a free parameter."""
        return self.final_time_bounds is not None

    @property
    def zero_momentum(self) -> bool:
        """True when ``|H|`` is round-off (1e-9 of one wheel's momentum): then Eq. (5)
        is ``omega = -I^-1 h(sigma)`` and the fast linear propagation applies."""
        return float(np.linalg.norm(self.total_momentum)) <= 1e-9 * self.cluster.wheel_momentum


def paper_problem(**kwargs: Any) -> OpenLoopProblem:
    """The paper's slew: (0, -30, 0) deg -> (150, -30, 0) deg in 150 s, gimbals from 0."""
    return OpenLoopProblem.from_maneuver(Maneuver.paper(), **kwargs)


# ---------------------------------------------------------------------------
# Polynomial gimbal rates, Eqs. (6)-(7)
# ---------------------------------------------------------------------------


def _constraint_basis(degree: int, return_gimbals: bool) -> np.ndarray:
    """Orthonormal basis ``B`` (degree, r) of coefficient vectors meeting the linear
    end conditions: Eq. (7) (rate zero at tau = 1) and, if asked, zero net angle."""
    k = np.arange(1, degree + 1, dtype=np.float64)
    rows = [np.ones(degree)]
    if return_gimbals:
        rows.append(1.0 / (k + 1.0))
    return null_space(np.array(rows))


def _rate_basis(tau: np.ndarray, degree: int) -> np.ndarray:
    """``tau^k``, k = 1..N, ``(..., N)``: d sigma / d tau of Eq. (6)."""
    return np.asarray(tau, dtype=np.float64)[..., None] ** np.arange(1, degree + 1)


def _angle_basis(tau: np.ndarray, degree: int) -> np.ndarray:
    """``tau^(k+1) / (k+1)``, ``(..., N)``: the integral of Eq. (6) from 0."""
    k = np.arange(1, degree + 1)
    return np.asarray(tau, dtype=np.float64)[..., None] ** (k + 1) / (k + 1)


def _acceleration_basis(tau: np.ndarray, degree: int) -> np.ndarray:
    """``k tau^(k-1)``, ``(..., N)``: d^2 sigma / d tau^2."""
    k = np.arange(1, degree + 1)
    return k * np.asarray(tau, dtype=np.float64)[..., None] ** (k - 1)


# ---------------------------------------------------------------------------
# Attitude propagation, Eq. (5) with Euler parameters (Eq. 12)
# ---------------------------------------------------------------------------


def _right_product_matrix(omega: np.ndarray) -> np.ndarray:
    """``W`` with ``W q = q (x) (0, omega) = H(q)^T omega``, ``(..., 4, 4)``: Eq. (12) is
    ``q_dot = 0.5 W q``, written so that its linearity in ``q`` shows."""
    w1, w2, w3 = np.moveaxis(omega, -1, 0)
    z = np.zeros_like(w1)
    rows = ((z, -w1, -w2, -w3), (w1, z, w3, -w2), (w2, -w3, z, w1), (w3, w2, -w1, z))
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _rk4_step(
    x: np.ndarray, rate: Callable[[np.ndarray, int], np.ndarray], h: np.ndarray | float
) -> np.ndarray:
    """One classical RK4 step of ``x' = rate(x, stage)``, stage 0, 1, 2 being the step's
    start, midpoint and end. With ``x`` the identity and a rate linear in ``x`` this is
    the step's transition matrix."""
    k1 = rate(x, 0)
    k2 = rate(x + 0.5 * h * k1, 1)
    k3 = rate(x + 0.5 * h * k2, 1)
    k4 = rate(x + h * k3, 2)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _chain_product(phi: np.ndarray) -> np.ndarray:
    """``phi[..., M-1, :, :] @ ... @ phi[..., 0, :, :]`` by pairwise (tree) reduction."""
    while phi.shape[-3] > 1:
        if phi.shape[-3] % 2:
            last = phi[..., -1:, :, :]
            pairs = phi[..., 1:-1:2, :, :] @ phi[..., 0:-1:2, :, :]
            phi = np.concatenate([pairs, last], axis=-3)
        else:
            phi = phi[..., 1::2, :, :] @ phi[..., 0::2, :, :]
    return phi[..., 0, :, :]


def _body_rate(q: np.ndarray | None, sigma: np.ndarray, problem: OpenLoopProblem) -> np.ndarray:
    """``omega = I^-1 (R(q) H - h(sigma))`` (Eq. 5); ``q`` is not needed when ``H = 0``."""
    h = physics.cmg_momentum(sigma, problem.cluster)
    if problem.zero_momentum:
        return -h @ problem.spacecraft.inertia_inv.T
    return physics.body_rate_from_momentum(
        q, problem.total_momentum, h, problem.spacecraft.inertia_inv
    )


def _normalized(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def propagate_attitude(
    problem: OpenLoopProblem,
    sigma: np.ndarray,
    final_time: np.ndarray | float,
    initial: np.ndarray | None = None,
    step: np.ndarray | float | None = None,
    nodes: bool = False,
) -> np.ndarray:
    """The attitude along gimbal-angle histories by Eq. (5): classical RK4 in normalized time.

    ``sigma`` ``(..., 2M+1, 4)``: the gimbal angles at every stage time of M RK4 steps
    (the nodes and the midpoints between them). ``final_time`` T (s), ``initial`` (the
    quaternion at the first node, default the problem's initial attitude) and ``step``
    (h in normalized time, default ``1 / M``) broadcast over the leading axes. Returns
    the unit quaternion at the last node ``(..., 4)``, or with ``nodes`` at every node
    ``(..., M+1, 4)``.

    Per unit tau the attitude obeys Eq. (12), ``q' = 0.5 T W(omega) q``, with the body
    rate of Eq. (5). When ``H = 0`` the rate ``-I^-1 h(sigma)`` does not depend on
    ``q``: the equation is linear, each step a 4x4 matrix, and every step of every
    history is formed in one batch (without ``nodes``, multiplied in a tree).
    Otherwise the steps run in turn, ``q`` renormalized at each node since ``R(q)`` in
    Eq. (5) is a rotation only for a unit ``q``. This is the only propagation of the
    plan's kinematics: the optimizer's constraint, the stored reference and its
    evaluation between nodes all call it.
    """
    sigma = np.asarray(sigma, dtype=np.float64)
    m = (sigma.shape[-2] - 1) // 2
    if sigma.shape[-1] != 4 or sigma.shape[-2] != 2 * m + 1 or m < 1:
        raise ValueError(f"sigma: expected (..., 2M+1, 4) stage angles, got {sigma.shape}")
    scale = 0.5 * np.asarray(final_time, dtype=np.float64)
    q0 = problem.initial_attitude if initial is None else np.asarray(initial, dtype=np.float64)
    h: np.ndarray | float = 1.0 / m if step is None else np.asarray(step, dtype=np.float64)
    stage = (slice(0, -1, 2), slice(1, None, 2), slice(2, None, 2))
    if problem.zero_momentum:
        a = scale[..., None, None, None] * _right_product_matrix(_body_rate(None, sigma, problem))
        a_stages = [a[..., s, :, :] for s in stage]
        hs = h if step is None else h[..., None, None, None]
        phi = _rk4_step(np.eye(4), lambda x, i: a_stages[i] @ x, hs)
        if not nodes:
            return _normalized((_chain_product(phi) @ q0[..., None])[..., 0])
        q = np.broadcast_to(q0, phi.shape[:-3] + (4,))
        out = [q]
        for n in range(m):
            q = _normalized((phi[..., n, :, :] @ q[..., None])[..., 0])
            out.append(q)
        return np.stack(out, axis=-2)
    s_stages = [sigma[..., s, :] for s in stage]
    scale = scale[..., None]
    hs = h if step is None else h[..., None]
    q = np.broadcast_to(q0, np.broadcast_shapes(q0.shape, sigma.shape[:-2] + (4,)))
    out = [q]
    for n in range(m):

        def rate(qq: np.ndarray, i: int, n: int = n) -> np.ndarray:
            w = _body_rate(qq, s_stages[i][..., n, :], problem)
            return scale * (_right_product_matrix(w) @ qq[..., None])[..., 0]

        q = _normalized(_rk4_step(q, rate, hs))
        out.append(q)
    return np.stack(out, axis=-2) if nodes else q


def attitude_residual(q_final: np.ndarray, q_target: np.ndarray) -> np.ndarray:
    """Vector part of ``conj(q_final) (x) q_target``: zero iff the attitudes agree."""
    return physics.quaternion_multiply(physics.quaternion_conjugate(q_final), q_target)[..., 1:]


# ---------------------------------------------------------------------------
# The solution
# ---------------------------------------------------------------------------


def _table_steps(problem: OpenLoopProblem, final_time: float) -> int:
    """RK4 steps of a solution's stored attitude: the problem's grid or 0.1 s, if finer."""
    return max(problem.steps, int(math.ceil(final_time / 0.1)))


@dataclass(frozen=True, eq=False)
class OpenLoopSolution:
    """A planned maneuver: Eq. (6) coefficients and everything derived from them.

    ``coefficients`` (N, 4): ``p_ki`` of Eq. (6) in normalized time, so
    ``sigma_dot_i(t) = sum_k p_ki (t/T)^k / T``. Before 0 the reference rests at the
    initial state and after T at the final one. ``diagnostics`` holds the solver's
    report (see :func:`optimize`).
    """

    problem: OpenLoopProblem
    coefficients: np.ndarray
    final_time: float
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = np.array(self.coefficients, dtype=np.float64)
        if c.shape != (self.problem.degree, 4) or not np.all(np.isfinite(c)):
            raise ValueError(
                f"coefficients: expected ({self.problem.degree}, 4) finite numbers, got {c.shape}"
            )
        c.setflags(write=False)
        object.__setattr__(self, "coefficients", c)
        if not (math.isfinite(self.final_time) and self.final_time > 0):
            raise ValueError(f"final_time: must be a finite number > 0, got {self.final_time}")
        object.__setattr__(self, "final_time", float(self.final_time))
        object.__setattr__(self, "_table", self._attitude_table())

    # -- gimbals -------------------------------------------------------------

    def _tau(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(t, dtype=np.float64) / self.final_time, 0.0, 1.0)

    def gimbal_angles(self, t: np.ndarray | float) -> np.ndarray:
        """Reference gimbal angles ``sigma_R(t)`` (rad), ``(..., 4)`` for ``t`` (s) of any shape."""
        basis = _angle_basis(self._tau(t), self.problem.degree)
        return self.problem.initial_gimbal_angles + basis @ self.coefficients

    def gimbal_rates(self, t: np.ndarray | float) -> np.ndarray:
        """Reference gimbal rates ``sigma_dot_R(t)`` (rad/s), ``(..., 4)``; zero outside [0, T]."""
        t = np.asarray(t, dtype=np.float64)
        inside = ((t >= 0.0) & (t <= self.final_time))[..., None]
        # Eq. (6)
        rates = _rate_basis(self._tau(t), self.problem.degree) @ self.coefficients
        return np.where(inside, rates / self.final_time, 0.0)

    def gimbal_accelerations(self, t: np.ndarray | float) -> np.ndarray:
        """``sigma_ddot_R(t)`` (rad/s^2), ``(..., 4)``; zero outside [0, T]."""
        t = np.asarray(t, dtype=np.float64)
        inside = ((t >= 0.0) & (t <= self.final_time))[..., None]
        acc = _acceleration_basis(self._tau(t), self.problem.degree) @ self.coefficients
        return np.where(inside, acc / self.final_time**2, 0.0)

    def cmg_momentum(self, t: np.ndarray | float) -> np.ndarray:
        """CMG momentum ``h(sigma_R(t))`` (N m s, body axes), ``(..., 3)`` (Eq. 3)."""
        return physics.cmg_momentum(self.gimbal_angles(t), self.problem.cluster)

    def cmg_torque(self, t: np.ndarray | float) -> np.ndarray:
        """CMG momentum rate ``tau = C(sigma_R) sigma_dot_R`` (N m), ``(..., 3)`` (Eq. 4)."""
        c = physics.cmg_jacobian(self.gimbal_angles(t), self.problem.cluster)
        return np.einsum("...ij,...j->...i", c, self.gimbal_rates(t))

    def singularity_measure(self, t: np.ndarray | float) -> np.ndarray:
        """Normalized ``m = det(Cn Cn^T)`` along the reference, ``(...)``."""
        return physics.singularity_measure(
            self.gimbal_angles(t), self.problem.cluster.pyramid_angle
        )

    # -- attitude ------------------------------------------------------------

    def _attitude_table(self) -> np.ndarray:
        """Quaternions at the nodes of a fine grid (0.1 s or finer), by Eq. (5)."""
        n = _table_steps(self.problem, self.final_time)
        tau = np.linspace(0.0, 1.0, 2 * n + 1)
        sigma = self.gimbal_angles(tau * self.final_time)
        return propagate_attitude(self.problem, sigma, self.final_time, nodes=True)

    def quaternion(self, t: np.ndarray | float) -> np.ndarray:
        """Reference attitude ``q_ref(t)``, ``(..., 4)``: the stored fine-grid node at or
        before ``t``, then one RK4 step to ``t`` exactly."""
        tau = self._tau(t)
        n = self._table.shape[0] - 1
        idx = np.minimum(np.floor(tau * n).astype(int), n - 1)
        tau0 = idx / n
        h = tau - tau0
        stages = tau0[..., None] + h[..., None] * np.array([0.0, 0.5, 1.0])
        sigma = self.gimbal_angles(stages * self.final_time)
        return propagate_attitude(
            self.problem, sigma, self.final_time, initial=self._table[idx], step=h
        )

    def body_rate(self, t: np.ndarray | float) -> np.ndarray:
        """Reference body rate ``omega_ref(t) = I^-1 (R H - h)`` (rad/s), ``(..., 3)`` (Eq. 5)."""
        p = self.problem
        h = self.cmg_momentum(t)
        return physics.body_rate_from_momentum(
            self.quaternion(t), p.total_momentum, h, p.spacecraft.inertia_inv
        )

    @property
    def final_attitude(self) -> np.ndarray:
        """The planned attitude at T (from the fine grid)."""
        return self._table[-1].copy()

    # -- checks and summaries -------------------------------------------------

    def boundary_residuals(self) -> dict[str, float]:
        """Residuals of every boundary condition (rad, rad/s), from the fine grid."""
        p = self.problem
        t_end = self.final_time
        res = {
            "final_attitude": float(
                np.max(np.abs(attitude_residual(self.final_attitude, p.target_attitude)))
            ),
            "initial_gimbal_rates": float(np.max(np.abs(self.gimbal_rates(0.0)))),
            "final_gimbal_rates": float(np.max(np.abs(self.gimbal_rates(t_end)))),
        }
        if p.return_gimbals:
            res["gimbal_return"] = float(
                np.max(np.abs(self.gimbal_angles(t_end) - p.gimbal_target))
            )
        return res

    def min_singularity_measure(self, samples: int = 3001) -> float:
        """Smallest ``m`` over ``samples`` evenly spaced times in [0, T]."""
        t = np.linspace(0.0, self.final_time, samples)
        return float(self.singularity_measure(t).min())

    def max_gimbal_rate(self, samples: int = 3001) -> float:
        """Largest ``|sigma_dot_i|`` (rad/s) over [0, T]."""
        t = np.linspace(0.0, self.final_time, samples)
        return float(np.abs(self.gimbal_rates(t)).max())

    # -- persistence ---------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description: the problem, the coefficients and the diagnostics."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "problem": self.problem.to_dict(),
            "final_time_s": self.final_time,
            "coefficients": self.coefficients.tolist(),
            "diagnostics": self.diagnostics,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "solution") -> OpenLoopSolution:
        """Rebuild and validate a solution; ``ValueError`` naming ``source`` and the
        problem when the data are malformed or no longer meet the boundary conditions."""
        try:
            if data.get("format") != FORMAT or data.get("version") != FORMAT_VERSION:
                raise ValueError(
                    f"not a '{FORMAT}' version {FORMAT_VERSION} file "
                    f"(format={data.get('format')!r}, version={data.get('version')!r})"
                )
            problem = OpenLoopProblem.from_dict(data["problem"])
            sol = cls(problem, data["coefficients"], data["final_time_s"], data["diagnostics"])
        except (KeyError, TypeError, ValueError) as exc:
            detail = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"{source}: corrupted open-loop solution: {detail}") from None
        worst = max(sol.boundary_residuals().items(), key=lambda kv: kv[1])
        if worst[1] > BOUNDARY_TOL:
            raise ValueError(
                f"{source}: corrupted open-loop solution: boundary condition {worst[0]!r} "
                f"misses by {worst[1]:.3g} (> {BOUNDARY_TOL}) for the maneuver "
                f"{describe(problem)}"
            )
        return sol

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the solution as JSON (atomically)."""
        from cmg_gym.io import write_json

        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> OpenLoopSolution:
        """Read and validate a file written by :meth:`save`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: corrupted open-loop solution: not JSON ({exc})") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: corrupted open-loop solution: not a JSON object")
        return cls.from_dict(data, source=str(path))


def describe(problem: OpenLoopProblem) -> str:
    """One line naming a maneuver: Euler angles (deg), duration, initial gimbal angles."""
    e0 = np.degrees(physics.quaternion_to_euler321(problem.initial_attitude))
    e1 = np.degrees(physics.quaternion_to_euler321(problem.target_attitude))
    s0 = np.degrees(problem.initial_gimbal_angles)

    def fmt(v: np.ndarray) -> str:
        # + 0.0 turns the -0.0 of round-off into 0.0
        return "(" + ", ".join(f"{round(x, 1) + 0.0:.1f}" for x in v) + ")"

    return (
        f"3-2-1 Euler {fmt(e0)} deg -> {fmt(e1)} deg in {problem.duration:g} s, "
        f"gimbals from {fmt(s0)} deg"
    )


# ---------------------------------------------------------------------------
# The optimizer
# ---------------------------------------------------------------------------


class _Transcription:
    """The SLSQP variables ``v = [x (r*4), z, (T)]`` and the constraint functions.

    The coefficients of Eq. (6) are ``offset + basis x``: ``basis`` spans those meeting
    the linear end conditions with zero right-hand side, ``offset`` (None when the
    gimbals return to their initial angles) is the least-norm coefficient set that
    turns the gimbals to ``final_gimbal_angles``. The basis depends on the degree and
    ``return_gimbals`` only, so variables carry over between grids (phase 1 -> 2).
    """

    def __init__(self, problem: OpenLoopProblem) -> None:
        self.problem = problem
        m = problem.steps
        tau_stages = np.linspace(0.0, 1.0, 2 * m + 1)
        # Scale the basis so each parameter is one radian RMS of gimbal-angle profile
        # (the raw coefficients cancel each other by orders of magnitude). The RMS is
        # taken on a fixed grid so parameters mean the same on every propagation grid.
        raw = _constraint_basis(problem.degree, problem.return_gimbals)
        rms_grid = np.linspace(0.0, 1.0, 401)
        g = _angle_basis(rms_grid, problem.degree) @ raw / math.sqrt(rms_grid.size)
        self.basis = raw @ np.linalg.inv(np.linalg.qr(g, mode="r"))
        self.r = self.basis.shape[1]
        self.nx = 4 * self.r
        self.free_t = problem.free_final_time
        self.nv = self.nx + 1 + int(self.free_t)
        # sigma at the stage times = sigma_0 + G x (x reshaped (r, 4))
        self.g_stages = _angle_basis(tau_stages, problem.degree) @ self.basis
        self.g_nodes = self.g_stages[::2]
        self.rate_nodes = _rate_basis(tau_stages[::2], problem.degree) @ self.basis
        self.offset: np.ndarray | None = None
        self.sigma_stages = problem.initial_gimbal_angles
        self.sigma_nodes0 = problem.initial_gimbal_angles
        self.rate_nodes0: np.ndarray | float = 0.0
        if problem.final_gimbal_angles is not None:
            k = np.arange(1, problem.degree + 1, dtype=np.float64)
            rows = np.array([np.ones(problem.degree), 1.0 / (k + 1.0)])
            turn = problem.final_gimbal_angles - problem.initial_gimbal_angles
            self.offset = np.linalg.pinv(rows) @ np.stack([np.zeros(4), turn])
            self.sigma_stages = self.sigma_stages + (
                _angle_basis(tau_stages, problem.degree) @ self.offset
            )
            self.sigma_nodes0 = self.sigma_stages[::2]
            self.rate_nodes0 = _rate_basis(tau_stages[::2], problem.degree) @ self.offset
        self._cache_key: bytes | None = None
        self._cache: tuple[np.ndarray, np.ndarray] | None = None

    def split(self, v: np.ndarray) -> tuple[np.ndarray, float, float]:
        x = v[: self.nx].reshape(self.r, 4)
        t_final = v[self.nx + 1] if self.free_t else self.problem.duration
        return x, v[self.nx], float(t_final)

    def coefficients(self, v: np.ndarray) -> np.ndarray:
        c = self.basis @ self.split(v)[0]
        return c if self.offset is None else c + self.offset

    def parameters(self, coefficients: np.ndarray) -> np.ndarray:
        """The basis parameters ``x`` (r*4,) closest (least squares) to Eq. (6)
        coefficients ``(N, 4)``, inside the box of :meth:`bounds`."""
        c = np.asarray(coefficients, dtype=np.float64)
        if c.shape != (self.problem.degree, 4) or not np.all(np.isfinite(c)):
            raise ValueError(
                f"initial: expected ({self.problem.degree}, 4) finite coefficients, got {c.shape}"
            )
        if self.offset is not None:
            c = c - self.offset
        x = np.linalg.lstsq(self.basis, c, rcond=None)[0]
        return np.clip(x.reshape(-1), -_X_BOUND, _X_BOUND)

    def _attitude(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Attitude residual (3,) and its Jacobian (3, nv) by batched forward differences."""
        key = v.tobytes()
        if key == self._cache_key and self._cache is not None:
            return self._cache
        x, _, t_final = self.split(v)
        npert = self.nx + int(self.free_t)
        eye = np.eye(npert) * _FD_STEP
        dx = np.concatenate([np.zeros((1, npert)), eye])
        xs = x.reshape(-1)[None, :] + dx[:, : self.nx]
        if self.free_t:
            # the time perturbation is relative, since T is in seconds
            ts = t_final * (1.0 + dx[:, self.nx])
        else:
            ts = np.full(dx.shape[0], t_final)
        sigma = self.sigma_stages + np.einsum(
            "sr,prg->psg", self.g_stages, xs.reshape(-1, self.r, 4)
        )
        qf = propagate_attitude(self.problem, sigma, ts)
        res = attitude_residual(qf, self.problem.target_attitude)
        jac = np.zeros((3, self.nv))
        d = (res[1:] - res[0]).T / _FD_STEP
        jac[:, : self.nx] = d[:, : self.nx]
        if self.free_t:
            jac[:, self.nx + 1] = d[:, self.nx] / t_final
        self._cache_key, self._cache = key, (res[0], jac)
        return self._cache

    def attitude_fun(self, v: np.ndarray) -> np.ndarray:
        return self._attitude(v)[0]

    def attitude_jac(self, v: np.ndarray) -> np.ndarray:
        return self._attitude(v)[1]

    def sigma_nodes(self, v: np.ndarray) -> np.ndarray:
        x = self.split(v)[0]
        return self.sigma_nodes0 + self.g_nodes @ x

    def measure(self, v: np.ndarray) -> np.ndarray:
        """``m(sigma(tau_j)) - z`` on the nodes (Eq. 8 in epigraph form)."""
        z = v[self.nx]
        delta = self.problem.cluster.pyramid_angle
        return physics.singularity_measure(self.sigma_nodes(v), delta) - z

    def measure_jac(self, v: np.ndarray) -> np.ndarray:
        delta = self.problem.cluster.pyramid_angle
        grad = physics.singularity_gradient(self.sigma_nodes(v), delta)  # (J, 4)
        jac = np.zeros((grad.shape[0], self.nv))
        # d sigma_jg / d x_rg = G_jr
        jac[:, : self.nx] = (self.g_nodes[:, :, None] * grad[:, None, :]).reshape(grad.shape[0], -1)
        jac[:, self.nx] = -1.0
        return jac

    def rate(self, v: np.ndarray) -> np.ndarray:
        """``rate_limit T -+ d sigma / d tau >= 0`` on the nodes."""
        x, _, t_final = self.split(v)
        d = (self.rate_nodes @ x + self.rate_nodes0).reshape(-1)
        lim = self.problem.rate_limit * t_final
        return np.concatenate([lim - d, lim + d])

    def rate_jac(self, v: np.ndarray) -> np.ndarray:
        j = self.rate_nodes.shape[0]
        dd = np.einsum("jr,gh->jgrh", self.rate_nodes, np.eye(4)).reshape(j * 4, self.nx)
        jac = np.zeros((2 * j * 4, self.nv))
        jac[: j * 4, : self.nx] = -dd
        jac[j * 4 :, : self.nx] = dd
        if self.free_t:
            jac[:, self.nx + 1] = self.problem.rate_limit
        return jac

    def objective(self, v: np.ndarray) -> tuple[float, np.ndarray]:
        grad = np.zeros(self.nv)
        if self.problem.min_measure is not None:
            grad[self.nx + 1] = 1.0 / self.problem.duration
            return float(v[self.nx + 1] / self.problem.duration), grad
        grad[self.nx] = -1.0
        return -float(v[self.nx]), grad

    def constraints(self) -> list[dict[str, Any]]:
        cons = [
            {"type": "eq", "fun": self.attitude_fun, "jac": self.attitude_jac},
            {"type": "ineq", "fun": self.measure, "jac": self.measure_jac},
        ]
        if self.problem.rate_limit is not None:
            cons.append({"type": "ineq", "fun": self.rate, "jac": self.rate_jac})
        return cons

    def bounds(self) -> list[tuple[float | None, float | None]]:
        # Each parameter is radians RMS of a gimbal-angle profile; the box keeps SLSQP
        # from wandering off to huge angles from starts far from feasible.
        b: list[tuple[float | None, float | None]] = [(-_X_BOUND, _X_BOUND)] * self.nx
        b.append((self.problem.min_measure or 0.0, None))
        if self.free_t:
            b.append(self.problem.final_time_bounds)
        return b

    def initial(self, x: np.ndarray) -> np.ndarray:
        v = np.zeros(self.nv)
        v[: self.nx] = x
        if self.free_t:
            v[self.nx + 1] = self.problem.duration
        v[self.nx] = float(np.min(self.measure(v)))
        if self.problem.min_measure is not None:
            v[self.nx] = max(v[self.nx], self.problem.min_measure)
        return v

    def polish(self, v: np.ndarray, iterations: int = 5) -> np.ndarray:
        """Gauss-Newton minimum-norm steps onto the final-attitude constraint."""
        v = v.copy()
        free = slice(0, self.nx)
        for _ in range(iterations):
            res, jac = self._attitude(v)
            if np.max(np.abs(res)) < 1e-13:
                break
            j = jac[:, free]
            v[free] -= j.T @ np.linalg.solve(j @ j.T, res)
        return v


@dataclass(frozen=True, eq=False)
class Candidate:
    """One SLSQP run of Eq. (8) from one start: the local optimum it reached.

    ``problem``: the problem it was solved on (for phase 1, its coarse-grid copy).
    ``variables``: the SLSQP variables ``[x, z, (T)]`` (``x`` the parameters of the
    scaled constraint basis, radians RMS of gimbal-angle profile; ``z`` the epigraph
    variable; T the final time, when free), polished onto the final-attitude
    constraint; :func:`refine_candidate` restarts from them. ``coefficients`` (N, 4)
    and ``final_time`` (s): the plan they stand for. ``objective``: ``-min m`` on the
    grid, or ``T / duration`` for minimum time; ``min_measure``: the grid's min m;
    ``feasible``: every constraint met (:data:`FEASIBILITY_TOL`); ``success``,
    ``iterations``, ``message``: SLSQP's own report.
    """

    problem: OpenLoopProblem
    variables: np.ndarray
    coefficients: np.ndarray
    final_time: float
    objective: float
    min_measure: float
    feasible: bool
    success: bool
    iterations: int
    message: str

    def solution(self, diagnostics: dict[str, Any] | None = None) -> OpenLoopSolution:
        """The candidate as a plan of its problem (as solved: not polished onto the
        solution's finer attitude grid, which :func:`optimize` does for its winner)."""
        return OpenLoopSolution(
            self.problem, self.coefficients, self.final_time, dict(diagnostics or {})
        )


def _run(tr: _Transcription, v0: np.ndarray, ftol: float, maxiter: int) -> Candidate:
    """One SLSQP run, polished onto the attitude constraint, with its outcome."""
    problem = tr.problem
    out = minimize(
        tr.objective,
        v0,
        jac=True,
        method="SLSQP",
        bounds=tr.bounds(),
        constraints=tr.constraints(),
        options={"maxiter": maxiter, "ftol": ftol},
    )
    v = tr.polish(out.x)
    feasible = bool(np.max(np.abs(tr.attitude_fun(v))) < FEASIBILITY_TOL)
    if problem.rate_limit is not None:
        feasible &= bool(np.min(tr.rate(v)) > -FEASIBILITY_TOL * problem.duration)
    # recomputed after polishing: the epigraph variable z may lag the true minimum
    z = float(np.min(tr.measure(v)) + v[tr.nx])
    if problem.min_measure is not None:
        feasible &= z >= problem.min_measure - 1e-6
        value = float(v[tr.nx + 1] / problem.duration)
    else:
        value = -z
    return Candidate(
        problem=problem,
        variables=v,
        coefficients=tr.coefficients(v),
        final_time=tr.split(v)[2],
        objective=value,
        min_measure=z,
        feasible=feasible,
        success=bool(out.success),
        iterations=int(out.nit),
        message=str(out.message),
    )


def _count(value: Any, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
    return int(value)


def multistart(
    problem: OpenLoopProblem,
    starts: int = 32,
    seed: int = 0,
    scale: float = START_SCALE,
    coarse_steps: int = COARSE_STEPS,
    initial: np.ndarray | None = None,
    progress: bool = False,
) -> list[Candidate]:
    """Phase 1 of Eq. (8): one SLSQP run per start, on a coarse grid, to a loose tolerance.

    The grid has ``min(coarse_steps, problem.steps)`` RK4 steps; the tolerance is
    :data:`COARSE_FTOL`, at most :data:`COARSE_MAXITER` iterations. The starts are
    first the warm starts ``initial`` (Eq. 6 coefficients ``(N, 4)`` or ``(k, N, 4)``,
    e.g. a previous plan's, projected onto this problem's end conditions), then
    ``starts`` random ones drawn ``N(0, scale^2)`` (radians RMS of each basis profile)
    from ``numpy.random.default_rng(seed)``. Returns one :class:`Candidate` per start,
    in that order, feasible or not; :func:`refine_candidate` is phase 2.
    """
    warm = np.zeros((0, problem.degree, 4)) if initial is None else np.asarray(initial, float)
    if warm.ndim == 2:
        warm = warm[None]
    if warm.ndim != 3:
        raise ValueError(f"initial: expected (N, 4) or (k, N, 4) coefficients, got {warm.shape}")
    _count(starts, "starts", 0 if warm.shape[0] else 1)
    if not scale > 0:
        raise ValueError(f"scale: must be > 0, got {scale}")
    coarse = _Transcription(replace(problem, steps=min(coarse_steps, problem.steps)))
    rng = np.random.default_rng(seed)
    guesses = [coarse.parameters(c) for c in warm]
    guesses += list(rng.normal(scale=scale, size=(starts, coarse.nx)))
    iterator: Any = guesses
    if progress:
        from tqdm import tqdm

        iterator = tqdm(guesses, desc="open-loop starts", unit="start", leave=False)
    return [_run(coarse, coarse.initial(x), COARSE_FTOL, COARSE_MAXITER) for x in iterator]


def refine_candidate(problem: OpenLoopProblem, candidate: Candidate) -> Candidate:
    """Phase 2 of Eq. (8): SLSQP restarted from ``candidate`` on ``problem``'s own grid,
    to :data:`FINE_FTOL` (at most :data:`FINE_MAXITER` iterations). ``problem`` must be
    the candidate's up to the grid (``steps``)."""
    if replace(candidate.problem, steps=problem.steps).to_dict() != problem.to_dict():
        raise ValueError(
            "candidate: solved for another problem than the one to refine on "
            f"({describe(candidate.problem)} vs {describe(problem)})"
        )
    return _run(_Transcription(problem), candidate.variables, FINE_FTOL, FINE_MAXITER)


def optimize(
    problem: OpenLoopProblem,
    starts: int = 32,
    seed: int = 0,
    scale: float = START_SCALE,
    refine: int = 3,
    coarse_steps: int = COARSE_STEPS,
    tol: float = 1e-3,
    progress: bool = False,
    initial: np.ndarray | None = None,
) -> OpenLoopSolution:
    """Solve Eq. (8) by SLSQP, multi-start, in two phases.

    Phase 1 is :func:`multistart` (``initial`` warm starts, then ``starts`` random
    ones). Phase 2 (:func:`refine_candidate`) re-solves the ``refine`` best feasible
    ones on the problem's own grid to tight tolerance; the best that meets every
    boundary condition wins. ``diagnostics`` reports each start's phase-1 objective,
    how many starts came within ``tol`` of the best (an objective is ``-min m``, or
    ``T / duration`` for minimum time), iterations, success flags, constraint
    residuals and the wall time. Raises ``RuntimeError`` when no start reaches a
    feasible maneuver.
    """
    refine = _count(refine, "refine", 1)
    t0 = time.perf_counter()
    runs = multistart(problem, starts, seed, scale, coarse_steps, initial, progress)
    ok = sorted((r for r in runs if r.feasible), key=lambda r: r.objective)
    refined = [refine_candidate(problem, r) for r in ok[:refine]]
    good = [r for r in refined if r.feasible]
    if not good:
        raise RuntimeError(
            f"optimize: none of {len(runs)} starts reached a feasible maneuver for "
            f"{describe(problem)}; try more starts or another scale"
        )
    best = min(good, key=lambda r: r.objective)
    fine = _Transcription(problem)
    # Meet the final attitude on the 0.1 s grid the solution stores, not only on the
    # optimizer's: with few steps the two RK4 propagations differ by more than 1e-6.
    table = _Transcription(replace(problem, steps=_table_steps(problem, best.final_time)))
    v = table.polish(best.variables)
    min_measure = float(np.min(fine.measure(v)) + v[fine.nx])
    diagnostics = {
        "method": "SLSQP",
        "objective": "min_time" if problem.min_measure is not None else "max_min_measure",
        "grid_min_singularity_measure": min_measure,
        "starts": starts,
        "warm_starts": len(runs) - starts,
        "seed": seed,
        "scale": scale,
        "coarse_steps": runs[0].problem.steps,
        "feasible_starts": len(ok),
        "refined_starts": len(refined),
        "starts_at_best": int(sum(abs(r.objective - best.objective) <= tol for r in ok)),
        "best_tolerance": tol,
        "start_objectives": [r.objective if r.feasible else None for r in runs],
        "iterations": best.iterations,
        "total_iterations": int(sum(r.iterations for r in runs + refined)),
        "success": best.success,
        "message": best.message,
        "wall_time_s": time.perf_counter() - t0,
    }
    sol = OpenLoopSolution(problem, fine.coefficients(v), best.final_time, diagnostics)
    diagnostics["constraint_residuals"] = sol.boundary_residuals()
    return sol


def plan_parameters(problem: OpenLoopProblem, coefficients: np.ndarray) -> np.ndarray:
    """The free parameters ``x`` (r*4,) of Eq. (6) coefficients ``(N, 4)``: their least-squares
    coordinates in the optimizer's scaled basis of the end conditions (Eq. 7, and the gimbals'
    return), each one radian RMS of gimbal-angle profile, clipped to the optimizer's box.

    Every ``x`` stands for coefficients that meet those linear end conditions exactly, so
    ``x`` is what a model of the plan predicts (:func:`plan_from_parameters` inverts it)."""
    return _Transcription(problem).parameters(coefficients)


def plan_from_parameters(
    problem: OpenLoopProblem, parameters: np.ndarray, polish: int = 8
) -> OpenLoopSolution:
    """The plan of free parameters ``x`` (:func:`plan_parameters`), met onto the target.

    Zero gimbal rates at both ends (Eq. 7) and the gimbals' return hold by construction:
    the basis spans only coefficients that meet them. The final attitude, a nonlinear
    condition of Eq. (5), is met by up to ``polish`` minimum-norm quasi-Newton (Broyden)
    steps of ``x`` on the problem's grid, to 1e-10 rad, which move the plan as little as
    possible and do not look at ``m``. (On the solution's finer stored grid
    the residual then differs by the RK4 error of ``problem.steps`` steps: 2e-8 rad for
    100 steps on 150 s random slews, at 1/15 of the cost.) ``diagnostics``: the grid's
    min m, the attitude residual before and after (rad) and the wall time. Raises
    ``ValueError`` (naming ``parameters``) for a wrong shape or non-finite values.
    """
    t0 = time.perf_counter()
    tr = _Transcription(problem)
    x = np.asarray(parameters, dtype=np.float64).reshape(-1)
    if x.shape != (tr.nx,) or not np.all(np.isfinite(x)):
        raise ValueError(
            f"parameters: expected {tr.nx} finite numbers, got shape {np.shape(parameters)}"
        )
    x = np.clip(x, -_X_BOUND, _X_BOUND)

    def residual(x: np.ndarray) -> np.ndarray:
        sigma = tr.sigma_stages + tr.g_stages @ x.reshape(tr.r, 4)
        return attitude_residual(
            propagate_attitude(problem, sigma, problem.duration), problem.target_attitude
        )

    res = residual(x)
    before = float(np.max(np.abs(res)))
    steps = 0
    if polish and before > _PROJECTION_TOL:
        # Broyden steps: the Jacobian by forward differences (one batched propagation of
        # every perturbation) once, then rank-one secant updates, one propagation per
        # step; superlinear, where recomputing the Jacobian costs 5 propagations a step.
        jac = tr.attitude_jac(tr.initial(x))[:, : tr.nx]
        for steps in range(1, polish + 1):  # noqa: B007 (the count is reported)
            dx = -jac.T @ np.linalg.solve(jac @ jac.T, res)
            x = x + dx
            new = residual(x)
            if np.max(np.abs(new)) <= _PROJECTION_TOL:
                res = new
                break
            jac = jac + np.outer(new - res - jac @ dx, dx) / (dx @ dx)
            res = new
    v = tr.initial(x)
    diagnostics = {
        "method": "plan_from_parameters",
        "grid_min_singularity_measure": float(np.min(tr.measure(v)) + v[tr.nx]),
        "attitude_residual_before": before,
        "attitude_residual": float(np.max(np.abs(res))),
        "polish_steps": steps,
        "wall_time_s": time.perf_counter() - t0,
    }
    return OpenLoopSolution(problem, tr.coefficients(v), problem.duration, diagnostics)


def plan_attitude_jacobian(problem: OpenLoopProblem, parameters: np.ndarray) -> np.ndarray:
    """``d r / d x`` (3, r*4): the final-attitude residual's Jacobian in the free parameters
    (:func:`plan_parameters`), by the optimizer's batched forward differences. Near a plan
    that meets the target, ``J dx`` is the attitude a parameter error ``dx`` misses by."""
    tr = _Transcription(problem)
    x = np.asarray(parameters, dtype=np.float64).reshape(-1)
    if x.shape != (tr.nx,) or not np.all(np.isfinite(x)):
        raise ValueError(
            f"parameters: expected {tr.nx} finite numbers, got shape {np.shape(parameters)}"
        )
    return tr.attitude_jac(tr.initial(x))[:, : tr.nx]


def refine_plan(
    problem: OpenLoopProblem, parameters: np.ndarray, maxiter: int = 20
) -> OpenLoopSolution:
    """At most ``maxiter`` SLSQP iterations of Eq. (8) on ``problem``'s own grid from a plan's
    free parameters (:func:`plan_parameters`; e.g. a learned plan's): phase 2 of
    :func:`optimize` from that one start, without phase 1. The result is met onto the
    target by :func:`plan_from_parameters`; ``diagnostics`` add SLSQP's ``iterations``,
    ``success`` and ``message``, and the start's ``start_attitude_residual`` (rad).
    ``ValueError`` (naming ``parameters``) for a wrong shape or non-finite values."""
    t0 = time.perf_counter()
    maxiter = _count(maxiter, "maxiter", 1)
    tr = _Transcription(problem)
    x = np.asarray(parameters, dtype=np.float64).reshape(-1)
    if x.shape != (tr.nx,) or not np.all(np.isfinite(x)):
        raise ValueError(
            f"parameters: expected {tr.nx} finite numbers, got shape {np.shape(parameters)}"
        )
    v0 = tr.initial(np.clip(x, -_X_BOUND, _X_BOUND))
    start = float(np.max(np.abs(tr.attitude_fun(v0))))
    run = _run(tr, v0, FINE_FTOL, maxiter)
    sol = plan_from_parameters(problem, run.variables[: tr.nx])
    sol.diagnostics.update(
        method="SLSQP",
        iterations=run.iterations,
        success=run.success,
        message=run.message,
        start_attitude_residual=start,
        wall_time_s=time.perf_counter() - t0,
    )
    return sol


# ---------------------------------------------------------------------------
# The shipped paper solution
# ---------------------------------------------------------------------------

PAPER_SOLUTION_FILE = Path(__file__).parent / "data" / "paper_solution.json"
PAPER_STARTS = 32
PAPER_SEED = 0

_paper_cache: OpenLoopSolution | None = None


def paper_solution() -> OpenLoopSolution:
    """The paper maneuver's solution, loaded (once) from ``baselines/data/``.

    Regenerate with ``cmg-gym optimize --maneuver paper --save
    baselines/data/paper_solution.json``.
    """
    global _paper_cache
    if _paper_cache is None:
        _paper_cache = OpenLoopSolution.load(PAPER_SOLUTION_FILE)
    return _paper_cache
