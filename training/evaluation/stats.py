"""Statistics across training seeds: interquartile mean with stratified bootstrap CIs.

The project reports each shipped agent over at least :data:`MIN_SEEDS` seeds, as the
spread across seeds: the interquartile mean (IQM) of a per-episode metric over all seeds
and episodes, with a 95% confidence interval from the stratified bootstrap of Agarwal et
al. (2021), "Deep RL at the edge of the statistical precipice", as their ``rliable``
package computes it (``rliable.library.get_interval_estimates`` with
``rliable.metrics.aggregate_iqm``, ``method="percentile"``, ``task_bootstrap=False``).

Scores are ``(n_seeds, n_episodes)`` arrays, rliable's ``(num_runs, num_tasks)``: the
episodes are the tasks (episode ``i`` starts from the same seeded state for every training
seed), so each bootstrap replicate redraws the seeds with replacement separately for each
episode, and the CI is the 2.5 and 97.5 percentiles of the replicates' IQM.

This is a numpy reimplementation, not a call into rliable: rliable 1.2 needs ``arch < 8``,
and arch 7 does not import with pandas 3, which this environment has. Its draws are
rliable's: ``numpy.random.RandomState(seed).choice(n_seeds, (n_seeds, n_episodes))`` per
replicate, in order, so with the same seed (rliable draws from numpy's global generator:
``np.random.seed(seed)`` before its call) the intervals are the same numbers. Unlike
rliable, every agent's bootstrap starts from ``seed``, so an agent's interval does not
depend on which other agents are in the call.

:func:`seed_scores` produces the arrays: it evaluates several run directories of one
agent (its training seeds) on the same episodes with :func:`baselines.evaluation.evaluate`.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

MIN_SEEDS = 3
"""Seeds the project reports for each shipped agent."""
DEFAULT_REPS = 50_000
"""Bootstrap replicates (rliable's default)."""
METRICS = ("success", "final_error_deg", "min_singularity_measure", "final_gimbal_drift_deg")
"""Per-episode numbers of :func:`baselines.evaluation.evaluate` that :func:`seed_scores`
returns by default (``success`` as 0 or 1)."""
_CHUNK = 1_000


_SEED_SUFFIX = re.compile(r"^(?P<base>.+)_s\d+$")


def seed_base(name: str) -> str | None:
    """The agent that ``name`` is one training seed of: shipped agents named
    ``<base>_s<seed>`` are seeds of ``<base>`` (``ppo_v1_s2`` -> ``ppo_v1``); ``None``
    for a name without that suffix."""
    m = _SEED_SUFFIX.match(name)
    return None if m is None else m.group("base")


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean over all entries: the mean of the middle 50% (25% trimmed from
    each end, ``scipy.stats.trim_mean``), as ``rliable.metrics.aggregate_iqm``."""
    return float(stats.trim_mean(np.asarray(scores, dtype=np.float64), 0.25, axis=None))


def _check_scores(name: str, scores: Any) -> np.ndarray:
    a = np.asarray(scores, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"scores[{name!r}]: expected shape (n_seeds, n_episodes), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"scores[{name!r}]: every score must be finite")
    return a


def iqm_interval(
    scores: np.ndarray, reps: int = DEFAULT_REPS, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """The ``confidence`` interval of the IQM of ``(n_seeds, n_episodes)`` scores by the
    stratified bootstrap (seeds redrawn within each episode; percentile method)."""
    a = _check_scores("scores", scores)
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise ValueError(f"reps: must be an integer >= 1, got {reps!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence!r}")
    n_seeds, n_episodes = a.shape
    rng = np.random.RandomState(seed)  # rliable's draws: see the module docstring
    episode = np.arange(n_episodes)
    values = np.empty(int(reps))
    for lo in range(0, int(reps), _CHUNK):
        n = min(_CHUNK, int(reps) - lo)
        rows = rng.choice(n_seeds, (n, n_seeds, n_episodes))
        values[lo : lo + n] = stats.trim_mean(a[rows, episode].reshape(n, -1), 0.25, axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.percentile(values, [100.0 * alpha, 100.0 * (1.0 - alpha)])
    return float(low), float(high)


def aggregate_runs(
    scores: dict[str, np.ndarray],
    reps: int = DEFAULT_REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, dict[str, Any]]:
    """Per agent, from its ``(n_seeds, n_episodes)`` scores of one metric: ``iqm`` and its
    stratified bootstrap interval ``iqm_ci_low``/``iqm_ci_high`` (``confidence``, ``reps``
    replicates, seeded by ``seed``), the per-seed means over episodes ``seed_means``, their
    ``seed_means_median``, ``seed_means_min`` and ``seed_means_max``, and ``n_seeds``,
    ``n_episodes``, ``confidence``, ``reps``, ``bootstrap_seed``."""
    if not scores:
        raise ValueError("scores: no agent")
    out = {}
    for name, raw in scores.items():
        a = _check_scores(name, raw)
        low, high = iqm_interval(a, reps, confidence, seed)
        means = a.mean(axis=1)
        out[name] = {
            "n_seeds": int(a.shape[0]),
            "n_episodes": int(a.shape[1]),
            "iqm": iqm(a),
            "iqm_ci_low": low,
            "iqm_ci_high": high,
            "confidence": float(confidence),
            "reps": int(reps),
            "bootstrap_seed": int(seed),
            "seed_means": [float(m) for m in means],
            "seed_means_median": float(np.median(means)),
            "seed_means_min": float(means.min()),
            "seed_means_max": float(means.max()),
        }
    return out


def seed_table(stats_by_agent: dict[str, dict[str, Any]], fmt: str = "{:.3g}") -> str:
    """A markdown table of :func:`aggregate_runs`' result: agent | seeds | IQM [CI] |
    per-seed values (each seed's mean over episodes). ``fmt`` formats every number;
    agents with fewer than :data:`MIN_SEEDS` seeds are marked and footnoted."""
    if not stats_by_agent:
        raise ValueError("stats: no agent")
    levels = {s["confidence"] for s in stats_by_agent.values()}
    level = f"{100 * levels.pop():g}%" if len(levels) == 1 else "CI"
    lines = [
        f"| agent | seeds | IQM [{level} CI] | per-seed values |",
        "|---|---|---|---|",
    ]
    few = False
    for name, s in stats_by_agent.items():
        mark = ""
        if s["n_seeds"] < MIN_SEEDS:
            mark, few = " *", True
        interval = f"{fmt.format(s['iqm'])} [{fmt.format(s['iqm_ci_low'])}, {fmt.format(s['iqm_ci_high'])}]"
        values = ", ".join(fmt.format(v) for v in s["seed_means"])
        lines.append(f"| {name} | {s['n_seeds']}{mark} | {interval} | {values} |")
    if few:
        lines.append("")
        lines.append(f"\\* fewer than {MIN_SEEDS} seeds: the interval says little.")
    return "\n".join(lines)


@dataclass(frozen=True)
class EvalSpec:
    """The episodes every seed of an agent is evaluated on: ``episodes`` episodes of
    ``scenario``, episode ``i`` seeded ``seed + i``, in ``env_id`` (default: the env the
    runs were trained in) with ``env_kwargs`` (default: the runs' own, but ``scenario``)."""

    scenario: str
    episodes: int
    seed: int = 0
    env_id: str | None = None
    env_kwargs: dict[str, Any] | None = field(default=None, hash=False)

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str) or not self.scenario:
            raise ValueError(f"scenario: expected a scenario name, got {self.scenario!r}")
        for name, low in (("episodes", 1), ("seed", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
        if self.env_kwargs is not None and "scenario" in self.env_kwargs:
            raise ValueError("env_kwargs: give the scenario as EvalSpec.scenario")


def seed_scores(
    run_dirs: Sequence[str | os.PathLike[str]],
    spec: EvalSpec,
    metrics: Sequence[str] = METRICS,
) -> dict[str, np.ndarray]:
    """``{metric: (n_seeds, n_episodes) array}`` of one agent's runs (one directory per
    training seed, loaded with :func:`training.agents.loading.load_policy`), each evaluated with
    :func:`baselines.evaluation.evaluate` on the same episodes of ``spec``. Row ``k`` is
    ``run_dirs[k]``. The runs must have been trained in the same env (id and kwargs)."""
    from baselines.evaluation import evaluate
    from training.agents.loading import acting_env, load_policy, trained_env

    if not run_dirs:
        raise ValueError("run_dirs: no run")
    metrics = list(metrics)
    if not metrics:
        raise ValueError("metrics: none asked for")
    envs = []
    for run in run_dirs:
        recorded = trained_env(run)
        if recorded is None:
            raise ValueError(f"run_dirs: {run} records no training env")
        env_id, kwargs = recorded
        envs.append((env_id, {k: v for k, v in kwargs.items() if k != "scenario"}))
    if any(e != envs[0] for e in envs[1:]):
        differ = [str(run) for run, e in zip(run_dirs, envs, strict=True) if e != envs[0]]
        raise ValueError(
            f"run_dirs: {', '.join(differ)} trained in another env than {run_dirs[0]} "
            f"({envs[0][0]}, {envs[0][1]}): not seeds of one agent"
        )
    env_id = spec.env_id or envs[0][0]
    kwargs = dict(envs[0][1] if spec.env_kwargs is None else spec.env_kwargs)
    config = acting_env(env_id, {**kwargs, "scenario": spec.scenario}).config
    rows: dict[str, list[list[float]]] = {m: [] for m in metrics}
    for run in run_dirs:
        policy = load_policy(run, config, env_id=env_id)
        result = evaluate(
            policy, spec.scenario, int(spec.episodes), int(spec.seed), env_kwargs=kwargs,
            progress=False, env_id=env_id, policy_name=str(run),
        )  # fmt: skip
        for m in metrics:
            rows[m].append([_episode_value(e, m) for e in result.episodes])
    return {m: np.array(v, dtype=np.float64) for m, v in rows.items()}


def _episode_value(episode: dict[str, Any], metric: str) -> float:
    if metric not in episode:
        known = [k for k, v in episode.items() if isinstance(v, (bool, int, float))]
        raise ValueError(f"metrics: unknown {metric!r}; per-episode numbers: {', '.join(known)}")
    value = episode[metric]
    if value is None:
        return math.nan
    if isinstance(value, bool) or isinstance(value, (int, float)):
        return float(value)
    raise ValueError(f"metrics: {metric!r} is not a number ({value!r})")
