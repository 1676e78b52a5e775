"""What the benchmark's runner, its report and its plots share: the protocol's constants
and the lookups into a result dict of :func:`training.evaluation.benchmark.benchmark`.

Kept apart so that the report (:mod:`training.evaluation.report`) and the figures
(:mod:`training.evaluation.plots`) read results without importing the runner that
imports them.
"""

from __future__ import annotations

from typing import Any

from baselines.families import BENCHMARK_ENV_ID, BENCHMARK_EPISODES, BENCHMARK_SEED

DEFAULT_SEED = BENCHMARK_SEED
"""First held-out seed: episode ``i`` of every level uses ``DEFAULT_SEED + i``."""
DEFAULT_EPISODES = BENCHMARK_EPISODES
CLASSICAL_ENV_ID = BENCHMARK_ENV_ID
"""The env every classical policy acts in."""


def success_of(entry: dict[str, Any] | None) -> float:
    """Success rate of a result entry; a failed (raised) job counts as 0."""
    if entry is None or entry["status"] != "ok":
        return 0.0
    return float(entry["success_rate"])


def result_index(report: dict[str, Any]) -> dict[tuple[str, str, float], dict[str, Any]]:
    """Result entries by ``(policy, family, level)``."""
    return {(r["policy"], r["family"], float(r["level"])): r for r in report["results"]}
