"""A residual agent at inference: a classical base policy plus a trained agent's bounded
correction, ``a = clip(a_base + scale * P(clip(a_rl, -1, 1)), -1, 1)``.

``P`` is the correction's projection (:data:`PROJECTIONS`): ``"none"``, the identity, or
``"null"``, onto the null space of the CMG Jacobian at the observed gimbal angles
(:func:`project`), so that the correction is gimbal motion that makes no torque, to first
order: learned null motion in the role of the paper's Eq. (19), on top of the base
policy's torque.

Torch-free, so that residual agents load and act without the ``train`` extra; the
training side (the wrappers that make the env see corrected actions) is
:mod:`training.learning.residual`, which re-exports these names.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.policy import Policy
from cmg_gym import physics
from cmg_gym.config import SlewConfig, decode_observation
from cmg_gym.params import CMGCluster

DEFAULT_SCALE = 0.2
"""Largest correction, as a fraction of the action range."""


def check_scale(scale: float) -> float:
    """``scale`` as a float in (0, 2]; ``ValueError`` otherwise."""
    if not isinstance(scale, (int, float)) or not 0.0 < float(scale) <= 2.0:
        raise ValueError(f"residual scale: must be a number in (0, 2], got {scale!r}")
    return float(scale)


PROJECTIONS = ("none", "null")
"""What a residual correction may do: anything in the action box (``"none"``), or only
move the gimbals along the null space of the CMG Jacobian (``"null"``)."""

NULL_FLOOR = 1e-6
"""Below this singularity measure ``m`` (``det(Cn Cn^T)`` of the unit-momentum Jacobian
``Cn = C / h``, the squared norm of its cofactor null vector) the cluster is singular to
the float32 precision of the observed angles and its null direction is not defined:
there the null-space correction is 0."""


def check_projection(projection: Any, where: str = "residual projection") -> str:
    """``projection`` if it is one of :data:`PROJECTIONS`; ``ValueError`` otherwise."""
    if not isinstance(projection, str) or projection not in PROJECTIONS:
        raise ValueError(f"{where}: expected one of {PROJECTIONS}, got {projection!r}")
    return projection


def project(
    a_rl: np.ndarray, observation: np.ndarray, projection: str, cluster: CMGCluster
) -> np.ndarray:
    """``clip(a_rl, -1, 1)`` and, for ``"null"``, its component along the null vector of
    the nominal cluster's Jacobian at the observed gimbal angles, ``(n . a) n / |n|^2``
    with ``C(sigma) n = 0`` (:func:`cmg_gym.physics.null_vector`): a torque-free gimbal
    motion to first order in the step, shrunk as a whole into [-1, 1]^4 where a component
    leaves it. ``(..., 4)`` as float64; the identity's result is ``a_rl`` clipped, as
    before projections existed."""
    a = np.clip(np.asarray(a_rl, dtype=np.float64), -1.0, 1.0)
    if projection == "none":
        return a
    check_projection(projection)
    sigma = decode_observation(observation)["gimbal_angles"]
    # the unit-momentum Jacobian: the direction does not depend on h, and its cofactor
    # vector's squared norm is m (Cauchy-Binet), a scale-free floor
    n = physics.null_vector(physics.unit_jacobian(sigma, cluster.pyramid_angle))
    nn = np.sum(n * n, axis=-1, keepdims=True)
    ok = nn > NULL_FLOOR
    coeff = np.where(ok, np.sum(n * a, axis=-1, keepdims=True) / np.where(ok, nn, 1.0), 0.0)
    p = coeff * n
    # |P a| <= |a| <= 2, so a component can leave the box; shrink the vector as a whole
    # rather than let combine's elementwise clip turn it out of the null space
    return p / np.maximum(1.0, np.max(np.abs(p), axis=-1, keepdims=True))


def make_base_policy(name: str, config: SlewConfig) -> Policy:
    """The classical policy ``name`` for ``config``: ``"reference"`` (the paper's controller
    with null motion) or any name in :mod:`baselines.registry`, those registered after
    import included."""
    if name == "reference":
        from baselines.reference import ReferencePolicy

        return ReferencePolicy.for_config(config, null_motion=True)
    from baselines.policies import make_policy
    from baselines.registry import policy_names, unknown_policy_reason

    # the live registry, not baselines.policies.POLICY_NAMES (its names at import): a
    # register_policy entry runs by name everywhere, a residual base included
    if name not in policy_names():
        raise ValueError(f"residual base policy: {unknown_policy_reason(name)}")
    return make_policy(name, config)


def combine(a_base: np.ndarray, a_rl: np.ndarray, scale: float) -> np.ndarray:
    """``clip(a_base + scale * clip(a_rl, -1, 1), -1, 1)`` as float32 (``a_rl`` projected
    first, :func:`project`, for a projection other than ``"none"``)."""
    a = np.asarray(a_base, dtype=np.float64) + scale * np.clip(a_rl, -1.0, 1.0)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


class ResidualPolicy:
    """``base`` plus a trained agent's correction, as one ``Policy`` (``predict``).

    ``agent`` is any ``Policy`` on the same (raw) observations, e.g. a trained agent with
    its observation normalization applied (:func:`training.agents.loading.load_policy`); its
    ``metadata`` and ``env_mismatch``, where it has them, are this policy's too.
    """

    def __init__(
        self,
        base: Policy,
        agent: Policy,
        scale: float,
        projection: str = "none",
        cluster: CMGCluster | None = None,
    ) -> None:
        self.base, self.agent, self.scale = base, agent, check_scale(scale)
        self.projection = check_projection(projection)
        if self.projection != "none" and not isinstance(cluster, CMGCluster):
            raise ValueError(f"residual projection {projection!r}: needs the env's CMGCluster")
        self.cluster = cluster
        self.metadata = getattr(agent, "metadata", None)
        self.env_mismatch = dict(getattr(agent, "env_mismatch", {}))

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        a_base, _ = self.base.predict(observation, episode_start=episode_start, deterministic=True)
        a_rl, state = self.agent.predict(
            observation, state=state, episode_start=episode_start, deterministic=deterministic
        )
        if self.projection != "none":
            a_rl = project(a_rl, observation, self.projection, self.cluster)
        return combine(a_base, a_rl, self.scale), state
