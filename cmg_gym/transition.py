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

from cmg_gym import kernel_v1
from cmg_gym import layout as L
from cmg_gym.config import SlewConfig

_DEG = 180.0 / math.pi  # the constant of math.degrees and np.degrees (same bits)
_TERMS = tuple(enumerate(L.REWARD_TERM_NAMES, start=L.REWARD_TERMS.start))
_N0, _N1, _N2, _N3 = L.REWARD_TERM_NAMES  # (a literal dict of them is 3x cheaper than zip)
_NO_OBS = np.empty((0, L.OBS_SIZE), dtype=np.float32)


class Outcome(NamedTuple):
    """One step's outcome, each of shape ``y.shape[:-1]`` (``()`` for a single row)."""

    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    reward_terms: dict[str, np.ndarray]


def outcome(config: SlewConfig, y: np.ndarray, steps: Any) -> Outcome:
    """Reward, termination, truncation and reward terms of kernel output ``y`` ``(N, 32)``
    after ``steps`` ``(N,)`` steps of the episode; for one row ``y`` ``(32,)`` and an int
    ``steps``, the same as Python scalars."""
    threshold = config.terminate_on_singularity
    if y.ndim == 1:
        # One row (the single env, every step): Python scalars, much cheaper than views.
        v = y[L.REWARD_TERMS.start : L.REWARD + 1].tolist()
        terms: dict[str, Any] = {_N0: v[0], _N1: v[1], _N2: v[2], _N3: v[3]}
        reward: Any = v[4]
        terminated: Any = threshold is not None and bool(y[L.MEASURE] < threshold)
        if threshold is not None:
            terms["termination"] = -config.singularity_penalty if terminated else 0.0
            reward = reward + terms["termination"]
        # tuple.__new__: a NamedTuple's keyword-aware constructor costs a third of this
        return tuple.__new__(Outcome, (reward, terminated, steps >= config.max_steps, terms))
    terms = {name: y[:, col] for col, name in _TERMS}
    reward = y[:, L.REWARD]
    if threshold is None:
        terminated = _never(y.shape[:-1])
    else:
        terminated = y[:, L.MEASURE] < threshold
        penalty = np.where(terminated, -config.singularity_penalty, 0.0)
        terms["termination"] = penalty
        reward = reward + penalty
    return Outcome(reward, terminated, steps >= config.max_steps, terms)


_NEVER: dict[tuple[int, ...], np.ndarray] = {}


def _never(shape: tuple[int, ...]) -> np.ndarray:
    """A read-only all-False array of ``shape`` (cached: the single env asks every step)."""
    out = _NEVER.get(shape)
    if out is None:
        out = np.zeros(shape, dtype=bool)
        out.setflags(write=False)
        _NEVER[shape] = out
    return out


def reset_terms(
    config: SlewConfig, y: np.ndarray, sigma0: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The reward terms reported at a reset: the terms of the initial state at zero
    action (v1: with ``sigma0`` the initial gimbal angles ``(N, 4)``, so the gimbal
    offset is 0), and a zero ``termination`` term where that term exists."""
    if config.version == 1:
        zeros = np.zeros((y.shape[0], 4))
        sigma0 = y[:, L.SIGMA] if sigma0 is None else sigma0
        terms = v1_step(config, y, _NO_OBS, sigma0, zeros, zeros, 0)[1].reward_terms
    else:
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
    if y.ndim == 1:  # one row (the single env, every step): plain slices cost half
        return {
            "time": time,
            "quaternion": y[L.Q],
            "omega": y[L.OMEGA],
            "gimbal_angles": y[L.SIGMA],
            "gimbal_rates": y[L.RATES],
            "cmg_momentum": y[L.CMG_H],
            "total_momentum_inertial": y[L.TOTAL_H],
            "singularity_measure": y[L.MEASURE],
            "attitude_error_deg": y[L.ERR_ANGLE] * _DEG,
            "reward_terms": reward_terms,
        }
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


# -- CMGSlew-v1 -------------------------------------------------------------------

V1_TERM_NAMES = ("attitude", "body_rate", "singularity", "gimbal_return", "effort", "smoothness")
"""The v1 reward terms, each <= 0 (the env docstring gives their formulas)."""
_V1_NAMES = V1_TERM_NAMES
_V1_NAMES_TERMINATION = (*V1_TERM_NAMES, "termination")


def _log_scale(x: np.ndarray, scale: float, top: float) -> np.ndarray:
    """``log(1 + x / scale) / log(1 + top / scale)``: 0 at 0, 1 at ``top``, and a slope
    ``1 / (scale log(1 + top / scale))`` at 0, so small values stay resolved (a linear
    map to [0, 1] would put a 0.01 deg error at 6e-5)."""
    return np.log1p(x / scale) / math.log1p(top / scale)


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return np.mod(angle + math.pi, 2.0 * math.pi) - math.pi


def v1_step(
    config: Any,
    y: np.ndarray,
    obs0: np.ndarray,
    sigma0: np.ndarray,
    action: np.ndarray,
    previous_action: np.ndarray,
    steps: Any,
    y_seen: np.ndarray | None = None,
    single: bool = False,
    applied: np.ndarray | None = None,
) -> tuple[np.ndarray, Outcome, np.ndarray]:
    """``(observation, outcome, clipped action)`` of CMGSlew-v1 for kernel output ``y``
    ``(N, 32)`` in one compiled call (:func:`cmg_gym.kernel_v1.rows`): the same bits as
    :func:`v1_features`, :func:`v1_observation` and :func:`v1_outcome` with the action
    clipped to [-1, 1] (``tests/test_v1.py``).

    ``obs0``: the kernel's v0 observations ``(N, 18)`` float32 (ignored, and the
    observation left unset, if it has no rows: for the reward terms alone);
    ``sigma0``: the episodes' initial gimbal angles; ``action``: the step's rates
    ``(N, 4)``; ``previous_action``: the previous step's clipped action; ``steps``
    ``(N,)`` or an int; ``y_seen``: the measured rows the observation is made of, if
    they are not ``y``; ``single``: one row and an int ``steps``, the outcome as Python
    scalars (the single env's); ``applied``: an array ``(N, 4)`` to write the clipped
    action into (not ``previous_action``), else a new one.
    """
    n = y.shape[0]
    obs = np.empty((n if len(obs0) else 0, L.OBS_V1.size), dtype=np.float32)
    terms = np.empty((n, kernel_v1.V1_TERMS))
    reward = np.empty(n)
    if applied is None:
        applied = np.empty((n, 4))
    terminated = np.empty(n, dtype=bool)
    kernel_v1.rows(
        y, y if y_seen is None else y_seen, y_seen is not None, obs0,
        np.ascontiguousarray(sigma0), action, previous_action, config.v1_params, obs, terms,
        reward, applied, terminated,
    )  # fmt: skip
    return obs, v1_rows_outcome(config, terms, reward, terminated, steps, single), applied


def v1_rows_outcome(
    config: Any,
    terms: np.ndarray,
    reward: np.ndarray,
    terminated: np.ndarray,
    steps: Any,
    single: bool = False,
) -> Outcome:
    """The :class:`Outcome` of :mod:`cmg_gym.kernel_v1`'s ``terms`` ``(N, 7)``, ``reward``
    and ``terminated`` ``(N,)`` after ``steps`` ``(N,)`` (``single``: one row and an int,
    as Python scalars)."""
    names = _V1_NAMES if config.terminate_on_singularity is None else _V1_NAMES_TERMINATION
    if single:
        out = (float(reward[0]), bool(terminated[0]), steps >= config.max_steps,
               dict(zip(names, terms[0, : len(names)].tolist(), strict=True)))  # fmt: skip
        return tuple.__new__(Outcome, out)
    reward_terms = {name: terms[:, j] for j, name in enumerate(names)}
    return Outcome(reward, terminated, steps >= config.max_steps, reward_terms)


class V1Features(NamedTuple):
    """What the v1 observation and reward share, per env ``(N, ...)``."""

    error_log: np.ndarray
    """Error rotation vector direction times the log-scaled error angle ``(N, 3)``."""
    rate_log: np.ndarray
    """Body-rate direction times the log-scaled rate ``(N, 3)``."""
    gimbal_offset: np.ndarray
    """``wrap(sigma - sigma0)`` ``(N, 4)``, rad."""
    attitude_log: np.ndarray
    rate_log_norm: np.ndarray
    offset_log: np.ndarray
    offset_norm: np.ndarray
    """``abs(wrap(sigma - sigma0))`` ``(N,)``, rad."""


def v1_features(config: Any, y: np.ndarray, sigma0: np.ndarray) -> V1Features:
    """The v1 features of kernel output ``y`` ``(N, 32)`` for episodes that started with
    gimbal angles ``sigma0`` ``(N, 4)``."""
    theta = y[:, L.ERR_ANGLE]
    ev = y[:, L.ERR_Q][:, 1:]
    ev_norm = np.sqrt(np.sum(ev * ev, axis=1))
    att = _log_scale(theta, math.radians(config.attitude_scale_deg), math.pi)
    axis = np.divide(ev, ev_norm[:, None], out=np.zeros_like(ev), where=ev_norm[:, None] > 0)
    w = y[:, L.OMEGA]
    w_norm = np.minimum(np.sqrt(np.sum(w * w, axis=1)), config.omega_bound)
    rate = _log_scale(w_norm, config.body_rate_scale, config.omega_bound)
    w_axis = np.divide(w, np.sqrt(np.sum(w * w, axis=1))[:, None], out=np.zeros_like(w),
                       where=w_norm[:, None] > 0)  # fmt: skip
    offset = wrap_angle(y[:, L.SIGMA] - sigma0)
    off_norm = np.sqrt(np.sum(offset * offset, axis=1))
    off = _log_scale(off_norm, math.radians(config.gimbal_return_scale_deg), 2.0 * math.pi)
    return V1Features(axis * att[:, None], w_axis * rate[:, None], offset, att, rate, off, off_norm)


def v1_observation(
    config: Any, y: np.ndarray, obs0: np.ndarray, f: V1Features, previous_action: np.ndarray
) -> np.ndarray:
    """The v1 observation ``(N, 32)`` float32: the kernel's v0 observation ``obs0``, then
    the features (:data:`cmg_gym.layout.OBS_V1`)."""
    out = np.empty((y.shape[0], L.OBS_V1.size), dtype=np.float32)
    out[:, : L.OBS_SIZE] = obs0
    out[:, L.OBS_V1.error_log] = f.error_log
    out[:, L.OBS_V1.rate_log] = f.rate_log
    out[:, L.OBS_V1.gimbal_offset] = f.gimbal_offset / math.pi
    out[:, L.OBS_V1.previous_action] = previous_action
    # float32 rounding may carry |x| <= 1 entries a hair past the bounds
    np.clip(out[:, L.OBS_SIZE :], -1.0, 1.0, out=out[:, L.OBS_SIZE :])
    return out


def v1_outcome(
    config: Any,
    y: np.ndarray,
    f: V1Features,
    steps: Any,
    action: np.ndarray,
    previous_action: np.ndarray,
) -> Outcome:
    """The v1 reward terms (:data:`V1_TERM_NAMES`), termination and truncation of kernel
    output ``y`` ``(N, 32)``; ``action`` is the step's clipped action ``(N, 4)``."""
    m = y[:, L.MEASURE]
    da = action - previous_action
    terms = {
        # linear part: pulls from far away (a log alone is nearly flat above ~10 deg);
        # log part: keeps pulling all the way to zero error
        "attitude": -config.attitude_weight * 0.5 * (y[:, L.ERR_ANGLE] / math.pi + f.attitude_log),
        # Neither term is gated: gating the rest or the gimbal-return term on the error (or
        # the return on time) made arriving cost more than staying away, and PPO agents
        # stopped 9-15 deg short. Ungated, they price every second spent moving (their log
        # scales make a slow motion cost nearly as much as a fast one), so a slew pays to
        # be short and to end at rest with the gimbals home.
        "body_rate": -config.body_rate_weight * f.rate_log_norm,
        "singularity": -config.singularity_weight
        * config.singularity_threshold
        / (np.maximum(m, 0.0) + config.singularity_threshold),
        # half linear, as the attitude term: a log alone is flat far out (agents drifted to
        # 240 deg, where it no longer pulls)
        "gimbal_return": -config.gimbal_return_weight
        * 0.5
        * (f.offset_norm / (2.0 * math.pi) + f.offset_log),
        "effort": -config.effort_weight * np.mean(action * action, axis=1),
        "smoothness": -config.smoothness_weight * 0.25 * np.mean(da * da, axis=1),
    }
    reward = sum(terms.values())
    threshold = config.terminate_on_singularity
    if threshold is None:
        terminated = np.zeros(y.shape[0], dtype=bool)
    else:
        terminated = m < threshold
        penalty = np.where(terminated, -config.singularity_penalty, 0.0)
        terms["termination"] = penalty
        reward = reward + penalty
    truncated = np.asarray(steps) >= config.max_steps
    return Outcome(reward, terminated, truncated, terms)
