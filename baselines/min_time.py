"""Minimum-time rest-to-rest slews by multiple shooting (CasADi + IPOPT), issue 27.

:func:`min_time` finds the shortest maneuver from a start to a target attitude that
ends at rest with ``m(sigma) >= min_measure`` all along (``m = det(Cn Cn^T)``,
``Cn = C / h``, the conventions' normalized singularity measure);
:func:`max_margin` the plan of a given duration T that keeps the largest smallest
``m`` (the best margin any plan has at that time). Unlike the paper's planner
(:mod:`baselines.open_loop`, kinematics only, Eq. 5) the states are the attitude
``q`` (Eq. 12), the body rate ``omega`` (Eq. 14, the full dynamics
``I omega_dot = -omega x (I omega + h(sigma)) - C(sigma) sigma_dot``) and the gimbal
angles; the controls are the gimbal rates, bounded by the rate limit (and, when one
is set, by an acceleration limit); the gimbals' end angles are free or fixed.

Why this transcription: the controls are piecewise constant on a uniform grid of N
intervals of ``dt = T / N``, and each interval is integrated by ``substeps`` classical
RK4 steps with the quaternion renormalized after each, the gimbal angles exact
(linear in time): the scheme of the env's kernel (:mod:`cmg_gym.kernel`). A plan is
then a sequence of actions the env replays exactly (``CMGSlew-v0/v1`` with
``dt = T / N`` and the same ``substeps``), so :func:`replay` measures the attitude
error and body rate the env reaches, not the transcription's; a collocation
polynomial would be replayed only up to its own interpolation error. A plan is also
an upper bound of the continuous problem's minimum time (any piecewise-constant
plan is a continuous one); the tests integrate it independently (scipy) to bound the
RK4 error. The margin is imposed at ``check_points`` angles per interval (the
angles move linearly within one), then checked on a 16x finer grid; where it dips
below the bound between check points the problem is re-solved with 4x more
(:data:`MAX_REFINEMENTS` times at most).

Solving: the direct transcription (T a variable) converges from the paper's plan
for the looser margins; where the feasible set is thin (the paper's 0.64) IPOPT's
first steps leave it, and :func:`min_time` falls back on the frontier: the smallest T
whose best margin reaches the bound, by bisection over :func:`max_margin` solves,
which converge reliably when each starts from a neighbouring T's plan
(:func:`max_margin_by_continuation`). The problem is not convex: IPOPT finds local
optima (measured on 25 intervals: the best margin at 60 s, from the 75 s plan, came
out 0.4125, below the 0.4155 found at 50 s, which any 60 s plan could match); the
figures are bounds of the true limits by plans that exist (a least time from above,
a best margin from below).

``python -m baselines.min_time limits`` computes the agile family's limits
(:func:`compute_limits`, :func:`limits_markdown`). Import needs only numpy; CasADi
(the ``optimal`` extra) is imported when a problem is solved.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import functools
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cmg_gym import physics
from cmg_gym.params import CMGCluster, Maneuver, Spacecraft, real_number, unit_quaternion

FORMAT = "cmg-gym min-time solution"
FORMAT_VERSION = 1

MAX_REFINEMENTS = 2
"""Re-solves with 4x more margin check points when the fine check finds a dip."""
FINE_CHECK = 16
"""Margin samples per check-point spacing in the post-solve check."""
MEASURE_TOL = 1e-6
"""Largest margin violation (below ``min_measure``) a returned plan may have."""
SMOOTHING = 1e-6
"""Weight of the rate-increment penalty added to the objective (see ``_solve``)."""

IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.tol": 1e-9,
    "ipopt.constr_viol_tol": 1e-10,
    "ipopt.max_iter": 3000,
    "ipopt.max_cpu_time": 60.0,
    "ipopt.print_level": 0,
    "ipopt.mu_strategy": "adaptive",
    "print_time": False,
}
"""IPOPT settings of every solve (reported in the diagnostics)."""
WARM_START_OPTIONS: dict[str, Any] = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.mu_init": 1e-5,
    "ipopt.warm_start_bound_push": 1e-8,
    "ipopt.warm_start_mult_bound_push": 1e-8,
}
"""Added to :data:`IPOPT_OPTIONS` when a solve starts from a converged plan."""


def _casadi() -> Any:
    """CasADi, imported on first use, or ``ImportError`` naming the extra."""
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "baselines.min_time needs CasADi: install the optional extra "
            "`pip install 'cmg-gym[optimal]'` (casadi>=3.6)"
        ) from exc
    return casadi


def _positive_int(value: object, name: str, low: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
    if value < low:
        raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
    return int(value)


def measure_upper_bound(cluster: CMGCluster) -> float:
    """The largest ``m`` any gimbal state of the pyramid has.

    ``tr(Cn Cn^T) = 4`` and the z row of ``Cn`` is ``sin(delta) cos(sigma_i)``, so
    ``a = A_zz <= 4 sin^2(delta)``; by Hadamard's inequality and AM-GM on the x and y
    diagonals ``m <= a ((4 - a) / 2)^2``, increasing in ``a`` up to 4/3. For
    ``sin^2(delta) <= 1/3`` the bound is ``16 cos^4(delta) sin^2(delta)``, reached at
    ``sigma = 0`` (0.933 for 15 deg); otherwise ``(4/3)^3``.
    """
    if 4.0 * math.sin(cluster.pyramid_angle) ** 2 <= 4.0 / 3.0:
        return cluster.zero_angle_singularity_measure
    return cluster.max_singularity_measure


@dataclass(frozen=True, eq=False)
class MinTimeProblem:
    """A rest-to-rest slew to plan in least time (or at the best margin for a time).

    Attitudes are scalar-first unit quaternions (body relative to inertial), angles
    in rad, rates in rad/s. ``min_measure``: the path constraint ``m >= min_measure``
    (0 <= it < the smaller of ``m`` at the initial gimbal angles and
    :func:`measure_upper_bound`). ``final_gimbal_angles``: None leaves the end angles
    free, an array fixes them. ``rate_limit``: ``|sigma_dot_i| <=`` it (default the
    cluster's ``max_gimbal_rate``); ``max_gimbal_acceleration`` (rad/s^2, None: none):
    ``|r_k - r_(k-1)| <= a dt`` from rest to rest, the env's actuator limit
    (:class:`cmg_gym.tasks.Actuator`). ``intervals`` N and ``substeps``: the control
    grid and the RK4 steps per interval; ``check_points``: margin checks per interval.
    ``final_time_bounds`` (s): where the final time is searched.
    """

    initial_attitude: np.ndarray
    target_attitude: np.ndarray
    initial_gimbal_angles: np.ndarray = field(default_factory=lambda: np.zeros(4))
    initial_omega: np.ndarray = field(default_factory=lambda: np.zeros(3))
    spacecraft: Spacecraft = field(default_factory=Spacecraft)
    cluster: CMGCluster = field(default_factory=CMGCluster)
    min_measure: float = 0.0
    final_gimbal_angles: np.ndarray | None = None
    rate_limit: float | None = None
    max_gimbal_acceleration: float | None = None
    intervals: int = 100
    substeps: int = 2
    check_points: int = 4
    final_time_bounds: tuple[float, float] = (1.0, 1000.0)

    def __post_init__(self) -> None:
        for name in ("initial_attitude", "target_attitude"):
            object.__setattr__(self, name, unit_quaternion(getattr(self, name), name))
        for name, size in (("initial_gimbal_angles", 4), ("initial_omega", 3)):
            object.__setattr__(self, name, _vector(getattr(self, name), size, name))
        if self.final_gimbal_angles is not None:
            object.__setattr__(
                self,
                "final_gimbal_angles",
                _vector(self.final_gimbal_angles, 4, "final_gimbal_angles"),
            )
        if not isinstance(self.spacecraft, Spacecraft):
            raise ValueError(f"spacecraft: expected a Spacecraft, got {type(self.spacecraft)}")
        if not isinstance(self.cluster, CMGCluster):
            raise ValueError(f"cluster: expected a CMGCluster, got {type(self.cluster)}")
        delta = self.cluster.pyramid_angle
        m_min = real_number(self.min_measure, "min_measure")
        # the constraint holds at both ends, so it must hold where the gimbals start
        # (and end, when fixed); no state of the cluster has more than the upper bound
        bound, where = measure_upper_bound(self.cluster), "the largest m of the cluster"
        ends = [("the initial gimbal angles", self.initial_gimbal_angles)]
        if self.final_gimbal_angles is not None:
            ends.append(("the final gimbal angles", self.final_gimbal_angles))
        for what, sigma in ends:
            m_end = float(physics.singularity_measure(sigma, delta))
            if m_end < bound:
                bound, where = m_end, f"m at {what}"
        if not 0.0 <= m_min < bound:
            raise ValueError(
                f"min_measure: must lie in [0, {bound:.6g}) ({where}), got {self.min_measure!r}"
            )
        object.__setattr__(self, "min_measure", m_min)
        rate = self.cluster.max_gimbal_rate if self.rate_limit is None else self.rate_limit
        rate = real_number(rate, "rate_limit")
        if not 0.0 < rate <= self.cluster.max_gimbal_rate:
            raise ValueError(
                f"rate_limit: must lie in (0, {self.cluster.max_gimbal_rate:g}] rad/s (the "
                f"cluster's max_gimbal_rate), got {self.rate_limit!r}"
            )
        object.__setattr__(self, "rate_limit", rate)
        if self.max_gimbal_acceleration is not None:
            acc = real_number(self.max_gimbal_acceleration, "max_gimbal_acceleration")
            if not acc > 0.0:
                raise ValueError(
                    f"max_gimbal_acceleration: must be > 0 rad/s^2 or None, got {acc!r}"
                )
            object.__setattr__(self, "max_gimbal_acceleration", acc)
        object.__setattr__(self, "intervals", _positive_int(self.intervals, "intervals", 4))
        object.__setattr__(self, "substeps", _positive_int(self.substeps, "substeps", 1))
        object.__setattr__(
            self, "check_points", _positive_int(self.check_points, "check_points", 1)
        )
        try:
            lo, hi = (real_number(v, "final_time_bounds") for v in self.final_time_bounds)
        except TypeError:
            raise ValueError(
                f"final_time_bounds: expected (low, high) in s, got {self.final_time_bounds!r}"
            ) from None
        if not 0.0 < lo < hi:
            raise ValueError(f"final_time_bounds: need 0 < low < high s, got {(lo, hi)}")
        object.__setattr__(self, "final_time_bounds", (lo, hi))

    @classmethod
    def from_maneuver(cls, maneuver: Maneuver, **kwargs: Any) -> MinTimeProblem:
        """The problem of a :class:`cmg_gym.params.Maneuver` (its duration is not used)."""
        return cls(
            initial_attitude=maneuver.initial_attitude,
            target_attitude=maneuver.target_attitude,
            initial_gimbal_angles=maneuver.initial_gimbal_angles,
            initial_omega=maneuver.initial_omega,
            **kwargs,
        )

    @classmethod
    def paper(cls, yaw_offset: float = 0.0, **kwargs: Any) -> MinTimeProblem:
        """The paper's slew (0, -30, 0) deg -> (150, -30, 0) deg, ``yaw_offset`` (rad)
        added to the initial yaw (:meth:`cmg_gym.params.Maneuver.paper`)."""
        return cls.from_maneuver(Maneuver.paper(yaw_offset=yaw_offset), **kwargs)

    @property
    def total_momentum(self) -> np.ndarray:
        """The constant inertial angular momentum ``R^T (I omega_0 + h(sigma_0))`` (Eq. 2)."""
        h0 = physics.cmg_momentum(self.initial_gimbal_angles, self.cluster)
        return physics.total_momentum_inertial(
            self.initial_attitude, self.initial_omega, h0, self.spacecraft.inertia
        )

    @property
    def slew_angle(self) -> float:
        """Angle (rad) of the rotation from the initial to the target attitude."""
        return float(physics.attitude_error_angle(self.initial_attitude, self.target_attitude))

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready fields (as a solution file stores them)."""
        fixed = self.final_gimbal_angles
        return {
            "initial_attitude": self.initial_attitude.tolist(),
            "target_attitude": self.target_attitude.tolist(),
            "initial_gimbal_angles": self.initial_gimbal_angles.tolist(),
            "initial_omega": self.initial_omega.tolist(),
            "inertia": self.spacecraft.inertia.tolist(),
            "wheel_momentum": self.cluster.wheel_momentum,
            "pyramid_angle": self.cluster.pyramid_angle,
            "max_gimbal_rate": self.cluster.max_gimbal_rate,
            "min_measure": self.min_measure,
            "final_gimbal_angles": None if fixed is None else fixed.tolist(),
            "rate_limit": self.rate_limit,
            "max_gimbal_acceleration": self.max_gimbal_acceleration,
            "intervals": self.intervals,
            "substeps": self.substeps,
            "check_points": self.check_points,
            "final_time_bounds_s": list(self.final_time_bounds),
        }

    @classmethod
    def from_dict(cls, p: dict[str, Any]) -> MinTimeProblem:
        """The problem of :meth:`to_dict`'s fields."""
        return cls(
            initial_attitude=p["initial_attitude"],
            target_attitude=p["target_attitude"],
            initial_gimbal_angles=p["initial_gimbal_angles"],
            initial_omega=p["initial_omega"],
            spacecraft=Spacecraft(np.array(p["inertia"])),
            cluster=CMGCluster(p["wheel_momentum"], p["pyramid_angle"], p["max_gimbal_rate"]),
            min_measure=p["min_measure"],
            final_gimbal_angles=p["final_gimbal_angles"],
            rate_limit=p["rate_limit"],
            max_gimbal_acceleration=p["max_gimbal_acceleration"],
            intervals=p["intervals"],
            substeps=p["substeps"],
            check_points=p["check_points"],
            final_time_bounds=tuple(p["final_time_bounds_s"]),
        )


def _vector(value: object, size: int, name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {size} finite numbers, got {value!r}")
    arr.setflags(write=False)
    return arr


# ---------------------------------------------------------------------------
# The interval integrator, in numpy: the kernel's scheme
# ---------------------------------------------------------------------------


def _derivative(
    q: np.ndarray, w: np.ndarray, sigma: np.ndarray, u: np.ndarray, problem: MinTimeProblem
) -> tuple[np.ndarray, np.ndarray]:
    """``(q_dot, omega_dot)``: Eq. (12) and Eq. (14) with the rates ``u`` held."""
    h = physics.cmg_momentum(sigma, problem.cluster)
    torque = np.einsum("...ij,...j->...i", physics.cmg_jacobian(sigma, problem.cluster), u)
    sc = problem.spacecraft
    return physics.quaternion_rate(q, w), physics.body_acceleration(
        w, h, torque, sc.inertia, sc.inertia_inv
    )


def propagate_interval(
    q: np.ndarray,
    w: np.ndarray,
    sigma: np.ndarray,
    u: np.ndarray,
    duration: np.ndarray | float,
    problem: MinTimeProblem,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, omega, sigma)`` after ``duration`` s with the rates ``u`` held, by
    ``problem.substeps`` RK4 steps (quaternion renormalized after each), the gimbal
    angles exact: the env kernel's scheme. Batched over leading axes."""
    hs = np.asarray(duration, dtype=np.float64)[..., None] / problem.substeps
    for _ in range(problem.substeps):
        mid, end = sigma + 0.5 * hs * u, sigma + hs * u
        a_q, a_w = _derivative(q, w, sigma, u, problem)
        b_q, b_w = _derivative(q + 0.5 * hs * a_q, w + 0.5 * hs * a_w, mid, u, problem)
        c_q, c_w = _derivative(q + 0.5 * hs * b_q, w + 0.5 * hs * b_w, mid, u, problem)
        d_q, d_w = _derivative(q + hs * c_q, w + hs * c_w, end, u, problem)
        q = q + hs / 6.0 * (a_q + 2.0 * b_q + 2.0 * c_q + d_q)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        w = w + hs / 6.0 * (a_w + 2.0 * b_w + 2.0 * c_w + d_w)
        sigma = end
    return q, w, sigma


def simulate(
    problem: MinTimeProblem, rates: np.ndarray, final_time: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Node states ``(q (N+1, 4), omega (N+1, 3), sigma (N+1, 4))`` of piecewise-constant
    ``rates`` (N, 4) over ``final_time`` s from the problem's initial state."""
    dt = final_time / rates.shape[0]
    q, w, s = [problem.initial_attitude], [problem.initial_omega], [problem.initial_gimbal_angles]
    for u in rates:
        qn, wn, sn = propagate_interval(q[-1], w[-1], s[-1], u, dt, problem)
        q.append(qn)
        w.append(wn)
        s.append(sn)
    return np.array(q), np.array(w), np.array(s)


# ---------------------------------------------------------------------------
# The solution
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MinTimeSolution:
    """A plan: gimbal rates held over N intervals of ``final_time / N`` s, and its nodes.

    ``rates`` (N, 4) rad/s; ``quaternions`` (N+1, 4), ``body_rates`` (N+1, 3) and
    ``gimbal_nodes`` (N+1, 4): the states at the nodes by :func:`propagate_interval`
    (recomputed from the rates, not the solver's copy). ``objective``: "min_time" or
    "max_margin"; ``diagnostics``: the solver's report. Outside ``[0, T]`` the plan
    rests at its end states (the interface :class:`baselines.reference.ReferencePolicy`
    tracks, like :class:`baselines.open_loop.OpenLoopSolution`'s).
    """

    problem: MinTimeProblem
    rates: np.ndarray
    final_time: float
    objective: str = "min_time"
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        r = np.array(self.rates, dtype=np.float64)
        if r.ndim != 2 or r.shape[1] != 4 or not np.all(np.isfinite(r)):
            raise ValueError(f"rates: expected (N, 4) finite numbers, got shape {r.shape}")
        r.setflags(write=False)
        object.__setattr__(self, "rates", r)
        t = real_number(self.final_time, "final_time")
        if not t > 0:
            raise ValueError(f"final_time: must be > 0 s, got {t}")
        object.__setattr__(self, "final_time", t)
        q, w, s = simulate(self.problem, r, t)
        for name, arr in (("quaternions", q), ("body_rates", w), ("gimbal_nodes", s)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def dt(self) -> float:
        """The control interval ``T / N`` (s): the env's ``dt`` to replay the plan."""
        return self.final_time / self.rates.shape[0]

    def _locate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Interval index, time into it (s) and whether ``t`` lies in ``[0, T)``."""
        t = np.asarray(t, dtype=np.float64)
        inside = (t >= 0.0) & (t < self.final_time)
        tc = np.clip(t, 0.0, self.final_time)
        n = self.rates.shape[0]
        k = np.minimum(np.floor(tc / self.dt).astype(np.int64), n - 1)
        return k, tc - k * self.dt, inside

    def gimbal_rates(self, t: np.ndarray | float) -> np.ndarray:
        """Planned rates (rad/s), ``(..., 4)``: held over each interval, zero outside [0, T)."""
        k, _, inside = self._locate(t)
        return np.where(inside[..., None], self.rates[k], 0.0)

    def gimbal_angles(self, t: np.ndarray | float) -> np.ndarray:
        """Planned gimbal angles (rad), ``(..., 4)``: linear within each interval."""
        k, tau, _ = self._locate(t)
        return self.gimbal_nodes[k] + tau[..., None] * self.rates[k]

    def singularity_measure(self, t: np.ndarray | float) -> np.ndarray:
        """``m = det(Cn Cn^T)`` along the plan, ``(...)``."""
        return physics.singularity_measure(
            self.gimbal_angles(t), self.problem.cluster.pyramid_angle
        )

    def _state(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        k, tau, _ = self._locate(t)
        q, w, _ = propagate_interval(
            self.quaternions[k], self.body_rates[k], self.gimbal_nodes[k], self.rates[k], tau,
            self.problem,
        )  # fmt: skip
        return q, w

    def quaternion(self, t: np.ndarray | float) -> np.ndarray:
        """Planned attitude ``(..., 4)``: the node before ``t``, then RK4 to ``t``."""
        return self._state(t)[0]

    def body_rate(self, t: np.ndarray | float) -> np.ndarray:
        """Planned body rate (rad/s), ``(..., 3)``, by Eq. (14) from the node before ``t``."""
        return self._state(t)[1]

    def min_singularity_measure(self, per_interval: int = 64) -> float:
        """Smallest ``m`` on ``per_interval`` samples in each interval (and the end)."""
        n = self.rates.shape[0]
        frac = np.arange(per_interval) / per_interval
        sigma = (
            self.gimbal_nodes[:-1, None, :]
            + (frac * self.dt)[None, :, None] * self.rates[:, None, :]
        )
        m = physics.singularity_measure(
            sigma.reshape(n * per_interval, 4), self.problem.cluster.pyramid_angle
        )
        m_end = physics.singularity_measure(
            self.gimbal_nodes[-1], self.problem.cluster.pyramid_angle
        )
        return float(min(m.min(), m_end))

    def final_errors(self) -> dict[str, float]:
        """Attitude error (deg) and body rate (rad/s) at T by the plan's own propagation."""
        p = self.problem
        return {
            "attitude_error_deg": math.degrees(
                float(physics.attitude_error_angle(self.quaternions[-1], p.target_attitude))
            ),
            "body_rate": float(np.linalg.norm(self.body_rates[-1])),
        }

    def summary(self) -> dict[str, Any]:
        """Headline numbers, JSON-ready (the keys of ``cmg-gym optimize --min-time --json``)."""
        p = self.problem
        d = self.diagnostics
        out = {
            "objective": self.objective,
            "final_time_s": self.final_time,
            "intervals": int(self.rates.shape[0]),
            "dt_s": self.dt,
            "substeps": p.substeps,
            "min_measure_bound": p.min_measure,
            "min_singularity_measure": self.min_singularity_measure(),
            "max_gimbal_rate_deg_per_s": math.degrees(float(np.abs(self.rates).max())),
            "rate_limit_deg_per_s": math.degrees(p.rate_limit),
            "final_gimbal_angles_deg": np.degrees(self.gimbal_nodes[-1]).tolist(),
            "fixed_gimbal_end": p.final_gimbal_angles is not None,
            "plan_attitude_error_deg": self.final_errors()["attitude_error_deg"],
            "plan_body_rate": self.final_errors()["body_rate"],
        }
        if p.max_gimbal_acceleration is not None:
            steps = np.diff(self.rates, axis=0, prepend=0.0, append=0.0)
            out["max_gimbal_acceleration_deg_per_s2"] = math.degrees(
                float(np.abs(steps).max()) / self.dt
            )
        for key in ("status", "success", "iterations", "check_points", "wall_time_s", "cpu_time_s"):
            out[key] = d.get(key)
        return out

    # -- persistence ---------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description: the problem, the rates and the diagnostics."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "problem": self.problem.to_dict(),
            "objective": self.objective,
            "final_time_s": self.final_time,
            "rates": self.rates.tolist(),
            "diagnostics": self.diagnostics,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "solution") -> MinTimeSolution:
        """Rebuild and validate a solution (``ValueError`` naming ``source``)."""
        try:
            if data.get("format") != FORMAT or data.get("version") != FORMAT_VERSION:
                raise ValueError(f"not a '{FORMAT}' version {FORMAT_VERSION} file")
            return cls(
                MinTimeProblem.from_dict(data["problem"]),
                data["rates"],
                data["final_time_s"],
                data["objective"],
                data["diagnostics"],
            )
        except (KeyError, TypeError, ValueError) as exc:
            detail = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"{source}: corrupted min-time solution: {detail}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the solution as JSON (atomically)."""
        from cmg_gym.io import write_json

        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MinTimeSolution:
        """Read a file written by :meth:`save`."""
        return cls.from_dict(json.loads(Path(path).read_text()), source=str(path))


# ---------------------------------------------------------------------------
# The transcription, in CasADi symbols
# ---------------------------------------------------------------------------


def _symbolic_model(problem: MinTimeProblem, ca: Any) -> tuple[Any, Any]:
    """CasADi functions ``F(x, sigma, u, dt) -> x_next`` (x = [q, omega]) and ``m(sigma)``,
    the same equations as :mod:`cmg_gym.physics` (Eqs. 3, 4, 12, 14)."""
    delta = problem.cluster.pyramid_angle
    # Eq. (3) column by column: u_i = Ks_i sin(sigma_i) + Kc_i cos(sigma_i); both from
    # physics (at sigma = 0 the Jacobian is Ks and the momenta are Kc)
    ks = ca.DM(physics.unit_jacobian(np.zeros(4), delta))
    kc = ca.DM(physics.unit_momenta(np.zeros(4), delta))
    hw = problem.cluster.wheel_momentum
    inertia = ca.DM(problem.spacecraft.inertia)
    inertia_inv = ca.DM(problem.spacecraft.inertia_inv)

    def unit_jacobian(sigma: Any) -> Any:
        return ca.mtimes(ks, ca.diag(ca.cos(sigma))) - ca.mtimes(kc, ca.diag(ca.sin(sigma)))

    def derivative(q: Any, w: Any, sigma: Any, u: Any) -> tuple[Any, Any]:
        h = hw * (ca.mtimes(ks, ca.sin(sigma)) + ca.mtimes(kc, ca.cos(sigma)))  # Eq. (3)
        torque = hw * ca.mtimes(unit_jacobian(sigma), u)  # Eq. (4)
        # Eq. (14)
        w_dot = ca.mtimes(inertia_inv, -ca.cross(w, ca.mtimes(inertia, w) + h) - torque)
        q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
        w1, w2, w3 = w[0], w[1], w[2]
        # Eq. (12): q_dot = 0.5 H(q)^T omega
        q_dot = 0.5 * ca.vertcat(
            -q1 * w1 - q2 * w2 - q3 * w3,
            q0 * w1 - q3 * w2 + q2 * w3,
            q3 * w1 + q0 * w2 - q1 * w3,
            -q2 * w1 + q1 * w2 + q0 * w3,
        )
        return q_dot, w_dot

    x = ca.SX.sym("x", 7)
    sigma = ca.SX.sym("sigma", 4)
    u = ca.SX.sym("u", 4)
    dt = ca.SX.sym("dt")
    q, w, s = x[:4], x[4:], sigma
    hs = dt / problem.substeps
    for _ in range(problem.substeps):
        mid, end = s + 0.5 * hs * u, s + hs * u
        a_q, a_w = derivative(q, w, s, u)
        b_q, b_w = derivative(q + 0.5 * hs * a_q, w + 0.5 * hs * a_w, mid, u)
        c_q, c_w = derivative(q + 0.5 * hs * b_q, w + 0.5 * hs * b_w, mid, u)
        d_q, d_w = derivative(q + hs * c_q, w + hs * c_w, end, u)
        q = q + hs / 6.0 * (a_q + 2.0 * b_q + 2.0 * c_q + d_q)
        q = q / ca.sqrt(ca.sumsqr(q))
        w = w + hs / 6.0 * (a_w + 2.0 * b_w + 2.0 * c_w + d_w)
        s = end
    step = ca.Function("interval", [x, sigma, u, dt], [ca.vertcat(q, w)])
    cn = unit_jacobian(sigma)
    measure = ca.Function("m", [sigma], [ca.det(ca.mtimes(cn, cn.T))])
    return step, measure


CURVATURE_SAMPLES = 4096
CURVATURE_SAFETY = 1.25


@functools.lru_cache(maxsize=8)
def measure_curvature(pyramid_angle: float) -> float:
    """A bound ``c`` on ``|d^2 m / d s^2|`` along any unit direction of the gimbal angles:
    the largest Hessian eigenvalue magnitude of ``m`` over :data:`CURVATURE_SAMPLES`
    random gimbal states (seeded), times :data:`CURVATURE_SAFETY` (2.38 and 2.98 for
    15 deg). Sampled, not proved: the post-solve check on a fine grid backs it up."""
    ca = _casadi()
    _, measure = _symbolic_model(
        MinTimeProblem.paper(cluster=CMGCluster(pyramid_angle=pyramid_angle)), ca
    )
    s = ca.SX.sym("s", 4)
    hess = ca.Function("hess_m", [s], [ca.hessian(measure(s), s)[0]])
    rng = np.random.default_rng(0)
    sigma = rng.uniform(-math.pi, math.pi, (CURVATURE_SAMPLES, 4))
    h = np.array(hess.map(CURVATURE_SAMPLES)(sigma.T)).reshape(4, CURVATURE_SAMPLES, 4)
    eig = np.linalg.eigvalsh(np.moveaxis(h, 1, 0))
    return CURVATURE_SAFETY * float(np.abs(eig).max())


@dataclass(frozen=True, eq=False)
class _Guess:
    rates: np.ndarray
    final_time: float


def paper_guess(problem: MinTimeProblem, final_time: float | None = None) -> _Guess:
    """The warm start: the paper's plan (:func:`baselines.open_loop.paper_solution`),
    its rates sampled at the interval midpoints of ``final_time``, scaled in time.

    With ``H = 0`` the body turns by ``-I^-1 integral h(sigma(t)) dt`` (Eq. 5), so a
    plan run s times slower turns s times further along nearly the same axis:
    ``final_time`` defaults to 150 s times the ratio of this slew's angle to the
    paper's 150 deg, which turns about the right angle.
    """
    from baselines.open_loop import paper_solution

    plan = paper_solution()
    if final_time is None:
        final_time = plan.final_time * problem.slew_angle / math.radians(150.0)
    lo, hi = problem.final_time_bounds
    final_time = float(np.clip(final_time, lo, hi))
    n = problem.intervals
    scale = plan.final_time / final_time
    t_mid = (np.arange(n) + 0.5) / n * plan.final_time
    rates = plan.gimbal_rates(t_mid) * scale
    return _Guess(np.clip(rates, -problem.rate_limit, problem.rate_limit), final_time)


def _resample(solution: MinTimeSolution, intervals: int) -> np.ndarray:
    """A solution's rates on another grid (the rate at each new interval's midpoint)."""
    t = (np.arange(intervals) + 0.5) / intervals * solution.final_time
    return solution.gimbal_rates(t)


def _guess_from(problem: MinTimeProblem, initial: Any, final_time: float | None) -> _Guess:
    if initial is None:
        return paper_guess(problem, final_time)
    if isinstance(initial, MinTimeSolution):
        t = initial.final_time if final_time is None else final_time
        if t >= initial.final_time:
            # the plan, then rest: still a plan that reaches the target (up to the
            # resampling onto this grid), with the plan's margin
            times = (np.arange(problem.intervals) + 0.5) / problem.intervals * t
            rates = initial.gimbal_rates(times)
        else:
            # squeezed in time: it turns less than it should (see paper_guess)
            rates = _resample(initial, problem.intervals) * initial.final_time / t
        return _Guess(np.clip(rates, -problem.rate_limit, problem.rate_limit), t)
    raise ValueError(f"initial: expected a MinTimeSolution or None, got {type(initial)}")


def _solve(
    problem: MinTimeProblem,
    guess: _Guess,
    fixed_time: float | None,
    extra_checks: np.ndarray,
    warm: bool = False,
) -> tuple[dict[str, Any], np.ndarray, float, float]:
    """One IPOPT solve. Returns (IPOPT stats, rates (N, 4), T, margin variable z).

    Variables: T (or fixed), z (the margin, max-margin only), the node states
    ``[q, omega]`` (N+1, 7) and gimbal angles (N+1, 4), the rates (N, 4). Constraints:
    each interval's RK4 (multiple shooting) and its exact gimbal turn; at T the vector
    part of ``conj(q_N) (x) q_target`` zero and ``omega_N = 0`` (at rest; with
    ``H = 0`` that also puts the CMG momentum at zero); ``m >= min_measure`` (or
    ``>= z``) at the check points, the uniform ones and ``extra_checks`` (rows of
    interval index, fraction of the interval); the acceleration limit. Objective:
    ``T / T_guess`` (or ``-z``) plus :data:`SMOOTHING` times the mean squared rate
    increment over the rate limit: the null motion of four gimbals leaves a direction
    of equal cost at every interval where the margin does not bind, and the small
    penalty makes the optimum unique without moving T by more than ``SMOOTHING`` of
    the guess.

    The symbols are MX with the interval map of an SX function: IPOPT's Hessian is
    then the small interval Hessian evaluated N times (a fully expanded SX graph took
    twice as long to build and solve, measured on the paper's slew).
    """
    ca = _casadi()
    step, measure = _symbolic_model(problem, ca)
    n, p = problem.intervals, problem.check_points
    rmax = problem.rate_limit
    sym = ca.MX
    t_var = sym.sym("T")
    z = sym.sym("z")
    xs = sym.sym("x", 7, n + 1)
    ss = sym.sym("s", 4, n + 1)
    us = sym.sym("u", 4, n)
    dt = t_var / n
    g_dyn = xs[:, 1:] - step.map(n)(xs[:, :-1], ss[:, :-1], us, ca.repmat(dt, 1, n))
    g_sig = ss[:, 1:] - ss[:, :-1] - dt * us
    q_n, w_n = xs[:4, n], xs[4:, n]
    qt = problem.target_attitude
    # vector part of conj(q_N) (x) q_target
    g_att = ca.vertcat(
        q_n[0] * qt[1] - q_n[1] * qt[0] - q_n[2] * qt[3] + q_n[3] * qt[2],
        q_n[0] * qt[2] + q_n[1] * qt[3] - q_n[2] * qt[0] - q_n[3] * qt[1],
        q_n[0] * qt[3] - q_n[1] * qt[2] + q_n[2] * qt[1] - q_n[3] * qt[0],
    )
    # Between two check points dt / p apart the angles move by u dt / p, so m lies at
    # most c/8 (dt/p)^2 |u|^2 below the lower of its two values (c: measure_curvature);
    # the checks carry that back-off, which makes the bound hold between them too.
    backoff = measure_curvature(problem.cluster.pyramid_angle) / 8.0 * (dt / p) ** 2
    backoff = backoff * ca.sum1(us**2)
    # p + 1 checks per interval (both ends): a node between intervals of different
    # rates carries each one's back-off
    checks = [ss[:, :-1] + (j / p) * dt * us for j in range(p + 1)]
    offsets = [backoff] * (p + 1)
    if extra_checks.shape[0]:
        k = extra_checks[:, 0].astype(int).tolist()
        frac = ca.DM(extra_checks[:, 1]).T
        checks.append(ss[:, k] + dt * us[:, k] * ca.repmat(frac, 4, 1))
        offsets.append(backoff[:, k])
    sig_checks = ca.horzcat(*checks)
    lower = z if fixed_time is not None else problem.min_measure
    m_checks = measure.map(sig_checks.shape[1])(sig_checks)
    g_m = (m_checks - ca.horzcat(*offsets) - lower).T
    g = [ca.vec(g_dyn), ca.vec(g_sig), g_att, w_n, g_m]
    ng = [7 * n + 4 * n + 6, g_m.shape[0]]
    lbg = [np.zeros(ng[0]), np.zeros(ng[1])]
    ubg = [np.zeros(ng[0]), np.full(ng[1], np.inf)]
    if problem.max_gimbal_acceleration is not None:
        # the env's actuator: |r_k - r_(k-1)| <= a dt, from rest (r_-1 = 0) to rest (r_N = 0)
        zeros = sym.zeros(4, 1)
        du = ca.horzcat(us, zeros) - ca.horzcat(zeros, us)
        lim = problem.max_gimbal_acceleration * dt
        g += [ca.vec(du - lim), ca.vec(du + lim)]
        lbg += [np.full(4 * (n + 1), -np.inf), np.zeros(4 * (n + 1))]
        ubg += [np.zeros(4 * (n + 1)), np.full(4 * (n + 1), np.inf)]
    smooth = ca.sumsqr(ca.diff(us, 1, 1) / rmax) / n
    if fixed_time is None:
        objective = t_var / guess.final_time + SMOOTHING * smooth
    else:
        objective = -z + SMOOTHING * smooth
    w = ca.vertcat(t_var, z, ca.vec(xs), ca.vec(ss), ca.vec(us))
    nlp = {"x": w, "f": objective, "g": ca.vertcat(*g[:4], g[4], *g[5:])}
    options = dict(IPOPT_OPTIONS)
    if warm:
        # from a converged neighbour: start with a small barrier, close to the guess
        options.update(WARM_START_OPTIONS)
    solver = ca.nlpsol("min_time", "ipopt", nlp, options)

    # bounds, in the order of w (the columns of xs, ss and us stacked)
    x_lb = np.full((n + 1, 7), -np.inf)
    x_ub = np.full((n + 1, 7), np.inf)
    x_lb[0] = x_ub[0] = np.concatenate([problem.initial_attitude, problem.initial_omega])
    s_lb = np.full((n + 1, 4), -np.inf)
    s_ub = np.full((n + 1, 4), np.inf)
    s_lb[0] = s_ub[0] = problem.initial_gimbal_angles
    if problem.final_gimbal_angles is not None:
        s_lb[n] = s_ub[n] = problem.final_gimbal_angles
    if fixed_time is None:
        (t_lo, t_hi), (z_lo, z_hi) = problem.final_time_bounds, (0.0, 0.0)
    else:
        (t_lo, t_hi), (z_lo, z_hi) = (fixed_time, fixed_time), (0.0, np.inf)
    lbw = np.concatenate([[t_lo, z_lo], x_lb.ravel(), s_lb.ravel(), np.full(4 * n, -rmax)])
    ubw = np.concatenate([[t_hi, z_hi], x_ub.ravel(), s_ub.ravel(), np.full(4 * n, rmax)])

    # the guess's own trajectory: every shooting constraint met, only the end ones not
    t0 = guess.final_time if fixed_time is None else fixed_time
    start = MinTimeSolution(problem, guess.rates, t0)
    z0 = 0.0 if fixed_time is None else max(start.min_singularity_measure(p), 0.0)
    nodes = np.concatenate([start.quaternions, start.body_rates], axis=1)
    w0 = np.concatenate([[t0, z0], nodes.ravel(), start.gimbal_nodes.ravel(), guess.rates.ravel()])
    out = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    stats = solver.stats()
    wopt = np.asarray(out["x"]).ravel()
    rates = wopt[2 + 11 * (n + 1) :].reshape(n, 4)
    return stats, np.clip(rates, -rmax, rmax), float(wopt[0]), float(wopt[1])


def _dips(solution: MinTimeSolution, bound: float) -> np.ndarray:
    """Rows (interval, fraction) where ``m`` dips below ``bound - MEASURE_TOL`` between
    the check points: each violating interval's worst sample on a fine grid."""
    p = solution.problem
    n = solution.rates.shape[0]
    per = p.check_points * FINE_CHECK
    frac = np.arange(per + 1) / per
    sigma = (
        solution.gimbal_nodes[:-1, None, :]
        + (frac * solution.dt)[None, :, None] * solution.rates[:, None, :]
    )
    m = physics.singularity_measure(sigma, p.cluster.pyramid_angle)  # (N, per + 1)
    worst = np.argmin(m, axis=1)
    bad = m[np.arange(n), worst] < bound - MEASURE_TOL
    return np.stack([np.flatnonzero(bad), frac[worst[bad]]], axis=1)


COARSE_FACTOR = 4
"""The first solve runs on N / COARSE_FACTOR intervals (from the paper's plan); the
problem's grid then starts from it: far fewer iterations on the fine grid."""


def _optimize(
    problem: MinTimeProblem,
    initial: MinTimeSolution | None,
    final_time: float | None,
    fixed_time: float | None,
) -> MinTimeSolution:
    t_start, cpu_start = time.perf_counter(), time.process_time()
    guess = _guess_from(problem, initial, fixed_time if fixed_time is not None else final_time)
    objective = "min_time" if fixed_time is None else "max_margin"
    stages = []
    coarse_n = problem.intervals // COARSE_FACTOR
    if initial is None and coarse_n >= 10:
        coarse = replace(problem, intervals=coarse_n)
        stats, rates, t_final, _ = _solve(
            coarse, _guess_from(coarse, None, guess.final_time), fixed_time, np.zeros((0, 2))
        )
        stages.append(
            {
                "intervals": coarse_n,
                "status": stats["return_status"],
                "iterations": stats["iter_count"],
            }
        )
        if stats["success"]:
            guess = _Guess(
                _resample(MinTimeSolution(coarse, rates, t_final), problem.intervals), t_final
            )
    extra = np.zeros((0, 2))
    # a converged neighbour on a coarser grid: start close to it (a given initial plan
    # solved another problem, and may be infeasible for this one: a cold start)
    # (measured: the max-margin fine stage from its coarse plan with the small barrier
    # wandered for 940 iterations and lost margin, 0.81 -> 0.58, where cold it converges)
    warm = bool(stages) and fixed_time is None
    while True:
        stats, rates, t_final, z = _solve(problem, guess, fixed_time, extra, warm)
        sol = MinTimeSolution(problem, rates, t_final, objective)
        bound = problem.min_measure if fixed_time is None else z
        dips = _dips(sol, bound)
        stages.append({
            "intervals": problem.intervals, "status": stats["return_status"],
            "iterations": stats["iter_count"], "extra_check_points": int(extra.shape[0]),
            "dips": int(dips.shape[0]),
        })  # fmt: skip
        if not stats["success"] or not dips.shape[0] or len(stages) > MAX_REFINEMENTS + 1:
            break
        extra = np.concatenate([extra, dips])
        guess = _Guess(rates, t_final)
        warm = fixed_time is None
    diagnostics = {
        "method": "multiple shooting (RK4, piecewise-constant rates), IPOPT via CasADi",
        "objective": objective,
        "status": stats["return_status"],
        "success": bool(stats["success"]),
        "iterations": int(sum(st["iterations"] for st in stages)),
        "check_points": problem.check_points,
        "extra_check_points": int(extra.shape[0]),
        "stages": stages,
        "margin_variable": z if fixed_time is not None else None,
        "smoothing": SMOOTHING,
        "ipopt_options": dict(IPOPT_OPTIONS),
        "casadi_version": _casadi().__version__,
        "wall_time_s": time.perf_counter() - t_start,
        # the machine is shared: the process's CPU time is the one-core figure
        "cpu_time_s": time.process_time() - cpu_start,
    }
    return MinTimeSolution(problem, sol.rates, sol.final_time, objective, diagnostics)


FRONTIER_TOL = 0.25
"""Bracket width (s) at which :func:`min_time`'s frontier search stops."""


def min_time(
    problem: MinTimeProblem,
    initial: MinTimeSolution | None = None,
    final_time_guess: float | None = None,
    method: str = "auto",
) -> MinTimeSolution:
    """The least-time plan of ``problem`` (``m >= problem.min_measure`` all along).

    ``method`` "direct": T is a variable, minimized (warm start: ``initial``, resampled
    onto this grid and scaled in time to ``final_time_guess``, or else the paper's
    plan scaled in time, :func:`paper_guess`). "frontier": the smallest T whose
    best margin (:func:`max_margin`) reaches ``min_measure``, by bisection on T to
    :data:`FRONTIER_TOL` s, each solve from the plan of the bracket's lower end
    followed by rest (a feasible start); the plan returned is the upper end's.
    "auto" (default): direct, then the frontier when IPOPT fails (measured: the direct
    solve converges for m >= 0, 0.1 and 0.3 on the paper's slew and fails for the
    paper's 0.64, where the feasible set is thin and IPOPT's first steps leave it).
    Check ``diagnostics["success"]``.
    """
    if method not in ("auto", "direct", "frontier"):
        raise ValueError(f"method: expected 'auto', 'direct' or 'frontier', got {method!r}")
    if method != "frontier":
        sol = _optimize(problem, initial, final_time_guess, None)
        if sol.diagnostics["success"] or method == "direct":
            return sol
    return _frontier(problem, initial)


def _frontier(problem: MinTimeProblem, initial: MinTimeSolution | None) -> MinTimeSolution:
    """:func:`min_time`'s frontier search (see there). The upper end starts at the paper
    guess's time (stretched 1.5x until its best margin reaches the bound) and each
    bisection point starts from the upper end's plan squeezed in time (it turns a
    little short, which IPOPT repairs in a few dozen iterations: measured, where a
    shorter plan padded with rest on the coarser intervals of a longer T is no start
    at all). The lower end starts at ``initial``'s time when it is a least-time plan
    of a looser bound, else at 0."""
    t_start, cpu_start = time.perf_counter(), time.process_time()
    m_min = problem.min_measure
    lo = 0.0
    if (
        initial is not None
        and initial.objective == "min_time"
        and initial.problem.min_measure <= m_min
        and initial.diagnostics.get("success")
    ):
        lo = initial.final_time
    history: list[tuple[float, float, dict[str, Any]]] = []
    upper: MinTimeSolution | None = None
    hi = max(paper_guess(problem).final_time, 1.5 * lo)
    previous = None
    while upper is None:
        sol = max_margin(problem, hi, initial=previous)
        history.append((hi, sol.min_singularity_measure(), sol.diagnostics))
        if sol.diagnostics["success"] and sol.min_singularity_measure() >= m_min:
            upper = sol
        elif hi >= problem.final_time_bounds[1]:
            return sol
        else:
            lo, previous = hi, sol if sol.diagnostics["success"] else previous
            hi = min(1.5 * hi, problem.final_time_bounds[1])
    while upper.final_time - lo > FRONTIER_TOL:
        t = 0.5 * (lo + upper.final_time)
        sol = max_margin(problem, t, initial=upper)
        margin = sol.min_singularity_measure()
        history.append((t, margin, sol.diagnostics))
        if sol.diagnostics["success"] and margin >= m_min:
            upper = sol
        else:
            lo = t
    d = dict(upper.diagnostics)
    d.update(
        {
            "method": "frontier: bisection on T of max-margin plans, " + d["method"],
            "objective": "min_time",
            "bracket_s": [lo, upper.final_time],
            "frontier": [
                {"final_time_s": t, "margin": m, "status": dd["status"]} for t, m, dd in history
            ],
            "iterations": int(sum(dd["iterations"] for _, _, dd in history)),
            "wall_time_s": time.perf_counter() - t_start,
            "cpu_time_s": time.process_time() - cpu_start,
        }
    )
    return MinTimeSolution(
        replace(upper.problem, min_measure=m_min), upper.rates, upper.final_time, "min_time", d
    )


def max_margin(
    problem: MinTimeProblem, final_time: float, initial: MinTimeSolution | None = None
) -> MinTimeSolution:
    """The plan of duration ``final_time`` (s) with the largest smallest ``m``: the best
    margin any plan on this grid keeps while finishing in that time (``problem``'s
    ``min_measure`` is not used; the margin is ``min_singularity_measure()``)."""
    t = real_number(final_time, "final_time")
    if not t > 0:
        raise ValueError(f"final_time: must be > 0 s, got {final_time!r}")
    return _optimize(problem, initial, None, t)


CONTINUATION_RATIO = 0.75
"""Ratio of successive maneuver times in :func:`max_margin_by_continuation`."""


def max_margin_by_continuation(problem: MinTimeProblem, final_time: float) -> MinTimeSolution:
    """:func:`max_margin` for ``final_time`` s reached from the paper's plan's time (the
    paper guess, :func:`paper_guess`) in steps of :data:`CONTINUATION_RATIO`, each solve
    from the previous plan squeezed (or stretched) in time: the paper's plan stretched
    straight to a short T turns far too little to start from (measured: the 150 -> 100
    -> 75 -> 60 -> 50 s chain converges in 18-110 iterations per level)."""
    t = real_number(final_time, "final_time")
    if not t > 0:
        raise ValueError(f"final_time: must be > 0 s, got {final_time!r}")
    t0 = paper_guess(problem).final_time
    times = [t0]
    while abs(math.log(times[-1] / t)) > abs(math.log(CONTINUATION_RATIO)):
        times.append(
            times[-1] * (CONTINUATION_RATIO if t < times[-1] else 1.0 / CONTINUATION_RATIO)
        )
    times.append(t)
    sol = None
    for step in times:
        sol = max_margin(problem, step, initial=sol)
        if not sol.diagnostics["success"]:
            break
    assert sol is not None
    return sol


# ---------------------------------------------------------------------------
# Replay in the env
# ---------------------------------------------------------------------------


def replay(
    solution: MinTimeSolution, env_id: str = "CMGSlew-v1", settle: float = 0.0
) -> dict[str, Any]:
    """Run the plan's rates in ``env_id`` (dt = T / N, the plan's substeps) and report what
    the env reaches: ``attitude_error_deg`` and ``body_rate`` (rad/s, norm) at T, the
    smallest ``m`` at the env's steps, and with ``settle`` > 0 s the same after holding
    the gimbals still that long."""
    import gymnasium as gym

    import cmg_gym  # noqa: F401  (registers the envs)

    p = solution.problem
    n = solution.rates.shape[0]
    kwargs: dict[str, Any] = {
        "scenario": "paper",
        "spacecraft": p.spacecraft,
        "cluster": p.cluster,
        "dt": solution.dt,
        "substeps": p.substeps,
        "horizon": solution.final_time + settle + solution.dt,
    }
    if p.max_gimbal_acceleration is not None:
        kwargs["actuator"] = {"max_gimbal_acceleration": p.max_gimbal_acceleration}
    env = gym.make(env_id, **kwargs)
    try:
        _, info = env.reset(
            seed=0,
            options={
                "quaternion": p.initial_attitude,
                "omega": p.initial_omega,
                "gimbal_angles": p.initial_gimbal_angles,
                "target_quaternion": p.target_attitude,
            },
        )
        measures = [float(info["singularity_measure"])]
        for u in solution.rates:
            _, _, _, _, info = env.step(u / p.cluster.max_gimbal_rate)
            measures.append(float(info["singularity_measure"]))
        out = {
            "env_id": env_id,
            "dt_s": solution.dt,
            "steps": n,
            "time_s": float(info["time"]),
            "attitude_error_deg": float(info["attitude_error_deg"]),
            "body_rate": float(np.linalg.norm(info["omega"])),
            "min_singularity_measure": min(measures),
        }
        if settle > 0:
            for _ in range(int(math.ceil(settle / solution.dt - 1e-9))):
                _, _, _, _, info = env.step(np.zeros(4))
            out["settled_attitude_error_deg"] = float(info["attitude_error_deg"])
            out["settled_body_rate"] = float(np.linalg.norm(info["omega"]))
        return out
    finally:
        env.close()


# ---------------------------------------------------------------------------
# The agile family's limits: python -m baselines.min_time limits
# ---------------------------------------------------------------------------

LIMIT_MEASURES = (0.64, 0.3, 0.1, 0.0)
"""Margins of the least-time table: none up to the paper's 0.64."""
LIMIT_YAW_OFFSETS_DEG = (-40.0, 40.0)
"""Yaw-offset starts (the paper_yaw_offset scenario's extremes; 0 is the paper's slew)."""
REPLAY_ATTITUDE_DEG = 0.01
REPLAY_RATE = 1e-4
"""A plan counts when the env, replaying it, ends within these of the target at rest."""


def _row(sol: MinTimeSolution, env_id: str) -> dict[str, Any]:
    d = sol.diagnostics
    try:
        r = replay(sol, env_id)
    except ValueError as exc:  # a failed solve's grid the env refuses (e.g. dt too long)
        r = {"attitude_error_deg": math.nan, "body_rate": math.nan, "error": str(exc)}
    return {
        "final_time_s": sol.final_time,
        "min_singularity_measure": sol.min_singularity_measure(),
        "final_gimbal_angles_deg": np.degrees(sol.gimbal_nodes[-1]).tolist(),
        "replay_attitude_error_deg": r["attitude_error_deg"],
        "replay_body_rate": r["body_rate"],
        "reaches_target": bool(
            d["success"]
            and r["attitude_error_deg"] <= REPLAY_ATTITUDE_DEG
            and r["body_rate"] <= REPLAY_RATE
        ),
        "status": d["status"],
        "iterations": d["iterations"],
        "wall_time_s": d["wall_time_s"],
        "cpu_time_s": d.get("cpu_time_s"),
    }


def compute_limits(
    intervals: int = 100,
    substeps: int = 2,
    env_id: str = "CMGSlew-v1",
    log: Any = print,
    plans_dir: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """The least time of the paper's slew for each of :data:`LIMIT_MEASURES` and from the
    :data:`LIMIT_YAW_OFFSETS_DEG` starts (m >= 0), and for each ``agile`` level's
    maneuver time the best margin any plan keeps (gimbal end angles free, rates
    bounded by the cluster's 2 rad/s), each plan replayed in ``env_id``.

    The margins are solved loose to tight (see :func:`min_time` for the methods); the
    levels' best margins by continuation in T (in the code). A level below the least
    time at m >= 0 has no plan.
    With ``plans_dir`` each level's plan is saved there as ``agile_<T>s.json`` (what
    :class:`baselines.min_time_policy.MinTimePolicy` loads from :data:`PLANS_DIR`).
    """
    from baselines.families import FAMILIES

    grid = {"intervals": intervals, "substeps": substeps}
    load = [os.getloadavg()[0]] if hasattr(os, "getloadavg") else []
    t0 = time.perf_counter()
    margins, loosest = [], None
    for m in sorted(LIMIT_MEASURES):
        # the direct solve from the paper's plan; the frontier search (from the looser
        # least time) where it fails, and at once for the paper's 0.64, where the
        # direct solve fails (measured)
        problem = MinTimeProblem.paper(min_measure=m, **grid)
        sol = min_time(problem, method="direct") if m < 0.5 else None
        if sol is None or not sol.diagnostics["success"]:
            sol = min_time(problem, initial=loosest, method="frontier")
        row = {"min_measure": m, **_row(sol, env_id)}
        log(
            f"m >= {m:g}: {row['final_time_s']:.3f} s ({row['status']}, {row['cpu_time_s']:.1f} s CPU)"
        )
        margins.append(row)
        if row["reaches_target"]:
            loosest = sol
    offsets = []
    for yaw in LIMIT_YAW_OFFSETS_DEG:
        sol = min_time(MinTimeProblem.paper(yaw_offset=math.radians(yaw), **grid))
        row = {"yaw_offset_deg": yaw, "min_measure": 0.0, **_row(sol, env_id)}
        log(f"yaw {yaw:+g} deg: {row['final_time_s']:.3f} s ({row['status']})")
        offsets.append(row)
    fastest = min((r["final_time_s"] for r in margins if r["reaches_target"]), default=math.inf)
    # Best margins by continuation in T, down from the paper's 150 s (each level from the
    # previous level's plan squeezed in time), then back up (each from the next shorter
    # level's plan stretched): the better of the two local optima is kept.
    times = sorted(FAMILIES["agile"].levels, reverse=True)
    best: dict[float, MinTimeSolution] = {}
    for order in (times, times[::-1]):
        previous = None
        for t in order:
            if t < fastest:
                continue
            sol = max_margin(MinTimeProblem.paper(**grid), t, initial=previous)
            ok = sol.diagnostics["success"]
            if ok and (
                t not in best or sol.min_singularity_measure() > best[t].min_singularity_measure()
            ):
                best[t] = sol
            previous = best.get(t, previous)
            log(
                f"T = {t:g} s: margin {sol.min_singularity_measure():.4f} ({sol.diagnostics['status']})"
            )
    levels = []
    for t in FAMILIES["agile"].levels:
        if t not in best:
            reason = (
                f"below the least time at m >= 0 ({fastest:.3f} s)"
                if t < fastest
                else "no max-margin solve converged"
            )
            levels.append(
                {"maneuver_time_s": t, "feasible": False, "best_margin": None, "reason": reason}
            )
            continue
        row = _row(best[t], env_id)
        feasible = row["reaches_target"] and row["min_singularity_measure"] > 0.0
        if plans_dir is not None and feasible:
            row["plan_file"] = best[t].save(Path(plans_dir) / plan_file_name(t)).name
        levels.append(
            {"maneuver_time_s": t, "feasible": feasible,
             "best_margin": row["min_singularity_measure"], **row}
        )  # fmt: skip
    if hasattr(os, "getloadavg"):
        load.append(os.getloadavg()[0])
    return {
        "format": "cmg-gym agile limits",
        "version": 1,
        "maneuver": "paper: (0, -30, 0) deg -> (150, -30, 0) deg, 3-2-1, gimbals from 0, at rest",
        "gimbal_end": "free",
        "rate_limit": CMGCluster().max_gimbal_rate,
        "min_time": margins,
        "yaw_offsets": offsets,
        "agile_levels": levels,
        "provenance": {
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "command": "python -m baselines.min_time limits --json PATH",
            "machine": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "load_average_1min": load,
            "python": platform.python_version(),
            "casadi": _casadi().__version__,
            "transcription": (
                f"multiple shooting, {intervals} intervals of piecewise-constant gimbal rates, "
                f"{substeps} RK4 substeps each, margin checked at {MinTimeProblem.paper().check_points}"
                " points per interval with a curvature back-off"
            ),
            "ipopt_options": dict(IPOPT_OPTIONS),
            "replay_env": env_id,
            "total_wall_time_s": time.perf_counter() - t0,
        },
    }


PLANS_DIR = Path(__file__).parent / "data" / "min_time_plans"
"""Where ``limits`` saves the agile levels' plans (the shipped ones)."""


def plan_file_name(maneuver_time: float) -> str:
    """The file name of a level's plan, e.g. ``agile_50s.json``."""
    return f"agile_{maneuver_time:g}s.json"


AGILE_LIMITS_FILE = Path(__file__).parent / "data" / "agile_limits.json"
"""The shipped limits of the agile family (``python -m baselines.min_time limits --json``)."""


def agile_limits(path: str | os.PathLike[str] = AGILE_LIMITS_FILE) -> dict[str, Any]:
    """The limits JSON written by ``limits --json`` (read without CasADi)."""
    from cmg_gym.io import read_json_object

    return read_json_object(path, "agile limits")


def limits_markdown(data: dict[str, Any]) -> str:
    """The limits JSON of :func:`compute_limits` as Markdown tables for BENCHMARK.md."""

    def fmt(v: float | None, spec: str) -> str:
        return "-" if v is None else format(v, spec)

    lines = [
        "| start | margin m >= | least time (s) | reached (env replay) |",
        "|---|---|---|---|",
    ]
    for r in data["min_time"]:
        ok = "yes" if r["reaches_target"] else f"no ({r['status']})"
        lines.append(f"| paper | {r['min_measure']:g} | {r['final_time_s']:.2f} | {ok} |")
    for r in data["yaw_offsets"]:
        ok = "yes" if r["reaches_target"] else f"no ({r['status']})"
        lines.append(
            f"| yaw offset {r['yaw_offset_deg']:+g} deg | {r['min_measure']:g} | "
            f"{r['final_time_s']:.2f} | {ok} |"
        )
    lines += [
        "",
        "| agile maneuver time T (s) | feasible | best margin (max over plans of min m) |",
        "|---|---|---|",
    ]
    for r in data["agile_levels"]:
        lines.append(
            f"| {r['maneuver_time_s']:g} | {'yes' if r['feasible'] else 'no'} | "
            f"{fmt(r['best_margin'], '.3f')} |"
        )
    p = data["provenance"]
    lines += [
        "",
        f"Gimbal end angles free, rates <= {data['rate_limit']:g} rad/s; {p['transcription']}; "
        f"each plan replayed in {p['replay_env']}. Computed {p['date']} on {p['machine']} "
        f"({p['cpu_count']} cores, load {', '.join(f'{x:.1f}' for x in p['load_average_1min'])}) "
        f"by `{p['command']}` in {p['total_wall_time_s']:.0f} s. A local solver's figures: "
        "each least time is that of a plan that exists (an upper bound), each best margin "
        "one a plan keeps (a lower bound); where a longer level shows a smaller margin than "
        "a shorter one, the longer level's solve stopped at a worse local optimum.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m baselines.min_time limits [--json PATH] [--intervals N] [--substeps S]``."""
    parser = argparse.ArgumentParser(prog="python -m baselines.min_time")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("limits", help="the agile family's physical limits (least times, margins)")
    p.add_argument("--json", metavar="PATH", help="write the limits as JSON")
    p.add_argument("--intervals", type=int, default=100, help="control intervals N")
    p.add_argument("--substeps", type=int, default=2, help="RK4 steps per interval")
    p.add_argument("--env-id", default="CMGSlew-v1", help="env the plans are replayed in")
    p.add_argument(
        "--plans", metavar="DIR", default=None, help="also save each level's plan in DIR"
    )
    args = parser.parse_args(argv)
    data = compute_limits(args.intervals, args.substeps, args.env_id, plans_dir=args.plans)
    print(limits_markdown(data))
    if args.json:
        from cmg_gym.io import write_json

        print(f"limits written to {write_json(args.json, data)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
