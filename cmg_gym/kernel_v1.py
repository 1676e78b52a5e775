"""CMGSlew-v1's features, observation and outcome, compiled over the kernel's output rows.

:func:`rows` is the compiled form of :func:`cmg_gym.transition.v1_features`,
:func:`~cmg_gym.transition.v1_observation` and :func:`~cmg_gym.transition.v1_outcome`
(the numpy reference it is tested against, bit for bit): one call instead of some forty
numpy calls on rows of four, which cost eight times the physics step at one env.
:func:`step` runs the kernel's step and these rows block by block in one call, for the
nominal envs (with task features the observation is made of the measured rows, which
the numpy sensing step produces in between: there :func:`rows` runs after it).

The arithmetic is the reference's, operation for operation and in the same order (numpy
sums along a row from its first entry, ``(a0 + a1) + a2``; ``mean`` is that sum divided
by the count; ``mod`` is ``fmod`` and the divisor's sign), so the bits are the same.
``log1p`` is libm's, as numpy's on this project's machines; numpy takes SVML's on
AVX-512 machines, where the compiled path keeps libm's, and so the recorded digests.

The parameters are one float vector (:data:`cmg_gym.layout.V1_PARAM_SIZE` entries, built
by :class:`cmg_gym.config.SlewConfigV1` as ``v1_params``), computed in Python as the
reference computes them (``math.radians``, ``math.log1p``, the weights' signs).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from cmg_gym.kernel import (
    BLOCK,
    NO_RATES,
    PARALLEL_MIN_BATCH,
    KernelModel,
    VariantChooser,
    compiled_variant,
    nonfinite_action_error,
    step_block,
)
from cmg_gym.layout import (
    ERR_ANGLE,
    ERR_Q,
    MEASURE,
    OBS_SIZE,
    OBS_V1,
    OMEGA,
    OUT_SIZE,
    SIGMA,
    V1_ATT_DEN,
    V1_ATT_SCALE,
    V1_C_ATT,
    V1_C_EFFORT,
    V1_C_RATE,
    V1_C_RETURN,
    V1_C_SING,
    V1_C_SMOOTH,
    V1_M_S,
    V1_OMEGA_BOUND,
    V1_PENALTY,
    V1_RATE_DEN,
    V1_RATE_SCALE,
    V1_RET_DEN,
    V1_RET_SCALE,
    V1_THRESHOLD,
)

V1_TERMS = 7
"""Columns of :func:`rows`' ``terms``: the six v1 terms in
:data:`cmg_gym.transition.V1_TERM_NAMES`'s order, then ``termination`` (0 without
``terminate_on_singularity``)."""

_E1, _W0, _S0, _ANGLE, _M = ERR_Q.start + 1, OMEGA.start, SIGMA.start, ERR_ANGLE, MEASURE
_O_ERR, _O_RATE = OBS_V1.error_log.start, OBS_V1.rate_log.start
_O_OFF, _O_PREV = OBS_V1.gimbal_offset.start, OBS_V1.previous_action.start
_TWO_PI = 2.0 * math.pi


@njit(inline="always", cache=True, error_model="numpy")
def _clip1(v):
    """``np.clip(v, -1, 1)`` (NaN stays NaN)."""
    return -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)


@njit(inline="always", cache=True, error_model="numpy")
def _wrap(d):
    """``np.mod(d + pi, 2 pi) - pi``, to the bit: numpy's mod is ``fmod`` (exact), then the
    divisor added to a negative remainder, and +0 for a zero one. Within one turn either
    side that is ``x``, ``x - 2 pi`` (exact, by Sterbenz's lemma) or ``x + 2 pi``, which
    spares the ``fmod`` call; further out Python's ``%`` (the same rule)."""
    x = d + math.pi
    if 0.0 < x < _TWO_PI:
        r = x
    elif _TWO_PI <= x < 2.0 * _TWO_PI:
        r = x - _TWO_PI
    elif -_TWO_PI < x < 0.0:
        r = x + _TWO_PI
    else:
        r = x % _TWO_PI
    return (r if r != 0.0 else 0.0) - math.pi


@njit(inline="always", cache=True, error_model="numpy")
def _features(y, i, sigma0, p, error_log, rate_log, offset):
    """``v1_features`` of row ``i`` of ``y``: fills the direction features and the offset,
    returns ``(theta, attitude_log, rate_log_norm, offset_log, offset_norm)``."""
    theta = y[i, _ANGLE]
    e1, e2, e3 = y[i, _E1], y[i, _E1 + 1], y[i, _E1 + 2]
    ev_norm = math.sqrt((e1 * e1 + e2 * e2) + e3 * e3)
    att = math.log1p(theta / p[V1_ATT_SCALE]) / p[V1_ATT_DEN]
    # np.divide(..., where=norm > 0) leaves 0 elsewhere (NaN norms included)
    big = ev_norm > 0.0
    error_log[0] = (e1 / ev_norm if big else 0.0) * att
    error_log[1] = (e2 / ev_norm if big else 0.0) * att
    error_log[2] = (e3 / ev_norm if big else 0.0) * att
    w1, w2, w3 = y[i, _W0], y[i, _W0 + 1], y[i, _W0 + 2]
    w_len = math.sqrt((w1 * w1 + w2 * w2) + w3 * w3)
    bound = p[V1_OMEGA_BOUND]
    w_norm = bound if w_len > bound else w_len  # np.minimum (NaN stays NaN)
    rate = math.log1p(w_norm / p[V1_RATE_SCALE]) / p[V1_RATE_DEN]
    moving = w_norm > 0.0
    rate_log[0] = (w1 / w_len if moving else 0.0) * rate
    rate_log[1] = (w2 / w_len if moving else 0.0) * rate
    rate_log[2] = (w3 / w_len if moving else 0.0) * rate
    for k in range(4):
        offset[k] = _wrap(y[i, _S0 + k] - sigma0[i, k])
    o = offset
    off_norm = math.sqrt(((o[0] * o[0] + o[1] * o[1]) + o[2] * o[2]) + o[3] * o[3])
    off = math.log1p(off_norm / p[V1_RET_SCALE]) / p[V1_RET_DEN]
    return theta, att, rate, off, off_norm


@njit(cache=True, error_model="numpy")
def _block(lo, hi, y, y_seen, sensed, obs0, sigma0, action, previous, p, obs, terms, reward,
           applied, terminated):  # fmt: skip
    """Rows ``lo:hi`` of :func:`rows`."""
    threshold = p[V1_THRESHOLD]
    has_threshold = not math.isnan(threshold)
    error_log, rate_log, offset = np.empty(3), np.empty(3), np.empty(4)
    for i in range(lo, hi):
        for k in range(4):
            a = action[i, k]
            applied[i, k] = -1.0 if a < -1.0 else (1.0 if a > 1.0 else np.float64(a))
        theta, att, rate, off, off_norm = _features(y, i, sigma0, p, error_log, rate_log, offset)
        m = y[i, _M]
        a0, a1, a2, a3 = applied[i, 0], applied[i, 1], applied[i, 2], applied[i, 3]
        d0, d1, d2, d3 = (a0 - previous[i, 0], a1 - previous[i, 1],
                          a2 - previous[i, 2], a3 - previous[i, 3])  # fmt: skip
        t_att = p[V1_C_ATT] * (theta / math.pi + att)
        t_rate = p[V1_C_RATE] * rate
        m_pos = m if (m >= 0.0 or math.isnan(m)) else 0.0  # np.maximum(m, 0)
        t_sing = p[V1_C_SING] / (m_pos + p[V1_M_S])
        t_ret = p[V1_C_RETURN] * (off_norm / _TWO_PI + off)
        t_eff = p[V1_C_EFFORT] * ((((a0 * a0 + a1 * a1) + a2 * a2) + a3 * a3) / 4.0)
        t_smooth = p[V1_C_SMOOTH] * ((((d0 * d0 + d1 * d1) + d2 * d2) + d3 * d3) / 4.0)
        # sum(terms.values()): from 0, in the terms' order
        r = (((((0.0 + t_att) + t_rate) + t_sing) + t_ret) + t_eff) + t_smooth
        penalty = 0.0
        terminated[i] = False
        if has_threshold:
            terminated[i] = m < threshold
            penalty = p[V1_PENALTY] if terminated[i] else 0.0
            r = r + penalty
        terms[i, 0], terms[i, 1], terms[i, 2] = t_att, t_rate, t_sing
        terms[i, 3], terms[i, 4], terms[i, 5], terms[i, 6] = t_ret, t_eff, t_smooth, penalty
        reward[i] = r
        if obs.shape[0] == 0:  # the reward terms alone
            continue
        if sensed:
            _features(y_seen, i, sigma0, p, error_log, rate_log, offset)
        for k in range(OBS_SIZE):
            obs[i, k] = obs0[i, k]
        for k in range(3):
            obs[i, _O_ERR + k] = _clip1(np.float32(error_log[k]))
            obs[i, _O_RATE + k] = _clip1(np.float32(rate_log[k]))
        for k in range(4):
            obs[i, _O_OFF + k] = _clip1(np.float32(offset[k] / math.pi))
            obs[i, _O_PREV + k] = _clip1(np.float32(applied[i, k]))


def _rows_impl(y, y_seen, sensed, obs0, sigma0, action, previous, p, obs, terms, reward,
               applied, terminated):  # fmt: skip
    n = y.shape[0]
    for b in prange((n + BLOCK - 1) // BLOCK):
        lo = b * BLOCK
        _block(lo, min(n, lo + BLOCK), y, y_seen, sensed, obs0, sigma0, action, previous, p,
               obs, terms, reward, applied, terminated)  # fmt: skip


_chooser = VariantChooser(
    compiled_variant(_rows_impl, parallel=False), compiled_variant(_rows_impl, parallel=True)
)


def rows(
    y: np.ndarray,
    y_seen: np.ndarray,
    sensed: bool,
    obs0: np.ndarray,
    sigma0: np.ndarray,
    action: np.ndarray,
    previous: np.ndarray,
    p: np.ndarray,
    obs: np.ndarray,
    terms: np.ndarray,
    reward: np.ndarray,
    applied: np.ndarray,
    terminated: np.ndarray,
) -> None:
    """CMGSlew-v1 for every row of the kernel output ``y`` ``(N, 32)`` (the truth).

    ``y_seen``: the measured rows the observation is made of (read only if ``sensed``;
    else ``y`` is), ``obs0`` ``(N, 18)`` float32 the kernel's (measured) v0 observation,
    ``sigma0`` ``(N, 4)`` the episodes' initial gimbal angles, ``action`` ``(N, 4)`` the
    step's rates (float32 or float64, clipped here to [-1, 1]), ``previous`` ``(N, 4)``
    the previous step's clipped action. Writes the v1 observation ``obs`` ``(N, 32)``
    float32 (unless it has no rows: the reward terms alone), the reward terms ``terms``
    ``(N, 7)`` (:data:`V1_TERMS`), ``reward`` ``(N,)``, the clipped action ``applied``
    ``(N, 4)`` float64 and the terminated flags ``terminated`` ``(N,)``. Rows are
    independent; from :data:`cmg_gym.kernel.PARALLEL_MIN_BATCH` rows the work may be
    threaded over blocks as the kernel's (:class:`cmg_gym.kernel.VariantChooser`), with
    the same bits.
    """
    args = (y, y_seen, sensed, obs0, sigma0, action, previous, p, obs, terms, reward,
            applied, terminated)  # fmt: skip
    n = y.shape[0]
    _chooser.serial(*args) if n < PARALLEL_MIN_BATCH else _chooser.run(n, args)


def _step_impl(x, actions, q_target, time, torque, substeps, phys, params, axes, gim, grate,
               x_out, y, obs0, sigma0, previous, p, obs, terms, reward, applied,
               terminated):  # fmt: skip
    n = x.shape[0]
    nonfinite = 0
    for b in prange((n + BLOCK - 1) // BLOCK):
        lo = b * BLOCK
        hi = min(n, lo + BLOCK)
        nonfinite += step_block(lo, hi, x, actions, q_target, time, torque, substeps, phys,
                                params, axes, gim, grate, x_out, y, obs0)  # fmt: skip
        _block(lo, hi, y, y, False, obs0, sigma0, actions, previous, p, obs, terms, reward,
               applied, terminated)  # fmt: skip
    return nonfinite


_step_chooser = VariantChooser(
    compiled_variant(_step_impl, parallel=False), compiled_variant(_step_impl, parallel=True)
)


def step(
    x: np.ndarray,
    actions: np.ndarray,
    q_target: np.ndarray,
    time: np.ndarray,
    model: KernelModel,
    torque: np.ndarray,
    sigma0: np.ndarray,
    previous: np.ndarray,
    p: np.ndarray,
    out: np.ndarray,
    applied: np.ndarray,
    work: tuple[np.ndarray, ...] | None = None,
    gimbal_rates: np.ndarray = NO_RATES,
) -> tuple[np.ndarray, ...]:
    """:func:`cmg_gym.kernel.step_checked` and :func:`rows` in one compiled call, block by
    block (envs whose observation is the truth's: no sensing): the same bits as the two
    calls, one dispatch and one pass over the rows fewer.

    The arguments are those of the two (``out``: the new states; ``applied``: the clipped
    actions, written; neither may be an input); ``work``: arrays to reuse for the v0
    observation ``(N, 18)`` float32, ``terms``, ``reward`` and ``terminated`` (for a caller
    that hands none of them out), else new ones; ``gimbal_rates``: with gimbal dynamics in
    ``model``, the actual rates ``(N, 4)`` (:func:`cmg_gym.kernel.step`). Returns ``(y, obs, terms, reward,
    terminated)``; ``ValueError`` on a NaN/inf action (``x`` and ``previous`` untouched).
    """
    n = x.shape[0]
    y = np.empty((n, OUT_SIZE))
    obs = np.empty((n, OBS_V1.size), dtype=np.float32)
    if work is None:
        work = (np.empty((n, OBS_SIZE), dtype=np.float32), np.empty((n, V1_TERMS)),
                np.empty(n), np.empty(n, dtype=np.bool_))  # fmt: skip
    obs0, terms, reward, terminated = work  # obs0: the kernel's v0 observation
    args = (x, actions, q_target, time, torque, model.substeps, model.phys, model.params,
            model.axes, model.gimbal, gimbal_rates, out, y, obs0, sigma0, previous, p, obs,
            terms, reward, applied, terminated)  # fmt: skip
    chooser = _step_chooser
    if chooser.serial(*args) if n < PARALLEL_MIN_BATCH else chooser.run(n, args, model.substeps):
        raise nonfinite_action_error(actions)
    return y, obs, terms, reward, terminated
