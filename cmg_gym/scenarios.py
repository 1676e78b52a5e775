"""Named starting conditions for CMGSlew-v0.

A scenario draws an initial state and a target attitude from the env's
``np_random`` generator; the ``reset`` options (README, "Conventions and public contracts")
override any part of it. Each scenario is a batched sampler (:data:`BATCH_SAMPLERS`): the
envs being reset hand it one generator each, and it draws every env's episode in one
pass. Each env draws only from its own generator, in the same order as when it is
drawn alone, and the arithmetic is done row by row, so an env's episode does not depend
on which other envs are reset with it: the single env is the batch of one, and sub-env
``i`` of the batched env seeded ``seed + i`` draws the single env's episode for that seed,
bit for bit.

The arithmetic is portable: IEEE operations in a fixed order, the kernel's own sines
and cosines (:func:`cmg_gym.kernel.sincos`) and no LAPACK, BLAS or numpy
transcendental, whose results depend on the CPU (numpy's float64 ``sin`` uses SVML on
AVX-512 machines and libm elsewhere), so a seed gives the same episode on every machine.
The ``paper_yaw_offset`` rotation keeps libm's ``cos``/``sin`` (``math``), which it has
always used.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from cmg_gym import layout as L
from cmg_gym.kernel import sincos
from cmg_gym.params import ASTREX_INERTIA, CMGCluster, Maneuver


@dataclass(frozen=True)
class ScenarioSettings:
    """Settings of the random scenarios (angles in rad)."""

    max_yaw_offset: float = math.radians(40.0)
    random_max_angle: float = math.radians(150.0)
    random_min_measure: float = 0.4

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_yaw_offset <= math.pi:
            raise ValueError(f"max_yaw_offset: must lie in [0, 180] deg, got {self.max_yaw_offset}")
        if not 0.0 < self.random_max_angle <= math.pi:
            raise ValueError(
                f"random_max_angle: must lie in (0, 180] deg, got {self.random_max_angle}"
            )
        if not 0.0 <= self.random_min_measure < 1.0:
            raise ValueError(
                f"random_min_measure: must lie in [0, 1), got {self.random_min_measure}"
            )


@dataclass(frozen=True, eq=False)
class InitialCondition:
    """Where an episode starts: attitude, body rate, gimbal angles and the target."""

    quaternion: np.ndarray
    omega: np.ndarray
    gimbal_angles: np.ndarray
    target_quaternion: np.ndarray


def _states(k: int, q: np.ndarray, omega: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Packed states ``[q, omega, sigma]`` ``(k, 11)`` from rows or one shared row each."""
    x = np.empty((k, L.STATE_SIZE))
    x[:, L.Q], x[:, L.OMEGA], x[:, L.SIGMA] = q, omega, sigma
    return x


@functools.cache
def _paper_condition() -> InitialCondition:
    m = Maneuver.paper()
    return InitialCondition(
        quaternion=np.array(m.initial_attitude),
        omega=np.array(m.initial_omega),
        gimbal_angles=np.array(m.initial_gimbal_angles),
        target_quaternion=np.array(m.target_attitude),
    )


# -- batched samplers: (generators, settings, cluster) -> (x (k, 11), q_target (k, 4)) ------


def paper_states(
    rngs: Sequence[np.random.Generator], cfg: ScenarioSettings, cluster: CMGCluster
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`paper` for ``len(rngs)`` envs (nothing is drawn)."""
    base = _paper_condition()
    k = len(rngs)
    x = _states(k, base.quaternion, base.omega, base.gimbal_angles)
    return x, np.tile(base.target_quaternion, (k, 1))


def paper_yaw_offset_states(
    rngs: Sequence[np.random.Generator], cfg: ScenarioSettings, cluster: CMGCluster
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`paper_yaw_offset` for each generator of ``rngs``."""
    base = _paper_condition()
    k = len(rngs)
    # A 3-2-1 sequence starts with yaw about the inertial z axis: q(yaw0 + offset) =
    # q_z(offset) (x) q(yaw0), a product written out (elementwise, so row by row).
    half = np.array([0.5 * float(r.uniform(-cfg.max_yaw_offset, cfg.max_yaw_offset)) for r in rngs])
    c = np.array([math.cos(v) for v in half])  # libm, as this scenario always had
    s = np.array([math.sin(v) for v in half])
    p0, p1, p2, p3 = base.quaternion
    q = np.stack([c * p0 - s * p3, c * p1 - s * p2, c * p2 + s * p1, c * p3 + s * p0], axis=-1)
    x = _states(k, q, base.omega, base.gimbal_angles)
    return x, np.tile(base.target_quaternion, (k, 1))


@njit(cache=True, error_model="numpy")
def _unit_momentum_sum(s, c, cd, sd):
    """``h(sigma) / h`` (Eq. 3) from the gimbal angles' sines and cosines."""
    return (
        -cd * s[0] - c[1] + cd * s[2] + c[3],
        c[0] - cd * s[1] - c[2] + cd * s[3],
        sd * (s[0] + s[1] + s[2] + s[3]),
    )


@njit(cache=True, error_model="numpy")
def _pull_to_zero_momentum(candidates, cd, sd, min_measure, out):
    """Minimum-norm Newton steps from each row of ``candidates`` ``(k, 4)`` onto ``h = 0``
    (the algorithm of :func:`zero_momentum_gimbal_angles`); writes the wrapped angles of
    the accepted rows into ``out`` and returns which rows were accepted."""
    k = candidates.shape[0]
    accepted = np.zeros(k, dtype=np.bool_)
    s = np.empty(4)
    c = np.empty(4)
    sigma = np.empty(4)
    two_pi = 2.0 * math.pi
    for i in range(k):
        for j in range(4):
            sigma[j] = candidates[i, j]
        for step in range(31):  # 30 Newton steps, then the last residual
            for j in range(4):
                s[j], c[j] = sincos(sigma[j])
            rx, ry, rz = _unit_momentum_sum(s, c, cd, sd)
            norm = math.sqrt(rx * rx + ry * ry + rz * rz)
            # unit Jacobian Cn = C / h, rows x, y, z (as in the kernel) and A = Cn Cn^T
            ax = (-cd * c[0], s[1], cd * c[2], -s[3])
            ay = (-s[0], -cd * c[1], s[2], cd * c[3])
            az = (sd * c[0], sd * c[1], sd * c[2], sd * c[3])
            a00 = ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2] + ax[3] * ax[3]
            a11 = ay[0] * ay[0] + ay[1] * ay[1] + ay[2] * ay[2] + ay[3] * ay[3]
            a22 = az[0] * az[0] + az[1] * az[1] + az[2] * az[2] + az[3] * az[3]
            a01 = ax[0] * ay[0] + ax[1] * ay[1] + ax[2] * ay[2] + ax[3] * ay[3]
            a02 = ax[0] * az[0] + ax[1] * az[1] + ax[2] * az[2] + ax[3] * az[3]
            a12 = ay[0] * az[0] + ay[1] * az[1] + ay[2] * az[2] + ay[3] * az[3]
            # the adjugate of the symmetric A, and m = det(A) (the singularity measure)
            b00 = a11 * a22 - a12 * a12
            b01 = a02 * a12 - a01 * a22
            b02 = a01 * a12 - a11 * a02
            b11 = a00 * a22 - a02 * a02
            b12 = a01 * a02 - a00 * a12
            b22 = a00 * a11 - a01 * a01
            m = a00 * b00 + a01 * b01 + a02 * b02
            if step == 30 or norm < 1e-13:
                if norm <= 1e-12 and m >= min_measure:
                    accepted[i] = True
                    for j in range(4):
                        # Python's float % is numpy's mod (fmod, then the divisor's sign)
                        out[i, j] = (sigma[j] + math.pi) % two_pi - math.pi
                break
            # sigma -= Cn^T A^-1 r: A^-1 = adj(A) / m, written out (a 3x3 solve; LAPACK's
            # bits depend on the machine)
            y0 = (b00 * rx + b01 * ry + b02 * rz) / m
            y1 = (b01 * rx + b11 * ry + b12 * rz) / m
            y2 = (b02 * rx + b12 * ry + b22 * rz) / m
            for j in range(4):
                sigma[j] = sigma[j] - (ax[j] * y0 + ay[j] * y1 + az[j] * y2)
    return accepted


def _accepted_gimbal_angles(
    rngs: Sequence[np.random.Generator],
    first: np.ndarray,
    cluster: CMGCluster,
    min_measure: float,
    max_tries: int,
) -> np.ndarray:
    """The rejection sampler of :func:`zero_momentum_gimbal_angles` for every generator,
    from the first uniform draws ``first`` ``(k, 4)`` in [0, 1): each round pulls every
    pending env's candidate onto ``h = 0`` in one compiled pass, and the rejected ones draw
    their next candidate from their own generator."""
    cd, sd = math.cos(cluster.pyramid_angle), math.sin(cluster.pyramid_angle)
    k = len(rngs)
    out = np.empty((k, 4))
    pending = np.arange(k)
    # uniform(-pi, pi) is -pi + 2 pi u, u in [0, 1): the same bits as Generator.uniform
    candidates = -math.pi + (2.0 * math.pi) * first
    for _ in range(max_tries):
        rows = np.empty((len(pending), 4))
        accepted = _pull_to_zero_momentum(candidates, cd, sd, float(min_measure), rows)
        out[pending[accepted]] = rows[accepted]
        pending = pending[~accepted]
        if len(pending) == 0:
            return out
        u = np.empty((len(pending), 4))
        for row, i in enumerate(pending):
            rngs[i].random(out=u[row])
        candidates = -math.pi + (2.0 * math.pi) * u
    raise RuntimeError(
        f"no zero-momentum gimbal state with m >= {min_measure} found in {max_tries} tries"
    )


@njit(cache=True, error_model="numpy")
def _unit_quaternion(z0, z1, z2, z3):
    """Standard normal draws normalized to a unit quaternion, scalar part made >= 0."""
    g0, g1, g2, g3 = 0.0 + 1.0 * z0, 0.0 + 1.0 * z1, 0.0 + 1.0 * z2, 0.0 + 1.0 * z3  # normal(0, 1)
    norm = math.sqrt(((g0 * g0 + g1 * g1) + g2 * g2) + g3 * g3)
    sign = 1.0 if g0 / norm >= 0.0 else -1.0
    return sign * (g0 / norm), sign * (g1 / norm), sign * (g2 / norm), sign * (g3 / norm)


@njit(cache=True, error_model="numpy")
def _random_attitudes(z, u, max_angle, q, qt):
    """Initial attitudes ``q`` and targets ``qt`` ``(k, 4)`` of :func:`random_slew` from each
    env's standard normal draws ``z`` ``(k, 7)`` and uniform draw ``u`` ``(k,)`` in [0, 1)."""
    for i in range(z.shape[0]):
        q0, q1, q2, q3 = _unit_quaternion(z[i, 0], z[i, 1], z[i, 2], z[i, 3])
        a0, a1, a2 = 0.0 + 1.0 * z[i, 4], 0.0 + 1.0 * z[i, 5], 0.0 + 1.0 * z[i, 6]
        norm = math.sqrt((a0 * a0 + a1 * a1) + a2 * a2)
        s, c = sincos((0.0 + max_angle * u[i]) / 2.0)  # uniform(0, max_angle) / 2
        r1, r2, r3 = s * (a0 / norm), s * (a1 / norm), s * (a2 / norm)
        q[i, 0], q[i, 1], q[i, 2], q[i, 3] = q0, q1, q2, q3
        # q0 (x) rot, as physics.quaternion_multiply
        qt[i, 0] = q0 * c - q1 * r1 - q2 * r2 - q3 * r3
        qt[i, 1] = q0 * r1 + q1 * c + q2 * r3 - q3 * r2
        qt[i, 2] = q0 * r2 - q1 * r3 + q2 * c + q3 * r1
        qt[i, 3] = q0 * r3 + q1 * r2 - q2 * r1 + q3 * c


def random_slew_states(
    rngs: Sequence[np.random.Generator], cfg: ScenarioSettings, cluster: CMGCluster
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`random_slew` for each generator of ``rngs``."""
    k = len(rngs)
    z = np.empty((k, 7))
    u = np.empty((k, 5))
    for i, rng in enumerate(rngs):
        # the draws of random_slew in its order: normal(size=4), normal(size=3), then
        # uniform(0, max_angle) and the first uniform(-pi, pi, 4) (one call each: a
        # generator call costs about as much as the arithmetic of a reset)
        rng.standard_normal(out=z[i])
        rng.random(out=u[i])
    q, qt = np.empty((k, 4)), np.empty((k, 4))
    _random_attitudes(z, u[:, 0], cfg.random_max_angle, q, qt)
    sigma = _accepted_gimbal_angles(rngs, u[:, 1:], cluster, cfg.random_min_measure, 200)
    return _states(k, q, np.zeros(3), sigma), qt


def _momentum_capture(k: int, body_momentum: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gimbals at 0, at the paper's initial attitude, spinning so the body holds
    ``body_momentum`` (body axes, ASTREX inertia); the target is the start.

    There is no external torque, so at rest at the target the cluster must hold
    exactly ``body_momentum``: the feedback reaches the target only by moving the
    spin's momentum into the CMGs, along the axis the scenario picks. The sampler
    does not see the env's spacecraft: with another inertia the body rate is the
    same and its momentum differs.
    """
    q = _paper_condition().quaternion
    omega = np.linalg.solve(np.array(ASTREX_INERTIA), body_momentum)
    return _states(k, q, omega, np.zeros(4)), np.tile(q, (k, 1))


CAPTURE_MOMENTUM_X = 3.0
"""Momentum of ``"x_axis_capture"`` in wheel momenta h, along body +x: between the
elliptic singular state (2 cos(delta) = 1.93 for ASTREX) and the saturation
(2 (1 + cos(delta)) = 3.93) along x."""

CAPTURE_FRACTION_Z = 0.9
"""Momentum of ``"z_axis_saturation"`` as a fraction of the saturation 4 h sin(delta)
along the pyramid axis, body +z."""


def x_axis_capture_states(
    rngs: Sequence[np.random.Generator], cfg: ScenarioSettings, cluster: CMGCluster
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`x_axis_capture` for ``len(rngs)`` envs (nothing is drawn)."""
    h = np.array([CAPTURE_MOMENTUM_X * cluster.wheel_momentum, 0.0, 0.0])
    return _momentum_capture(len(rngs), h)


def z_axis_saturation_states(
    rngs: Sequence[np.random.Generator], cfg: ScenarioSettings, cluster: CMGCluster
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`z_axis_saturation` for ``len(rngs)`` envs (nothing is drawn)."""
    hz = CAPTURE_FRACTION_Z * 4.0 * cluster.wheel_momentum * math.sin(cluster.pyramid_angle)
    return _momentum_capture(len(rngs), np.array([0.0, 0.0, hz]))


BatchSampler = Callable[
    [Sequence[np.random.Generator], ScenarioSettings, CMGCluster], tuple[np.ndarray, np.ndarray]
]

BATCH_SAMPLERS: dict[str, BatchSampler] = {
    "paper": paper_states,
    "paper_yaw_offset": paper_yaw_offset_states,
    "random": random_slew_states,
    "x_axis_capture": x_axis_capture_states,
    "z_axis_saturation": z_axis_saturation_states,
}
"""Scenario name -> batched sampler: one generator per env in, the packed initial states
``(k, 11)`` and target quaternions ``(k, 4)`` out (quaternions not yet renormalized:
:func:`cmg_gym.config.normalize_quaternions` does that)."""


# -- one env: InitialCondition from a batch of one ---------------------------------------


def _one(sampler: BatchSampler, rng: np.random.Generator, cfg: ScenarioSettings,
         cluster: CMGCluster) -> InitialCondition:  # fmt: skip
    x, qt = sampler([rng], cfg, cluster)
    return InitialCondition(
        quaternion=x[0, L.Q], omega=x[0, L.OMEGA], gimbal_angles=x[0, L.SIGMA],
        target_quaternion=qt[0],
    )  # fmt: skip


def paper(rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster) -> InitialCondition:
    """The paper's slew, (0, -30, 0) deg -> (150, -30, 0) deg, gimbals at 0, at rest."""
    return _one(paper_states, rng, cfg, cluster)


def paper_yaw_offset(
    rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster
) -> InitialCondition:
    """The paper's slew from an initial yaw offset drawn uniformly in +-max_yaw_offset."""
    return _one(paper_yaw_offset_states, rng, cfg, cluster)


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed unit quaternion (normalized 4-D Gaussian), scalar part >= 0."""
    return np.array(_unit_quaternion(*rng.standard_normal(4)))


def zero_momentum_gimbal_angles(
    rng: np.random.Generator, cluster: CMGCluster, min_measure: float, max_tries: int = 200
) -> np.ndarray:
    """Random gimbal angles with zero CMG momentum and ``m >= min_measure``, wrapped to
    [-pi, pi).

    Zero CMG momentum keeps the spacecraft's total momentum zero when it starts at
    rest, as in the paper. A uniform draw in [-pi, pi)^4 is pulled onto ``h(sigma) = 0``
    by up to 30 minimum-norm Newton steps (until ``|h| / h < 1e-13``) and kept if it
    got there (``|h| / h <= 1e-12``) far enough from singular (``m >= min_measure``);
    otherwise the next draw is tried.
    """
    first = rng.random(4)
    return _accepted_gimbal_angles([rng], first[None, :], cluster, min_measure, max_tries)[0]


def random_slew(
    rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster
) -> InitialCondition:
    """Random initial attitude; target rotated from it about a random body axis by an angle
    uniform in (0, random_max_angle]; zero-momentum gimbal angles with m >= random_min_measure
    (:func:`zero_momentum_gimbal_angles`).

    The default 150 deg matches the paper's slew, which needs about 0.9 h of the
    cluster's ~3.9 h momentum envelope within the 150 s maneuver time.
    """
    return _one(random_slew_states, rng, cfg, cluster)


def x_axis_capture(
    rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster
) -> InitialCondition:
    """Capture a spin holding ``3 h`` along body +x, gimbals at 0; the target is the start.

    The closed-loop form of the classic pseudoinverse trap: stopping the body asks
    for CMG momentum rate along +x, which from zero gimbal angles the pseudoinverse
    produces with gimbals 1 and 3 alone, on the path ``(-a, 0, a, 0)``, toward the
    elliptic singular state ``(-90, 0, 90, 0)`` deg where ``|h| = 2 h cos(delta)``,
    short of the ``3 h`` to be stored. (The open-loop trap under a held torque is
    ``baselines.steering.constant_torque_run``.)
    """
    return _one(x_axis_capture_states, rng, cfg, cluster)


def z_axis_saturation(
    rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster
) -> InitialCondition:
    """Capture a spin holding 0.9 of the saturation ``4 h sin(delta)`` along the pyramid
    axis (body +z), gimbals at 0; the target is the start.

    At rest the cluster holds that momentum, e.g. with all gimbals at ``asin(0.9) =
    64`` deg; the capture's overshoot carries it toward the momentum saturation
    ``(90, 90, 90, 90)`` deg (``m = 0``), where no torque along z is available.
    """
    return _one(z_axis_saturation_states, rng, cfg, cluster)


Sampler = Callable[[np.random.Generator, ScenarioSettings, CMGCluster], InitialCondition]

SCENARIOS: dict[str, Sampler] = {
    "paper": paper,
    "paper_yaw_offset": paper_yaw_offset,
    "random": random_slew,
    "x_axis_capture": x_axis_capture,
    "z_axis_saturation": z_axis_saturation,
}
"""Scenario name -> sampler of one env's episode (the batch of one of
:data:`BATCH_SAMPLERS`). Names are part of the public API (``scenario=`` argument)."""


def get_scenario(name: str) -> Sampler:
    """The sampler of a named scenario, or a ``ValueError`` listing the known names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"scenario: unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}"
        ) from None
