"""Classical controllers as policies: the paper's regulator with each steering law.

Every policy here acts from CMGSlew-v0 observations alone and has SB3's
``predict`` interface (:class:`baselines.policy.BatchedPolicy`), so
``stable_baselines3.common.evaluation.evaluate_policy``, :func:`baselines.evaluation.
evaluate` and ``cmg-gym evaluate`` take them as they take a trained agent.

``make_policy(name, config)`` builds one by name (:data:`POLICY_NAMES`, the names of
:mod:`baselines.registry`, which every command reads):

* ``"pinv"``, ``"sr"``, ``"gsr"``, ``"gradient"``, ``"sda"``: :class:`RegulatorPolicy`,
  the attitude feedback of Eq. (18) with a constant target and zero reference rate
  and acceleration, steered by that law of :mod:`baselines.steering`;
* ``"reference"``, ``"reference_no_null"``: the paper's controller,
  ``baselines.reference.ReferencePolicy`` (open-loop reference tracked by Eq. (18),
  with or without the null motion of Eq. (19));
* ``"pinv_fdi"``: the ``pinv`` regulator with stuck-gimbal detection and three-CMG
  steering after it (:class:`FaultTolerantRegulator`);
* ``"learned_plan"``, ``"learned_plan_polished"``: the reference's tracking of a plan
  predicted by a network (``baselines.learned_plan.LearnedPlanPolicy``), the second
  polished by SLSQP from the prediction;
* ``"reference_replan"``: the same, re-planning Eq. (8) from the measured state when
  the tracking error or ``m`` crosses a threshold
  (``baselines.reference.ReplanningReferencePolicy``);
* ``"gsr_tuned"``: the ``gsr`` regulator with the gains of a task-family level
  (``make_policy("gsr_tuned", config, family="disturbance", level=3.0)``;
  :data:`baselines.families.TUNED_GAINS`), the paper's gains without one.

The regulator needs no open-loop reference: in the target frame the body attitude
is ``conj(e)`` for the observed error quaternion ``e = conj(q) (x) q_target`` and
the target is the identity, and Eq. (18) only involves body-frame quantities.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from baselines.feedback import tracking_torque, wrap_angle
from baselines.policy import BatchedPolicy, Policy
from baselines.registry import build_policy, policy_names
from baselines.steering import SteeringLaw, get_steering_law, limit_gimbal_rates
from cmg_gym import physics
from cmg_gym.config import SlewConfig, decode_observation
from cmg_gym.params import CMGCluster

POLICY_NAMES = policy_names()
"""Names accepted by :func:`make_policy`, ``cmg-gym evaluate --policy``, ``compare`` and
``benchmark``: those of :mod:`baselines.registry`, in its order."""

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def gimbal_axes(pyramid_angle: float) -> np.ndarray:
    """Unit gimbal axes ``g_i`` of the Eq. (3) pyramid as rows, ``(4, 3)``.

    CMG i's momentum turns in the plane normal to ``g_i``: ``g_i . u_i(sigma) = 0``.
    """
    cd, sd = math.cos(pyramid_angle), math.sin(pyramid_angle)
    return np.array([[sd, 0.0, cd], [0.0, sd, cd], [-sd, 0.0, cd], [0.0, -sd, cd]])


def momentum_capacity(direction: np.ndarray, cluster: CMGCluster) -> np.ndarray:
    """Largest CMG momentum along unit ``direction`` ``(..., 3)``: ``h sum_i sqrt(1 - (d . g_i)^2)``.

    Each wheel's momentum component along ``d`` is at most the length of ``d``'s
    projection onto its gimbal plane; the sum is the momentum envelope's support
    function (``4 h sin(delta)`` along the pyramid axis z, ``2 h (1 + cos(delta))``
    along x or y).
    """
    dots = np.asarray(direction, dtype=np.float64) @ gimbal_axes(cluster.pyramid_angle).T
    return cluster.wheel_momentum * np.sqrt(np.clip(1.0 - dots**2, 0.0, None)).sum(axis=-1)


class RegulatorPolicy(BatchedPolicy):
    """Eq. (18) regulator to the episode's target, steered by one law of :mod:`baselines.steering`.

    With a constant target and zero reference rate and acceleration, Eq. (18) gives
    ``omega_dot = k e_v - k1 omega`` (``e_v`` the vector part of the error
    quaternion): the body rate settles toward ``(k / k1) e_v``. With the paper's
    gains (``k = 0.02``, ``k1 = 0.1``) that is 0.19 rad/s from 150 deg away: on the
    paper's slew about 3000 N m s (5.4 h) of body momentum, more than twice the
    cluster's capacity along that axis (2.4 h). So the rate is saturated: Eq. (18) is applied toward an
    intermediate target on the eigenaxis path to the real one, close enough that
    the commanded body momentum ``I (k / k1) e_v'`` stays within ``momentum_fraction``
    of the cluster's momentum capacity along it (:func:`momentum_capacity`). This is
    exactly a saturated commanded body rate (Wie & Lu 1995, rate-limited eigenaxis
    slews); near the target the intermediate target is the target and the law is
    the paper's. The budget counts only the momentum the slew itself needs; momentum
    the spacecraft already holds (the capture scenarios) is not subtracted.

    ``momentum_fraction = 0.35`` (default, our choice): on the paper's slew the
    cluster then peaks at 0.86 h (the open-loop plan: about 0.9 h), ``m`` stays above
    0.5 (the env's singularity-penalty threshold) and the error is within 1 deg after
    129 s, inside the paper's 150 s. Lower fractions keep ``m`` higher but slow the
    slews about the pyramid axis, whose capacity is only ``4 h sin(delta)``.
    ``None`` turns the saturation off (the plain paper regulator, which drives the
    cluster through singular states on that slew). ``steering_params`` are passed to
    the law (e.g. ``{"lambda0": 0.02}`` for ``"sr"``).
    """

    def __init__(
        self,
        config: SlewConfig,
        law: str | SteeringLaw,
        k: float = 0.02,
        k1: float = 0.1,
        momentum_fraction: float | None = 0.35,
        steering_params: dict[str, Any] | None = None,
    ) -> None:
        if not isinstance(config, SlewConfig):
            raise ValueError(f"config: expected a SlewConfig, got {type(config).__name__}")
        super().__init__(config.cluster.max_gimbal_rate)
        if not (k > 0 and k1 > 0):
            raise ValueError(f"gains: k and k1 must be > 0, got k={k}, k1={k1}")
        if momentum_fraction is not None and not momentum_fraction > 0:
            raise ValueError(f"momentum_fraction: must be > 0 or None, got {momentum_fraction}")
        self.config = config
        self.law = get_steering_law(law) if isinstance(law, str) else law
        self.name = law if isinstance(law, str) else getattr(law, "__name__", "custom")
        self.k, self.k1 = float(k), float(k1)
        self.momentum_fraction = momentum_fraction
        self.steering_params = dict(steering_params or {})

    def __repr__(self) -> str:
        return (
            f"RegulatorPolicy(law={self.name!r}, k={self.k}, k1={self.k1}, "
            f"momentum_fraction={self.momentum_fraction})"
        )

    def intermediate_error(self, error_quaternion: np.ndarray) -> np.ndarray:
        """The error quaternion toward the intermediate target, ``(N, 4)``: same axis, the
        angle reduced until the commanded body momentum fits the budget."""
        e = np.asarray(error_quaternion, dtype=np.float64)
        if self.momentum_fraction is None:
            return e
        ev = e[:, 1:]
        inertia = self.config.spacecraft.inertia
        demand = (self.k / self.k1) * ev @ inertia.T
        size = np.linalg.norm(demand, axis=-1)
        unit = np.divide(demand, size[:, None], out=np.zeros_like(demand), where=size[:, None] > 0)
        budget = self.momentum_fraction * momentum_capacity(unit, self.config.cluster)
        scale = np.divide(budget, size, out=np.ones_like(size), where=size > budget)
        ev = ev * scale[:, None]
        return np.concatenate([np.sqrt(1.0 - np.sum(ev**2, -1, keepdims=True)), ev], axis=-1)

    def torque(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(tau, obs)``: the Eq. (18) regulator's commanded CMG momentum rate ``(N, 3)``
        (N m) toward the intermediate target, and the decoded observations."""
        obs = decode_observation(observation)
        e = obs["error_quaternion"] / np.linalg.norm(obs["error_quaternion"], axis=-1)[:, None]
        sigma, omega = obs["gimbal_angles"], obs["omega"]
        # Target frame: the body is at conj(e), the target at the identity; the
        # intermediate target sits at conj(e) (x) e' on the way.
        q_body = physics.quaternion_conjugate(e)
        q_ref = physics.quaternion_multiply(q_body, self.intermediate_error(e))
        zero = np.zeros_like(omega)
        tau = tracking_torque(
            q_body,
            omega,
            physics.cmg_momentum(sigma, self.config.cluster),
            q_ref,
            zero,
            zero,
            self.config.spacecraft.inertia,
            k=self.k,
            k1=self.k1,
        )  # Eq. (18)
        return tau, obs

    def act(self, observation: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        tau, obs = self.torque(observation)
        law = self.law(obs["gimbal_angles"], tau, self.config.cluster, time=obs["time"],
                       **self.steering_params)  # fmt: skip
        return law.gimbal_rates


class FaultTolerantRegulator(RegulatorPolicy):
    """The Eq. (18) regulator with fault detection and isolation of a stuck gimbal.

    Detection from observations alone: a gimbal whose commanded rate was at least
    ``detect_rate`` (rad/s) over ``detect_steps`` consecutive intervals while its observed
    angle changed by less than ``detect_angle`` (rad) each time is declared stuck, for the
    rest of the episode. Isolation: the torque is then steered by the other three CMGs
    alone, ``sigma_dot_j = C_j^-1 tau`` with ``C_j`` the 3x3 Jacobian without the stuck
    column (three CMGs have no null space), least squares where ``C_j`` is singular, and
    the usual rate limit; before any fault, the pseudoinverse (Eq. 9). It needs the
    previous step's observation, so it keeps one per env (reset by ``episode_start``).
    """

    def __init__(
        self,
        config: SlewConfig,
        detect_rate: float = 1e-3,
        detect_angle: float = 1e-5,
        detect_steps: int = 2,
        **kwargs: Any,
    ) -> None:
        super().__init__(config, "pinv", **kwargs)
        self.name = "pinv_fdi"
        self.detect_rate, self.detect_angle = float(detect_rate), float(detect_angle)
        self.detect_steps = int(detect_steps)
        self._sigma: np.ndarray | None = None
        self._rates = np.zeros((0, 4))
        self._count = np.zeros((0, 4), dtype=np.int64)
        self.stuck = np.zeros((0,), dtype=np.int64)
        """Per env: the gimbal declared stuck, or -1."""

    def act(self, observation: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        tau, obs = self.torque(observation)
        sigma = obs["gimbal_angles"]
        n = sigma.shape[0]
        if self._sigma is None or self._sigma.shape[0] != n:
            self._sigma, self._rates = sigma.copy(), np.zeros((n, 4))
            self._count, self.stuck = np.zeros((n, 4), dtype=np.int64), np.full(n, -1)
        fresh = episode_start | (obs["time"] <= 0.0)
        moved = np.abs(wrap_angle(sigma - self._sigma))
        suspicious = (np.abs(self._rates) >= self.detect_rate) & (moved < self.detect_angle)
        self._count = np.where(suspicious, self._count + 1, 0)
        self._count[fresh] = 0
        self.stuck[fresh] = -1
        newly = (self.stuck < 0) & (self._count >= self.detect_steps).any(axis=1)
        self.stuck[newly] = np.argmax(self._count[newly] >= self.detect_steps, axis=1)
        rates = self.law(sigma, tau, self.config.cluster, time=obs["time"]).gimbal_rates
        faulty = np.flatnonzero(self.stuck >= 0)
        # the Jacobian only where a gimbal is stuck (before any fault the law steers alone)
        c = physics.cmg_jacobian(sigma[faulty], self.config.cluster) if faulty.size else None
        for row, i in enumerate(faulty):
            j = self.stuck[i]
            keep = [k for k in range(4) if k != j]
            r = np.zeros(4)
            r[keep] = np.linalg.lstsq(c[row][:, keep], tau[i], rcond=None)[0]
            rates[i] = limit_gimbal_rates(r, self.max_gimbal_rate)
        self._sigma, self._rates = sigma.copy(), rates.copy()
        return rates


class ConstantTorquePolicy(BatchedPolicy):
    """Open loop: hold one CMG momentum-rate command ``torque`` (N m, body axes) and steer
    it with a law; the env form of :func:`baselines.steering.constant_torque_run`.

    Not a controller (it ignores the attitude): it runs the classic steering-law
    benchmarks through the env's kernel, e.g. ``torque = (100, 0, 0)`` from zero
    gimbal angles for the elliptic-singularity trap. Use a short ``dt`` (0.1 s):
    with a 0.5 s hold the pseudoinverse's near-singular rates jump the gimbals by up
    to 1 rad per step.
    """

    def __init__(
        self,
        config: SlewConfig,
        law: str | SteeringLaw,
        torque: np.ndarray,
        steering_params: dict[str, Any] | None = None,
    ) -> None:
        if not isinstance(config, SlewConfig):
            raise ValueError(f"config: expected a SlewConfig, got {type(config).__name__}")
        super().__init__(config.cluster.max_gimbal_rate)
        torque = np.asarray(torque, dtype=np.float64)
        if torque.shape != (3,) or not np.all(np.isfinite(torque)):
            raise ValueError(f"torque: expected a finite (3,) vector, got {torque!r}")
        self.config = config
        self.law = get_steering_law(law) if isinstance(law, str) else law
        self.name = law if isinstance(law, str) else getattr(law, "__name__", "custom")
        self.torque = torque
        self.steering_params = dict(steering_params or {})

    def act(self, observation: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        obs = decode_observation(observation)
        sigma = obs["gimbal_angles"]
        tau = np.broadcast_to(self.torque, (sigma.shape[0], 3))
        law = self.law(sigma, tau, self.config.cluster, time=obs["time"], **self.steering_params)
        return law.gimbal_rates


def make_policy(
    name: str,
    config: SlewConfig,
    *,
    family: Any = None,
    level: float | None = None,
    **kwargs: Any,
) -> Policy:
    """The classical policy ``name`` (one of :data:`POLICY_NAMES`) for the env ``config``.

    With ``family`` (a name of :data:`baselines.families.FAMILIES` or a ``Family``) and
    ``level`` (a value of its difficulty, e.g. ``family="disturbance", level=3.0``), the
    policy as the benchmark builds it for that level: ``gsr_tuned`` with that level's
    gains (:data:`baselines.families.TUNED_GAINS`), the reference controller with a plan
    for an ``agile`` level's maneuver time. Without them, ``gsr_tuned`` has the paper's
    gains (it is then ``gsr``). ``kwargs`` go to :class:`RegulatorPolicy` for the
    steering-law names and to ``ReferencePolicy.for_config`` for the reference names
    (:mod:`baselines.registry` says how each name is built).
    """
    return build_policy(name, config, family, level, **kwargs)
