"""Named starting conditions for CMGSlew-v0.

A scenario draws an initial state and a target attitude from the env's
``np_random`` generator; the ``reset`` options (README, "Conventions and public contracts") override any
part of it. Each sampler only takes the generator and the scenario settings, so
the single env and each sub-env of the batched env draw identical episodes
from identical seeds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cmg_gym import physics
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


def _from_maneuver(m: Maneuver) -> InitialCondition:
    return InitialCondition(
        quaternion=np.array(m.initial_attitude),
        omega=np.array(m.initial_omega),
        gimbal_angles=np.array(m.initial_gimbal_angles),
        target_quaternion=np.array(m.target_attitude),
    )


@functools.cache
def _paper_condition() -> InitialCondition:
    return _from_maneuver(Maneuver.paper())


def paper(rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster) -> InitialCondition:
    """The paper's slew, (0, -30, 0) deg -> (150, -30, 0) deg, gimbals at 0, at rest."""
    # Cached: the batched env resets thousands of sub-envs at once. Arrays are never
    # written by the envs (they copy into their own state).
    return _paper_condition()


def paper_yaw_offset(
    rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster
) -> InitialCondition:
    """The paper's slew from an initial yaw offset drawn uniformly in +-max_yaw_offset."""
    offset = float(rng.uniform(-cfg.max_yaw_offset, cfg.max_yaw_offset))
    base = _paper_condition()
    # A 3-2-1 sequence starts with yaw about the inertial z axis: q(yaw0 + offset) =
    # q_z(offset) (x) q(yaw0). Written out because Maneuver.paper() costs ~50 us and the
    # batched env resets many sub-envs at once.
    rot = np.array([math.cos(offset / 2), 0.0, 0.0, math.sin(offset / 2)])
    return InitialCondition(
        quaternion=physics.quaternion_multiply(rot, base.quaternion),
        omega=base.omega,
        gimbal_angles=base.gimbal_angles,
        target_quaternion=base.target_quaternion,
    )


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed unit quaternion (normalized 4-D Gaussian), scalar part >= 0."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def zero_momentum_gimbal_angles(
    rng: np.random.Generator, cluster: CMGCluster, min_measure: float, max_tries: int = 200
) -> np.ndarray:
    """Random gimbal angles with zero CMG momentum and ``m >= min_measure``.

    Zero CMG momentum keeps the spacecraft's total momentum zero when it starts at
    rest, as in the paper. A uniform draw is pulled onto ``h(sigma) = 0`` by
    minimum-norm Newton steps and kept if it is far enough from singular.
    """
    delta = cluster.pyramid_angle
    for _ in range(max_tries):
        sigma = rng.uniform(-np.pi, np.pi, size=4)
        for _ in range(30):
            residual = physics.unit_momenta(sigma, delta).sum(axis=-1)
            if np.linalg.norm(residual) < 1e-13:
                break
            cn = physics.unit_jacobian(sigma, delta)
            sigma = sigma - cn.T @ np.linalg.solve(cn @ cn.T, residual)
        if np.linalg.norm(physics.unit_momenta(sigma, delta).sum(axis=-1)) > 1e-12:
            continue
        if physics.singularity_measure(sigma, delta) >= min_measure:
            return np.mod(sigma + np.pi, 2 * np.pi) - np.pi
    raise RuntimeError(
        f"no zero-momentum gimbal state with m >= {min_measure} found in {max_tries} tries"
    )


def random_slew(
    rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster
) -> InitialCondition:
    """Random initial attitude; target rotated from it about a random body axis by an angle
    uniform in (0, random_max_angle]; zero-momentum gimbal angles with m >= random_min_measure.

    The default 150 deg matches the paper's slew, which needs about 0.9 h of the
    cluster's ~3.9 h momentum envelope within the 150 s maneuver time.
    """
    q0 = random_quaternion(rng)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = float(rng.uniform(0.0, cfg.random_max_angle))
    rot = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
    qt = physics.quaternion_multiply(q0, rot)
    sigma0 = zero_momentum_gimbal_angles(rng, cluster, cfg.random_min_measure)
    return InitialCondition(
        quaternion=q0, omega=np.zeros(3), gimbal_angles=sigma0, target_quaternion=qt
    )


CAPTURE_MOMENTUM_X = 3.0
"""Momentum of ``"x_axis_capture"`` in wheel momenta h, along body +x: between the
elliptic singular state (2 cos(delta) = 1.93 for ASTREX) and the saturation
(2 (1 + cos(delta)) = 3.93) along x."""

CAPTURE_FRACTION_Z = 0.9
"""Momentum of ``"z_axis_saturation"`` as a fraction of the saturation 4 h sin(delta)
along the pyramid axis, body +z."""


def _momentum_capture(body_momentum: np.ndarray) -> InitialCondition:
    """Gimbals at 0, at the paper's initial attitude, spinning so the body holds
    ``body_momentum`` (body axes, ASTREX inertia); the target is the start.

    There is no external torque, so at rest at the target the cluster must hold
    exactly ``body_momentum``: the feedback reaches the target only by moving the
    spin's momentum into the CMGs, along the axis the scenario picks. The sampler
    does not see the env's spacecraft: with another inertia the body rate is the
    same and its momentum differs.
    """
    base = _paper_condition()
    return InitialCondition(
        quaternion=base.quaternion,
        omega=np.linalg.solve(np.array(ASTREX_INERTIA), body_momentum),
        gimbal_angles=np.zeros(4),
        target_quaternion=base.quaternion,
    )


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
    return _momentum_capture(np.array([CAPTURE_MOMENTUM_X * cluster.wheel_momentum, 0.0, 0.0]))


def z_axis_saturation(
    rng: np.random.Generator, cfg: ScenarioSettings, cluster: CMGCluster
) -> InitialCondition:
    """Capture a spin holding 0.9 of the saturation ``4 h sin(delta)`` along the pyramid
    axis (body +z), gimbals at 0; the target is the start.

    At rest the cluster holds that momentum, e.g. with all gimbals at ``asin(0.9) =
    64`` deg; the capture's overshoot carries it toward the momentum saturation
    ``(90, 90, 90, 90)`` deg (``m = 0``), where no torque along z is available.
    """
    hz = CAPTURE_FRACTION_Z * 4.0 * cluster.wheel_momentum * math.sin(cluster.pyramid_angle)
    return _momentum_capture(np.array([0.0, 0.0, hz]))


Sampler = Callable[[np.random.Generator, ScenarioSettings, CMGCluster], InitialCondition]

SCENARIOS: dict[str, Sampler] = {
    "paper": paper,
    "paper_yaw_offset": paper_yaw_offset,
    "random": random_slew,
    "x_axis_capture": x_axis_capture,
    "z_axis_saturation": z_axis_saturation,
}
"""Scenario name -> sampler. Names are part of the public API (``scenario=`` argument)."""


def get_scenario(name: str) -> Sampler:
    """The sampler of a named scenario, or a ``ValueError`` listing the known names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"scenario: unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}"
        ) from None
