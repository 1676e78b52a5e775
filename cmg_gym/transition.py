"""The step outcome: from the kernel's output to rewards, episode ends, success and ``info``.

Pure functions in the gymnax/brax manner, batched over leading axes: the kernel's
output ``y`` ``(..., 32)`` (one row per env, or a single row) and the step count in,
the outcome out. Both env shells (:class:`cmg_gym.env.CMGSlewEnv` and
:class:`cmg_gym.vector_env.CMGSlewVectorEnv`) call them, so the two envs cannot
disagree on a reward, an episode end, the success rule or an ``info`` key.

The rules (the env docstring's "Rewards" and "Episode End"):

* reward: the kernel's reward terms (``attitude``, ``singularity``, ``effort``,
  ``body_rate``) and, when ``terminate_on_singularity`` is set, a ``termination``
  term, ``-singularity_penalty`` on the step where ``m`` falls below it and 0 on
  every other step (the key is present on every step of such an env);
* terminated: ``m < terminate_on_singularity`` (never when it is ``None``);
* truncated: the step count reaches ``config.max_steps``;
* success (meaningful where the episode ended): final attitude error
  ``<= success_attitude_deg`` and ``|omega| <= success_rate``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from cmg_gym import layout as L
from cmg_gym.config import SlewConfig

_DEG = 180.0 / math.pi  # the constant of math.degrees and np.degrees (same bits)
_TERMS = tuple(enumerate(L.REWARD_TERM_NAMES, start=L.REWARD_TERMS.start))


class Outcome(NamedTuple):
    """One step's outcome, each of shape ``y.shape[:-1]`` (``()`` for a single row)."""

    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    reward_terms: dict[str, np.ndarray]


def outcome(config: SlewConfig, y: np.ndarray, steps: Any) -> Outcome:
    """Reward, termination, truncation and reward terms of kernel output ``y`` after
    ``steps`` steps of the episode (an int or an array over the leading axes)."""
    terms = {name: y[..., col] for col, name in _TERMS}
    reward = y[..., L.REWARD]
    threshold = config.terminate_on_singularity
    if threshold is None:
        terminated = np.zeros(y.shape[:-1], dtype=bool)
    else:
        terminated = y[..., L.MEASURE] < threshold
        penalty = np.where(terminated, -config.singularity_penalty, 0.0)[
            ()
        ]  # [()]: a scalar for one row
        terms["termination"] = penalty
        reward = reward + penalty
    truncated = np.asarray(steps) >= config.max_steps
    return Outcome(reward, terminated, truncated, terms)


def reset_terms(config: SlewConfig, y: np.ndarray) -> dict[str, np.ndarray]:
    """The reward terms reported at a reset: the kernel's terms of the initial state at
    zero action, and a zero ``termination`` term where that term exists."""
    terms = {name: y[..., col] for col, name in _TERMS}
    if config.terminate_on_singularity is not None:
        terms["termination"] = np.zeros(y.shape[:-1])[()]
    return terms


def is_success(config: SlewConfig, y: np.ndarray) -> np.ndarray:
    """The success rule at the state of ``y``: error within ``success_attitude_deg`` and
    ``|omega|`` within ``success_rate``."""
    w = y[..., L.OMEGA]
    rate = np.sqrt(w[..., 0] * w[..., 0] + w[..., 1] * w[..., 1] + w[..., 2] * w[..., 2])
    return (y[..., L.ERR_ANGLE] * _DEG <= config.success_attitude_deg) & (
        rate <= config.success_rate
    )


def info(y: np.ndarray, time: Any, reward_terms: dict[str, np.ndarray]) -> dict[str, Any]:
    """The ``info`` of kernel output ``y`` at ``time`` (s): views of ``y`` (a fresh
    array every step, which nothing writes again), batched like ``y``.

    Keys (README, "Conventions and public contracts"): ``time``, ``quaternion``,
    ``omega``, ``gimbal_angles``, ``gimbal_rates``, ``cmg_momentum``,
    ``total_momentum_inertial``, ``singularity_measure``, ``attitude_error_deg``,
    ``reward_terms``; the shells add ``is_success`` where an episode ends.
    """
    return {
        "time": time,
        "quaternion": y[..., L.Q],
        "omega": y[..., L.OMEGA],
        "gimbal_angles": y[..., L.SIGMA],
        "gimbal_rates": y[..., L.RATES],
        "cmg_momentum": y[..., L.CMG_H],
        "total_momentum_inertial": y[..., L.TOTAL_H],
        "singularity_measure": y[..., L.MEASURE],
        "attitude_error_deg": y[..., L.ERR_ANGLE] * _DEG,
        "reward_terms": reward_terms,
    }
