"""A residual agent at inference: a classical base policy plus a trained agent's bounded
correction, ``a = clip(a_base + scale * clip(a_rl, -1, 1), -1, 1)``.

Torch-free, so that residual agents load and act without the ``train`` extra; the
training side (the wrappers that make the env see corrected actions) is
:mod:`training.learning.residual`, which re-exports these names.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.policy import Policy
from cmg_gym.config import SlewConfig

DEFAULT_SCALE = 0.2
"""Largest correction, as a fraction of the action range."""


def check_scale(scale: float) -> float:
    """``scale`` as a float in (0, 2]; ``ValueError`` otherwise."""
    if not isinstance(scale, (int, float)) or not 0.0 < float(scale) <= 2.0:
        raise ValueError(f"residual scale: must be a number in (0, 2], got {scale!r}")
    return float(scale)


def make_base_policy(name: str, config: SlewConfig) -> Policy:
    """The classical policy ``name`` for ``config``: ``"reference"`` (the paper's controller
    with null motion) or any name of ``baselines.policies.POLICY_NAMES``."""
    if name == "reference":
        from baselines.reference import ReferencePolicy

        return ReferencePolicy.for_config(config, null_motion=True)
    from baselines.policies import POLICY_NAMES, make_policy

    if name not in POLICY_NAMES:
        raise ValueError(
            f"residual base policy: unknown {name!r}; known: {', '.join(POLICY_NAMES)}"
        )
    return make_policy(name, config)


def combine(a_base: np.ndarray, a_rl: np.ndarray, scale: float) -> np.ndarray:
    """``clip(a_base + scale * clip(a_rl, -1, 1), -1, 1)`` as float32."""
    a = np.asarray(a_base, dtype=np.float64) + scale * np.clip(a_rl, -1.0, 1.0)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


class ResidualPolicy:
    """``base`` plus a trained agent's correction, as one ``Policy`` (``predict``).

    ``agent`` is any ``Policy`` on the same (raw) observations, e.g. a trained agent with
    its observation normalization applied (:func:`training.agents.loading.load_policy`); its
    ``metadata`` and ``env_mismatch``, where it has them, are this policy's too.
    """

    def __init__(self, base: Policy, agent: Policy, scale: float) -> None:
        self.base, self.agent, self.scale = base, agent, check_scale(scale)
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
        return combine(a_base, a_rl, self.scale), state
