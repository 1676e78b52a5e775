"""The one evaluation loop for every policy, classical or learned.

:func:`evaluate` runs ``episodes`` episodes of a CMGSlew-v0 scenario as one batch
through :class:`cmg_gym.vector_env.CMGSlewVectorEnv` (sub-env i reset with seed
``seed + i`` is the single env reset with that seed), hands the policy the
``(N, 18)`` observations through its SB3 ``predict``, and reduces each episode to
the numbers a GNC engineer compares steering laws by. Same policy, scenario,
seeds and options -> the same numbers.

Per-episode numbers (keys of :attr:`EvaluationResult.episodes`):

===================================== ==========================================================
``seed``                              the episode's reset seed, ``seed + i``
``initial_yaw_offset_deg``            initial yaw minus the paper's (0 deg), where the episode is
                                      the paper's slew from a yaw offset (else ``None``)
``success``                           ``info["is_success"]`` at the end (error and rate tolerances)
``terminated``                        ended early (``terminate_on_singularity``)
``duration_s``                        episode length
``final_error_deg``                   pointing error at the end
``final_body_rate``                   ``|omega|`` at the end, rad/s
``settling_time_s``                   first time after which the error stays within
                                      ``success_attitude_deg`` to the end (``None`` if it ends outside)
``min_singularity_measure``           smallest normalized ``m`` over the episode, initial state included
``final_gimbal_drift_deg``            ``|wrap(sigma_end - sigma_0)|`` (2-norm over the 4 gimbals,
                                      each difference wrapped to [-180, 180) deg): repeatability
``gimbal_effort_rad2_per_s``          ``sum_steps |sigma_dot|^2 dt`` of the applied rates (rad^2/s)
``episode_return``                    sum of the env's rewards
===================================== ==========================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from baselines.feedback import wrap_angle
from baselines.policy import Policy
from cmg_gym import physics
from cmg_gym.config import RESET_OPTION_KEYS, SlewConfigV1
from cmg_gym.params import Maneuver

ENV_KWARGS = frozenset(f.name for f in fields(SlewConfigV1)) - {"scenario"} | {"max_null_rate", "return_gain"}
"""Keyword arguments that ``env_kwargs`` may set: CMGSlew-v1's (v0's and v1's reward
arguments; an env refuses those it does not take) and CMGSteering-v0's ``max_null_rate`` and ``return_gain``."""

MIN_MEASURE_TARGET = 0.1
"""The trained agents' target beside success (``info["is_success"]``): the paper's slew
with the singularity measure above this all along (``min m > 0.1``)."""

_PAPER = Maneuver.paper()
_PAPER_EULER = physics.quaternion_to_euler321(_PAPER.initial_attitude)


@dataclass
class EvaluationResult:
    """Per-episode numbers, their aggregate, and (if recorded) the trajectories."""

    policy: str
    scenario: str
    seed: int
    episodes: list[dict[str, Any]]
    aggregate: dict[str, Any]
    trajectories: list[dict[str, np.ndarray]] | None = None
    """With ``record=True``, one dict per episode of arrays over its ``T + 1`` samples:
    ``time`` (s), ``attitude_error_deg``, ``singularity_measure``, ``gimbal_angles``
    (T+1, 4), ``gimbal_rates`` (T+1, 4; row k applied over the step ending at sample
    k, row 0 zero), ``quaternion`` (T+1, 4), ``omega`` (T+1, 3)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    env_id: str = "CMGSlew-v0"

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready summary (no trajectories)."""
        return {
            "policy": self.policy,
            "env_id": self.env_id,
            "scenario": self.scenario,
            "seed": self.seed,
            "env_kwargs": {k: _plain(v) for k, v in self.env_kwargs.items()},
            "aggregate": self.aggregate,
            "episodes": self.episodes,
        }


def _plain(value: Any) -> Any:
    return value if isinstance(value, (int, float, str, bool, type(None))) else repr(value)


def yaw_offset_options(offsets: np.ndarray) -> list[dict[str, np.ndarray]]:
    """Reset options that start the paper's slew from these initial yaw offsets (rad).

    For a sweep of success against offset: ``evaluate(..., options=yaw_offset_options(
    np.radians([-40, -20, 0, 20, 40])))`` with scenario ``"paper"``.
    """
    offsets = np.asarray(offsets, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(offsets)):
        raise ValueError(f"yaw offsets: must be finite, got {offsets.tolist()}")
    return [
        {
            "quaternion": Maneuver.paper(float(a)).initial_attitude.copy(),
            "target_quaternion": _PAPER.target_attitude.copy(),
        }
        for a in offsets
    ]


def _batched_options(options: list[dict[str, Any]] | None, n: int) -> dict[str, Any] | None:
    if options is None:
        return None
    if len(options) != n:
        raise ValueError(f"options: expected one dict per episode ({n}), got {len(options)}")
    keys = set(options[0])
    for i, opt in enumerate(options):
        if not isinstance(opt, dict):
            raise ValueError(f"options[{i}]: expected a dict, got {type(opt).__name__}")
        if set(opt) != keys:
            raise ValueError(f"options[{i}]: every episode must set the same keys, {sorted(keys)}")
        unknown = set(opt) - set(RESET_OPTION_KEYS)
        if unknown:
            raise ValueError(
                f"options[{i}]: unknown keys {sorted(unknown)}; known: {list(RESET_OPTION_KEYS)}"
            )
    return {key: np.stack([np.asarray(o[key], dtype=np.float64) for o in options]) for key in keys}


def _yaw_offsets(q0: np.ndarray, q_target: np.ndarray) -> list[float | None]:
    """Initial yaw offset (deg) of episodes that are the paper's slew from a yaw offset."""
    # One episode at a time: numpy's SIMD arctan2 rounds an element by where it falls in
    # the batch, and a campaign promises the same bits however its episodes are chunked.
    euler = np.stack([physics.quaternion_to_euler321(q[None, :])[0] for q in q0])
    same_target = physics.attitude_error_angle(q_target, _PAPER.target_attitude) < 1e-9
    same_tilt = np.all(np.abs(euler[:, 1:] - _PAPER_EULER[1:]) < 1e-9, axis=-1)
    yaw = np.degrees(euler[:, 0] - _PAPER_EULER[0])
    return [float(y) if ok else None for y, ok in zip(yaw, same_target & same_tilt, strict=True)]


def _settling_time(time: np.ndarray, error_deg: np.ndarray, tol_deg: float) -> float | None:
    outside = np.flatnonzero(error_deg > tol_deg)
    if outside.size == 0:
        return 0.0
    if outside[-1] == error_deg.size - 1:
        return None
    return float(time[outside[-1] + 1])


def _quantiles(values: list[float | None]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Summary over episodes: rates, medians, 95th percentiles and extremes.

    Keys: ``episodes``, ``success_rate``, ``terminated_rate``, ``settled_rate``;
    ``final_error_deg_{median,p95,max}``; ``settling_time_s_{median,p95}`` over the
    settled episodes (``None`` if none settled); ``min_singularity_measure_{min,
    median}``; ``final_gimbal_drift_deg_{median,max}``; ``gimbal_effort_rad2_per_s_mean``;
    ``episode_return_{mean,std}``.
    """
    if not episodes:
        raise ValueError("episodes: nothing to aggregate")
    final = _quantiles([e["final_error_deg"] for e in episodes])
    settle = _quantiles([e["settling_time_s"] for e in episodes])
    drift = _quantiles([e["final_gimbal_drift_deg"] for e in episodes])
    measure = np.array([e["min_singularity_measure"] for e in episodes])
    returns = np.array([e["episode_return"] for e in episodes])
    effort = np.array([e["gimbal_effort_rad2_per_s"] for e in episodes])
    return {
        "episodes": len(episodes),
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "terminated_rate": float(np.mean([e["terminated"] for e in episodes])),
        "final_error_deg_median": final["median"],
        "final_error_deg_p95": final["p95"],
        "final_error_deg_max": final["max"],
        "settled_rate": float(np.mean([e["settling_time_s"] is not None for e in episodes])),
        "settling_time_s_median": settle["median"],
        "settling_time_s_p95": settle["p95"],
        "min_singularity_measure_min": float(measure.min()),
        "min_singularity_measure_median": float(np.median(measure)),
        "final_gimbal_drift_deg_median": drift["median"],
        "final_gimbal_drift_deg_max": drift["max"],
        "gimbal_effort_rad2_per_s_mean": float(effort.mean()),
        "episode_return_mean": float(returns.mean()),
        "episode_return_std": float(returns.std()),
    }


def evaluate(
    policy: Policy,
    scenario: str,
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    record: bool = False,
    options: list[dict[str, Any]] | None = None,
    deterministic: bool = True,
    policy_name: str | None = None,
    env_id: str = "CMGSlew-v0",
) -> EvaluationResult:
    """Run ``episodes`` episodes of ``scenario`` with ``policy``; episode i uses seed ``seed + i``.

    ``env_kwargs`` are CMGSlew-v0 keyword arguments (``horizon``, ``dt``, ...).
    ``options``: one reset-options dict per episode (same keys in each, see
    :func:`yaw_offset_options`). All episodes step together until the horizon or
    their termination; the policy sees ``(episodes, 18)`` observations, with
    ``episode_start`` true on the first step. ``record`` keeps the trajectories.
    ``policy_name`` labels the result (default: the policy's ``name`` attribute or
    class name). ``env_id``: any cmg-gym env id with a native batched twin.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes: must be an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(f"policy: needs SB3's predict(), got {type(policy).__name__}")
    kwargs = dict(env_kwargs or {})
    for key in ("scenario", "num_envs", "autoreset_mode"):
        if key in kwargs:
            raise ValueError(f"env_kwargs: {key!r} is set by evaluate itself")
    unknown = set(kwargs) - ENV_KWARGS
    if unknown:
        raise ValueError(
            f"env_kwargs: unknown keys {sorted(unknown)}; known: {', '.join(sorted(ENV_KWARGS))}"
        )
    n = int(episodes)
    batched = _batched_options(options, n)
    import cmg_gym  # noqa: F401  (registers CMGSlew-v0)

    label = policy_name or getattr(policy, "name", None) or type(policy).__name__
    env = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", scenario=scenario, **kwargs
    )
    try:
        result = _run(
            env, policy, label, scenario, n, int(seed), batched, progress, record, deterministic
        )
    finally:
        env.close()
    result.env_kwargs = kwargs
    result.env_id = env_id
    return result


def _run(
    env: Any,
    policy: Policy,
    label: str,
    scenario: str,
    n: int,
    seed: int,
    options: dict[str, Any] | None,
    progress: bool,
    record: bool,
    deterministic: bool,
) -> EvaluationResult:
    cfg = env.unwrapped.config
    obs, info = env.reset(seed=seed, options=options)
    q0 = np.array(info["quaternion"])
    sigma0 = np.array(info["gimbal_angles"])
    target = np.array(env.unwrapped.target_quaternion)
    samples = {
        "time": [np.zeros(n)],
        "attitude_error_deg": [np.array(info["attitude_error_deg"])],
        "singularity_measure": [np.array(info["singularity_measure"])],
        "gimbal_angles": [sigma0],
        "gimbal_rates": [np.zeros((n, 4))],
        "quaternion": [q0],
        "omega": [np.array(info["omega"])],
    }
    returns = np.zeros(n)
    done = np.zeros(n, dtype=bool)
    length = np.full(n, cfg.max_steps)
    success = np.zeros(n, dtype=bool)
    terminated_any = np.zeros(n, dtype=bool)
    starts = np.ones(n, dtype=bool)
    state = None  # a recurrent policy's memory, handed back each step (SB3's evaluate_policy)
    bar = tqdm(
        total=cfg.max_steps, desc=f"{label} on {scenario}", unit="step", disable=not progress
    )
    with bar:
        for step in range(1, cfg.max_steps + 1):
            action, state = policy.predict(
                obs, state=state, episode_start=starts, deterministic=deterministic
            )
            obs, reward, terminated, truncated, info = env.step(np.asarray(action))
            starts = np.zeros(n, dtype=bool)
            live = ~done
            returns[live] += reward[live]
            for key in samples:
                value = info["time"] if key == "time" else info[key]
                samples[key].append(np.array(value))
            ended = live & (terminated | truncated)
            if ended.any():
                length[ended] = step
                success[ended] = info["is_success"][ended]
                terminated_any[ended] = terminated[ended]
                done |= ended
            bar.update(1)
            if done.all():
                break
    stacked = {k: np.stack(v, axis=1) for k, v in samples.items()}
    offsets = _yaw_offsets(q0, target)
    episodes: list[dict[str, Any]] = []
    trajectories: list[dict[str, np.ndarray]] = []
    dt = cfg.dt
    for i in range(n):
        end = int(length[i])
        traj = {k: v[i, : end + 1] for k, v in stacked.items()}
        err = traj["attitude_error_deg"]
        drift = wrap_angle(traj["gimbal_angles"][-1] - sigma0[i])
        rates = traj["gimbal_rates"][1:]
        episodes.append(
            {
                "seed": seed + i,
                "initial_yaw_offset_deg": offsets[i],
                "success": bool(success[i]),
                "terminated": bool(terminated_any[i]),
                "duration_s": float(traj["time"][-1]),
                "final_error_deg": float(err[-1]),
                "final_body_rate": float(np.linalg.norm(traj["omega"][-1])),
                "settling_time_s": _settling_time(traj["time"], err, cfg.success_attitude_deg),
                "min_singularity_measure": float(traj["singularity_measure"].min()),
                "final_gimbal_drift_deg": float(np.degrees(np.linalg.norm(drift))),
                "gimbal_effort_rad2_per_s": float(np.sum(rates**2) * dt),
                "episode_return": float(returns[i]),
            }
        )
        if record:
            trajectories.append(traj)
    return EvaluationResult(
        policy=label,
        scenario=scenario,
        seed=seed,
        episodes=episodes,
        aggregate=aggregate(episodes),
        trajectories=trajectories if record else None,
        env_kwargs={},
    )
