"""The paper's closed-loop controller as a policy: track the open-loop reference.

:class:`ReferencePolicy` commands, in ``CMGSlew-v0``, the torque of the Lyapunov
tracking law (Eq. 18) about the open-loop reference (attitude, body rate, and
``I omega_dot_ref`` from the reference quantities through Eq. 14, as the paper
recommends), steered into gimbal rates by the pseudoinverse (Eq. 9) or by the
null-motion law (Eqs. 10 and 19) that pulls the gimbals onto the reference
angles ``sigma_R``.

It acts from observations alone. The law is invariant to a common change of the
inertial frame (``H(q) q_ref`` is the vector part of ``conj(q) (x) q_ref``), so it
works in the target frame: the body attitude there is ``conj(error quaternion)``
and the reference ``conj(q_target) (x) q_ref(t)``, ``q_target`` being the planned
maneuver's target. Before the maneuver time the reference follows the plan;
after it, the reference rests at the final planned state.

:class:`ReplanningReferencePolicy` is the same controller re-solving the plan
(Eq. 8) from the measured state when the tracking error or the singularity
measure crosses a threshold, or on a schedule.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from baselines.feedback import (
    null_motion_rates,
    quaternion_product,
    tracking_torque,
    wrap_angle,
)
from baselines.open_loop import (
    OpenLoopProblem,
    OpenLoopSolution,
    optimize,
    paper_solution,
)
from baselines.policy import BatchedPolicy
from baselines.steering import limit_gimbal_rates, pseudoinverse_rates
from cmg_gym import physics
from cmg_gym.config import SlewConfig, decode_observation
from cmg_gym.layout import OBS
from cmg_gym.params import CMGCluster, Spacecraft

_MOMENTUM_RESOLUTION = 1e-5

PAPER_SCENARIOS = ("paper", "paper_yaw_offset")
"""Scenarios whose episodes are the paper's slew: the policy tracks the paper's plan."""


@dataclass(frozen=True)
class Reference:
    """Reference quantities at a set of times, in one frame, each ``(..., n)``."""

    quaternion: np.ndarray
    body_rate: np.ndarray
    gimbal_angles: np.ndarray
    body_acceleration: np.ndarray


def reference_trajectory(
    solution: OpenLoopSolution, t: np.ndarray, frame: np.ndarray | None = None
) -> Reference:
    """The reference of an open-loop plan at times ``t`` (s, any shape).

    ``frame``: a quaternion ``f``; the attitude is returned as ``conj(f) (x) q_ref``
    (e.g. ``f`` = the plan's target gives the target frame). The acceleration is
    ``omega_dot_ref`` of Eq. (14) evaluated on the reference quantities.
    """
    p = solution.problem
    t = np.asarray(t, dtype=np.float64)
    q = solution.quaternion(t)
    sigma = solution.gimbal_angles(t)
    h = physics.cmg_momentum(sigma, p.cluster)
    omega = physics.body_rate_from_momentum(q, p.total_momentum, h, p.spacecraft.inertia_inv)
    c = physics.cmg_jacobian(sigma, p.cluster)
    torque = np.einsum("...ij,...j->...i", c, solution.gimbal_rates(t))
    # Eq. (14) on the reference
    acc = physics.body_acceleration(
        omega, h, torque, p.spacecraft.inertia, p.spacecraft.inertia_inv
    )
    if frame is not None:
        q = physics.quaternion_multiply(physics.quaternion_conjugate(frame), q)
    return Reference(q, omega, sigma, acc)


# Columns of a reference row (one plan sampled at a time): [q, omega, sigma, omega_dot].
REF_Q, REF_OMEGA, REF_SIGMA, REF_OMEGA_DOT = slice(0, 4), slice(4, 7), slice(7, 11), slice(11, 14)


class _Table:
    """One plan's reference sampled every ``dt / 2`` in the target frame (the hold
    intervals' starts and midpoints), with a direct evaluation off that grid."""

    def __init__(self, solution: OpenLoopSolution, dt: float, steps: int) -> None:
        self.solution = solution
        self.dt = dt
        self.frame = solution.problem.target_attitude
        ref = reference_trajectory(solution, np.arange(2 * steps + 2) * (0.5 * dt), self.frame)
        self.values = np.concatenate(
            [ref.quaternion, ref.body_rate, ref.gimbal_angles, ref.body_acceleration], axis=-1
        )
        # float32 observation times are exact to ~2e-5 s over a 200 s episode
        self.tol = min(0.1 * dt, 1e-4)

    def lookup(self, t: np.ndarray) -> np.ndarray:
        """Rows ``[q (4), omega (3), sigma (4), omega_dot (3)]`` at times ``t`` (n,)."""
        half = 0.5 * self.dt
        k = np.rint(t / half).astype(np.int64)
        last = self.values.shape[0] - 1
        on_grid = (np.abs(t - k * half) <= self.tol) & (k >= 0) & (k <= last)
        if on_grid.all():
            return self.values[k]
        out = np.empty((t.shape[0], self.values.shape[1]))
        out[on_grid] = self.values[k[on_grid]]
        off = ~on_grid
        ref = reference_trajectory(self.solution, t[off], self.frame)
        out[off] = np.concatenate(
            [ref.quaternion, ref.body_rate, ref.gimbal_angles, ref.body_acceleration], axis=-1
        )
        return out


class ReferencePolicy(BatchedPolicy):
    """Vadali & Krishnan's tracking controller for ``CMGSlew-v0`` (SB3 ``predict``).

    Build it with :meth:`for_config`. With a fixed ``solution`` (the paper's plan
    for the paper scenarios) every env tracks that plan, indexed by the observed
    time. Otherwise (``replan=True``) each new episode, detected by
    ``episode_start`` or by an observed time of 0, is planned from its first
    observation (relative rotation to the target, gimbal angles, and the total
    momentum they imply) with ``replan_starts`` SLSQP starts; plans are cached by
    that initial state. If planning fails, that episode tracks the rest state at
    the target (Eq. 18 as a regulator, null motion toward the initial gimbal
    angles); ``plan_failures`` counts such episodes.

    The env holds each action over ``dt``. With ``hold_midpoint`` (default) the
    continuous-time law is evaluated at the state predicted for the middle of the
    hold interval, which makes the sampled law second-order accurate in ``dt``;
    ``hold_midpoint=False`` evaluates it at the sampled state, as written.
    """

    def __init__(
        self,
        spacecraft: Spacecraft,
        cluster: CMGCluster,
        dt: float,
        horizon: float,
        solution: OpenLoopSolution | None = None,
        null_motion: bool = True,
        k: float = 0.02,
        k1: float = 0.1,
        k2: float = 0.5,
        maneuver_time: float = 150.0,
        replan_starts: int = 4,
        replan_steps: int = 100,
        hold_midpoint: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__(cluster.max_gimbal_rate)
        if not (k > 0 and k1 > 0 and k2 > 0):
            raise ValueError(f"gains: k, k1, k2 must be > 0, got {k}, {k1}, {k2}")
        if not (dt > 0 and horizon >= dt):
            raise ValueError(f"dt, horizon: need 0 < dt <= horizon, got {dt}, {horizon}")
        if not maneuver_time > 0:
            raise ValueError(f"maneuver_time: must be > 0 s, got {maneuver_time}")
        self.spacecraft = spacecraft
        self.cluster = cluster
        self.dt = float(dt)
        self.steps = int(math.ceil(horizon / dt - 1e-9))
        self.null_motion = bool(null_motion)
        self.k, self.k1, self.k2 = float(k), float(k1), float(k2)
        self.maneuver_time = float(maneuver_time)
        self.replan_starts = int(replan_starts)
        self.replan_steps = int(replan_steps)
        self.hold_midpoint = bool(hold_midpoint)
        self.seed = int(seed)
        self.solution = solution
        self._fixed = None if solution is None else _Table(solution, self.dt, self.steps)
        self._plans: dict[bytes, _Table | None] = {}
        self._env_tables: list[_Table | _RestAt | None] = []
        self._env_start_time = np.zeros(0)
        self.plan_failures = 0
        self._u_cos = physics.unit_momenta(np.zeros(4), cluster.pyramid_angle)
        self._u_sin = physics.unit_momenta(np.full(4, 0.5 * np.pi), cluster.pyramid_angle)

    @classmethod
    def for_config(
        cls,
        config: SlewConfig,
        null_motion: bool = True,
        solution: OpenLoopSolution | None = None,
        **kwargs: Any,
    ) -> ReferencePolicy:
        """The policy for envs built with ``config`` (``env.unwrapped.config``).

        ``solution`` defaults to the shipped paper plan for the scenarios "paper"
        and "paper_yaw_offset", and to planning each episode otherwise.
        """
        if solution is None and config.scenario in PAPER_SCENARIOS:
            solution = paper_solution()
        return cls(
            config.spacecraft,
            config.cluster,
            config.dt,
            config.horizon,
            solution=solution,
            null_motion=null_motion,
            **kwargs,
        )

    @property
    def replan(self) -> bool:
        """True when each episode is planned from its first observation."""
        return self._fixed is None

    # -- planning ----------------------------------------------------------

    def plan(
        self, error_quaternion: np.ndarray, omega: np.ndarray, sigma: np.ndarray
    ) -> _Table | None:
        """The (cached) plan from one observed initial state, in the target frame;
        None if no start of the optimizer reached a feasible maneuver."""
        q0 = physics.quaternion_conjugate(error_quaternion)
        q0 = q0 / np.linalg.norm(q0)
        key = np.round(np.concatenate([q0, omega, sigma]), 7).tobytes()
        if key not in self._plans:
            problem = self.episode_problem(q0, omega, sigma)
            try:
                self._plans[key] = _Table(self.solve(problem), self.dt, self.steps)
            except RuntimeError:
                self._plans[key] = None
        table = self._plans[key]
        if table is None:
            self.plan_failures += 1
        return table

    def episode_problem(
        self, q0: np.ndarray, omega: np.ndarray, sigma: np.ndarray
    ) -> OpenLoopProblem:
        """The open-loop problem of an episode from its first observed state: from ``q0``
        (body in the target frame) to the identity in ``maneuver_time``, on
        ``replan_steps`` RK4 steps, with the total momentum the state implies."""
        return OpenLoopProblem(
            initial_attitude=q0,
            target_attitude=np.array([1.0, 0.0, 0.0, 0.0]),
            duration=self.maneuver_time,
            initial_gimbal_angles=sigma,
            total_momentum=self._implied_momentum(q0, omega, sigma),
            spacecraft=self.spacecraft,
            cluster=self.cluster,
            steps=self.replan_steps,
        )

    def solve(self, problem: OpenLoopProblem) -> OpenLoopSolution:
        """An episode's plan (Eq. 8): ``replan_starts`` SLSQP starts, the best refined.
        ``RuntimeError`` when none reaches a feasible maneuver. Subclasses substitute
        another planner here and keep the tracking (``baselines.learned_plan``)."""
        return optimize(problem, starts=self.replan_starts, refine=1, seed=self.seed)

    def _implied_momentum(self, q: np.ndarray, omega: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Total momentum ``R^T (I omega + h)`` (Eq. 2) of one observed state, in the target
        frame (an inertial frame: the target is fixed over an episode)."""
        h0 = physics.cmg_momentum(sigma, self.cluster)
        total = physics.total_momentum_inertial(q, omega, h0, self.spacecraft.inertia)
        # float32 observations of the gimbal angles alone leave |h| errors of ~1e-4
        # N m s; below this the momentum is zero (it would turn the body < 1e-6 rad/s)
        if np.linalg.norm(total) < _MOMENTUM_RESOLUTION * self.cluster.wheel_momentum:
            total = np.zeros(3)
        return total

    def _episode_tables(self, d: dict[str, np.ndarray], starts: np.ndarray) -> None:
        """Plan every env that starts an episode (or has no plan yet)."""
        n = starts.shape[0]
        if len(self._env_tables) != n:
            self._env_tables = [None] * n
            self._env_start_time = np.zeros(n)
        for i in range(n):
            if starts[i] or self._env_tables[i] is None:
                self._env_start_time[i] = d["time"][i]
                table = self.plan(d["error_quaternion"][i], d["omega"][i], d["gimbal_angles"][i])
                self._env_tables[i] = table if table is not None else _RestAt(d["gimbal_angles"][i])

    def _reference(self, t: np.ndarray) -> np.ndarray:
        """Reference rows ``[q, omega, sigma, omega_dot]`` at observed times ``t``: (n,) or
        (k n,) for k times per env, env index fastest."""
        if self._fixed is not None:
            return self._fixed.lookup(t)
        n = len(self._env_tables)
        tau = t.reshape(-1, n) - self._env_start_time
        rows = [table.lookup(tau[:, i]) for i, table in enumerate(self._env_tables)]
        return np.stack(rows, axis=1).reshape(t.shape[0], -1)

    # -- acting ------------------------------------------------------------

    def _cluster(self, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CMG momentum ``h`` (Eq. 3) and Jacobian ``C`` at gimbal angles ``(n, 4)``.

        A single-gimbal CMG's momentum turns in its gimbal plane, so each unit momentum is
        ``cos(sigma_i) u_i(0) + sin(sigma_i) u_i(pi/2)``; with ``u(0)`` and ``u(pi/2)`` taken
        once from :func:`cmg_gym.physics.unit_momenta`, ``h`` and ``C`` cost two small matrix
        products instead of the dozens of numpy calls that dominate at env batch sizes.
        """
        s, c = np.sin(sigma), np.cos(sigma)
        h = (c @ self._u_cos.T + s @ self._u_sin.T) * self.cluster.wheel_momentum
        jac = (c[:, None, :] * self._u_sin - s[:, None, :] * self._u_cos) * (
            self.cluster.wheel_momentum
        )
        return h, jac

    def _update_references(self, observation: np.ndarray, episode_start: np.ndarray) -> None:
        """Before acting: plan every env that starts an episode (when planning each)."""
        if self._fixed is None:
            d = decode_observation(observation)
            self._episode_tables(d, episode_start | (observation[:, OBS.time] <= 0.0))

    def act(self, observation: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        t = observation[:, OBS.time]
        self._update_references(observation, episode_start)
        q = physics.quaternion_conjugate(observation[:, OBS.error_quaternion])
        omega = observation[:, OBS.omega]
        sigma = np.arctan2(observation[:, OBS.sin_sigma], observation[:, OBS.cos_sigma])
        n = t.shape[0]
        if self.hold_midpoint:
            # The env holds the rates over dt: evaluate the law at the state predicted for
            # the middle of the hold interval (attitude by Eq. 12, body rate and gimbal
            # angles by the reference's increments), against the reference there.
            half = 0.5 * self.dt
            both = self._reference(np.concatenate([t, t + half]))
            ref0, ref = both[:n], both[n:]
            w_quat = np.concatenate([np.zeros((n, 1)), omega], axis=-1)
            q = q + (0.5 * half) * quaternion_product(q, w_quat)
            q /= np.linalg.norm(q, axis=-1, keepdims=True)
            omega = omega + ref[:, REF_OMEGA] - ref0[:, REF_OMEGA]
            sigma = sigma + ref[:, REF_SIGMA] - ref0[:, REF_SIGMA]
        else:
            ref = self._reference(t)
        h, c = self._cluster(sigma)
        tau = tracking_torque(
            q, omega, h, ref[:, REF_Q], ref[:, REF_OMEGA], ref[:, REF_OMEGA_DOT], self.spacecraft.inertia,
            self.k, self.k1,
        )  # fmt: skip
        if self.null_motion:
            rates = null_motion_rates(c, tau, sigma, ref[:, REF_SIGMA], self.k2)
        else:
            # Eq. (9)
            rates = pseudoinverse_rates(c, tau)
        return limit_gimbal_rates(rates, self.max_gimbal_rate)


class ReplanningReferencePolicy(ReferencePolicy):
    """The reference controller re-planning Eq. (8) from the measured state.

    :class:`ReferencePolicy` tracks one plan per episode and fails when reality
    departs from it, e.g. from an initial attitude far from the plan's start. This
    policy re-solves the open-loop problem for an env from its observation when the
    env's tracking error (angle between the observed attitude and the reference)
    exceeds ``error_threshold_deg``, or its observed singularity measure drops below
    ``measure_threshold``, or (with ``period``) every ``period`` s; never twice within
    ``min_interval`` s. While no trigger fires its actions are exactly
    :class:`ReferencePolicy`'s (same plan, same law, same arithmetic).

    A re-plan is the :class:`~baselines.open_loop.OpenLoopProblem` from the observed
    attitude (target frame) and gimbal angles to the target, ending with the gimbals
    at the current plan's final angles (where it comes to rest; wrapped to the
    nearest turn), over the current plan's remaining time but at least
    ``min_duration`` s. It is solved with ``optimize(..., initial=...)``: a warm
    start at the current plan's coefficients plus ``replan_starts`` random starts,
    on ``replan_steps`` RK4 steps. Plans are cached by their problem.

    Approximations. Eqs. (6)-(7) plan rest-to-rest gimbal motions, so a re-plan
    starts with zero gimbal rates and the commanded torque jumps when it is adopted
    (the env has no gimbal-acceleration limit). The total momentum of every re-plan
    is the one implied by the episode's first observation (Eq. 2: conserved without
    external torque, and exact for an episode starting at rest whatever the inertia),
    so the body rate a re-plan starts from is Eq. (5)'s for the model inertia. When
    that differs from the observed rate by more than ``max_rate_mismatch`` (rad/s)
    the model does not explain the state (e.g. the true inertia differs) and the
    re-plan waits: a plan from such a state asks for the model's rate, the law pumps
    momentum to reach it, the next re-plan asks for more (measured: with the true
    inertia 1.5 times the model's, the paper's slew then re-plans every 10 s and ends
    6.7 deg off; with the guard it re-plans at 147 s and 166 s and ends 0.05 deg off,
    the plain reference 0.73 deg). Near rest the mismatch vanishes and re-plans
    resume, which is where they correct a model error; the tracking law (Eq. 18)
    absorbs the rest. A re-plan that fails (no feasible start) keeps the current
    plan and counts in ``replan_failures``.

    Gains: the paper's (``k = 0.02``, ``k1 = 0.1``: attitude-error natural frequency
    ``sqrt(k / 2) = 0.1`` rad/s, damping 0.5) are the default. When the model is
    uncertain a GNC engineer would stiffen them: ``k = 0.08``, ``k1 = 0.4`` (0.2
    rad/s, critically damped) corrects an inertia error faster; measured on the
    paper's slew with the true inertia 1.5 (2) times the model's, this policy's final
    error drops from 0.05 deg (3.4 deg) to 3e-4 deg (4e-3 deg). Stiffer gains ask
    for more CMG momentum: without re-planning, from a 30 deg yaw offset the closed
    loop's min m falls from 0.54 (the paper's gains) to 0.24.

    Arguments beyond :class:`ReferencePolicy`'s (whose ``replan_starts``,
    ``replan_steps`` and ``seed`` the re-plans use too):

    ======================= ======= ==========================================================
    ``error_threshold_deg`` 0.5     re-plan when the tracking error exceeds this (deg); half
                                    the env's default success tolerance
    ``measure_threshold``   0.2     re-plan when the observed ``m`` drops below this (None: no)
    ``period``              None    also re-plan every ``period`` s (None: no schedule)
    ``min_interval``        10.0    s between two re-plans of one env
    ``min_duration``        20.0    s, the shortest re-planned maneuver
    ``max_rate_mismatch``   1e-3    rad/s; re-plan only while the model explains the observed
                                    body rate to this (None: always)
    ======================= ======= ==========================================================

    ``replans`` counts adopted re-plans, ``replan_wall_time_s`` the time spent solving,
    and ``events`` holds one ``(env, time_s, reason, adopted)`` per attempt, reason
    "error", "measure" or "period". Build it with :meth:`ReferencePolicy.for_config`
    (``ReplanningReferencePolicy.for_config(config, **arguments)``).
    """

    def __init__(
        self,
        spacecraft: Spacecraft,
        cluster: CMGCluster,
        dt: float,
        horizon: float,
        solution: OpenLoopSolution | None = None,
        null_motion: bool = True,
        error_threshold_deg: float = 0.5,
        measure_threshold: float | None = 0.2,
        period: float | None = None,
        min_interval: float = 10.0,
        min_duration: float = 20.0,
        max_rate_mismatch: float | None = 1e-3,
        **kwargs: Any,
    ) -> None:
        super().__init__(spacecraft, cluster, dt, horizon, solution, null_motion, **kwargs)
        if not error_threshold_deg > 0:
            raise ValueError(f"error_threshold_deg: must be > 0, got {error_threshold_deg}")
        if measure_threshold is not None and not 0 < measure_threshold < 1:
            raise ValueError(
                f"measure_threshold: must lie in (0, 1) or None, got {measure_threshold}"
            )
        if period is not None and not period > 0:
            raise ValueError(f"period: must be > 0 s or None, got {period}")
        if not min_interval >= 0:
            raise ValueError(f"min_interval: must be >= 0 s, got {min_interval}")
        if not min_duration > 0:
            raise ValueError(f"min_duration: must be > 0 s, got {min_duration}")
        if max_rate_mismatch is not None and not max_rate_mismatch > 0:
            raise ValueError(
                f"max_rate_mismatch: must be > 0 rad/s or None, got {max_rate_mismatch}"
            )
        self.error_threshold_deg = float(error_threshold_deg)
        self.measure_threshold = measure_threshold
        self.period = period
        self.min_interval = float(min_interval)
        self.min_duration = float(min_duration)
        self.max_rate_mismatch = max_rate_mismatch
        self._replans: dict[bytes, _Table | None] = {}
        self._last_replan = np.zeros(0)
        self._episode_momentum = np.zeros((0, 3))
        self.replans = 0
        self.replan_failures = 0
        self.replan_wall_time_s = 0.0
        self.events: list[tuple[int, float, str, bool]] = []

    def _update_references(self, observation: np.ndarray, episode_start: np.ndarray) -> None:
        """Start each new episode on its plan, then re-plan the envs whose trigger fires."""
        d = decode_observation(observation)
        t = d["time"]
        n = t.shape[0]
        starts = episode_start | (t <= 0.0)
        if len(self._env_tables) != n:
            self._env_tables = [None] * n
            self._env_start_time = np.zeros(n)
            self._last_replan = np.full(n, -np.inf)
            self._episode_momentum = np.zeros((n, 3))
        new = starts | np.array([table is None for table in self._env_tables])
        if self._fixed is None:
            self._episode_tables(d, starts)
        for i in np.flatnonzero(new):
            if self._fixed is not None:
                self._env_tables[i], self._env_start_time[i] = self._fixed, 0.0
            self._last_replan[i] = -np.inf
            q0 = physics.quaternion_conjugate(d["error_quaternion"][i])
            self._episode_momentum[i] = self._implied_momentum(
                q0 / np.linalg.norm(q0), d["omega"][i], d["gimbal_angles"][i]
            )
        q = physics.quaternion_conjugate(observation[:, OBS.error_quaternion])
        error = np.degrees(physics.attitude_error_angle(q, self._reference(t)[:, REF_Q]))
        since = t - self._last_replan
        reason = np.where(error > self.error_threshold_deg, "error", "")
        if self.measure_threshold is not None:
            low = (reason == "") & (d["singularity_measure"] < self.measure_threshold)
            reason = np.where(low, "measure", reason)
        if self.period is not None:
            reason = np.where((reason == "") & (since >= self.period), "period", reason)
        due = (reason != "") & (since >= self.min_interval)
        if self.max_rate_mismatch is not None and due.any():
            # Eq. (5) with the model inertia against the observed rate
            model = physics.body_rate_from_momentum(
                q,
                self._episode_momentum,
                self._cluster(d["gimbal_angles"])[0],
                self.spacecraft.inertia_inv,
            )
            due &= np.linalg.norm(model - d["omega"], axis=-1) <= self.max_rate_mismatch
        for i in np.flatnonzero(due):
            self._replan_env(int(i), d, str(reason[i]))

    def _replan_env(self, i: int, d: dict[str, np.ndarray], reason: str) -> None:
        """Re-plan env ``i`` from its observation; adopt the plan if one is found."""
        t = float(d["time"][i])
        self._last_replan[i] = t
        current = self._env_tables[i]
        sigma = d["gimbal_angles"][i]
        q0 = physics.quaternion_conjugate(d["error_quaternion"][i])
        q0 = q0 / np.linalg.norm(q0)
        if isinstance(current, _Table):
            plan = current.solution
            end = self._env_start_time[i] + plan.final_time
            sigma_end = plan.gimbal_angles(plan.final_time)
            warm = plan.coefficients if plan.problem.degree == 4 else None
        else:
            end, sigma_end, warm = t, current.row[REF_SIGMA], None
        problem = OpenLoopProblem(
            initial_attitude=q0,
            target_attitude=np.array([1.0, 0.0, 0.0, 0.0]),
            duration=max(end - t, self.min_duration),
            initial_gimbal_angles=sigma,
            total_momentum=self._episode_momentum[i],
            final_gimbal_angles=sigma + wrap_angle(sigma_end - sigma),
            spacecraft=self.spacecraft,
            cluster=self.cluster,
            steps=self.replan_steps,
        )
        key = np.round(
            np.concatenate(
                [q0, sigma, problem.total_momentum, problem.final_gimbal_angles, [problem.duration]]
            ),
            7,
        ).tobytes()
        if key not in self._replans:
            t0 = time.perf_counter()
            try:
                sol = optimize(
                    problem, starts=self.replan_starts, refine=1, seed=self.seed, initial=warm
                )
                self._replans[key] = _Table(sol, self.dt, self.steps)
            except RuntimeError:
                self._replans[key] = None
            self.replan_wall_time_s += time.perf_counter() - t0
        table = self._replans[key]
        self.events.append((i, t, reason, table is not None))
        if table is None:
            self.replan_failures += 1
            return
        self.replans += 1
        self._env_tables[i], self._env_start_time[i] = table, t

    def _reference(self, t: np.ndarray) -> np.ndarray:
        """Each env's rows from its own plan, one lookup per distinct (plan, start time)."""
        n = len(self._env_tables)
        tau = t.reshape(-1, n) - self._env_start_time
        out = np.empty((tau.shape[0], n, 14))
        groups: dict[tuple[int, float], list[int]] = {}
        for i, table in enumerate(self._env_tables):
            groups.setdefault((id(table), float(self._env_start_time[i])), []).append(i)
        for members in groups.values():
            cols = np.array(members)
            rows = self._env_tables[members[0]].lookup(tau[:, cols].reshape(-1))
            out[:, cols] = rows.reshape(tau.shape[0], cols.size, 14)
        return out.reshape(t.shape[0], -1)


class _RestAt:
    """Fallback reference: at rest at the target with the given gimbal angles."""

    def __init__(self, sigma: np.ndarray) -> None:
        self.row = np.concatenate([[1.0, 0.0, 0.0, 0.0], np.zeros(3), sigma, np.zeros(3)])

    def lookup(self, t: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.row, (t.shape[0], 14))
