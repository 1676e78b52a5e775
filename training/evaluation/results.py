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


def classical_rivals(report: dict[str, Any]) -> dict[tuple[str, float], list[dict[str, Any]]]:
    """The classical policies' result entries at each family level, ``(family, level)``
    in the report's order, raised ones included: the rivals a non-classical policy is
    judged against there."""
    index = result_index(report)
    classical = [n for n, p in report["policies"].items() if p["kind"] == "classical"]
    return {
        (fam, lv): [index[(c, fam, lv)] for c in classical if (c, fam, lv) in index]
        for fam, info in report["families"].items()
        for lv in (float(x) for x in info["levels"])
    }


def win_bars(report: dict[str, Any]) -> list[dict[str, Any]]:
    """What a non-classical policy has to clear to win each family level (the rule of
    :func:`training.evaluation.benchmark.agent_wins`, against
    :func:`classical_rivals`), at the levels where no classical policy succeeds in every
    episode:
    a success rate above ``success_above``, a median final error at most
    ``median_error_at_most`` and a min m at least ``min_m_at_least``, each the best of the
    classical policies that acted there, with the name of the one that sets it (``*_by``)
    and that policy's own success rate (``min_m_by_success``: a margin bar may be held by a
    policy that fails). ``raised``: classical policies that could not act on the level
    (beaten by any policy that acts)."""
    bars = []
    for (fam, lv), entries in classical_rivals(report).items():
        acted = [r for r in entries if r["status"] == "ok"]
        if not acted or max(success_of(r) for r in acted) >= 1.0:
            continue
        best = max(acted, key=success_of)
        pointing = min(acted, key=lambda r: r["final_error_deg_median"])
        margin = max(acted, key=lambda r: r["min_singularity_measure_min"])
        bars.append({
            "family": fam,
            "level": lv,
            "success_above": success_of(best),
            "success_by": best["policy"],
            "median_error_at_most": pointing["final_error_deg_median"],
            "median_error_by": pointing["policy"],
            "min_m_at_least": margin["min_singularity_measure_min"],
            "min_m_by": margin["policy"],
            "min_m_by_success": success_of(margin),
            "raised": [r["policy"] for r in entries if r["status"] != "ok"],
        })  # fmt: skip
    return bars
