"""The figures of ``cmg-gym benchmark``: one ``benchmark_<family>.png`` per family."""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluation import MIN_MEASURE_TARGET
from cmg_gym.io import atomic_write
from training.evaluation.results import result_index, success_of
from training.evaluation.stats import seed_base


def seed_groups(names: Sequence[str], kinds: dict[str, str]) -> dict[str, list[str]]:
    """Plot lines: each classical policy alone, agents grouped by the agent they are a
    seed of (:func:`training.evaluation.stats.seed_base`: ``ppo_v1_s0``, ``ppo_v1_s1`` -> ``ppo_v1``;
    ``sac`` and ``sac_s1`` -> ``sac``), in first-seen order."""
    groups: dict[str, list[str]] = {}
    for name in names:
        key = name if kinds[name] == "classical" else seed_base(name) or name
        groups.setdefault(key, []).append(name)
    return groups


def plot_family(report: dict[str, Any], family: str, path: str | os.PathLike[str]) -> Path:
    """``benchmark_<family>.png``: success rate and min m against the difficulty, two
    stacked panels; one line per classical policy and one per agent config (the median
    over its training seeds, shaded between the seeds' lowest and highest)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    index = result_index(report)
    info = report["families"][family]
    levels = np.array([float(x) for x in info["levels"]])
    steps = np.diff(levels)
    monotonic = bool(np.all(steps > 0) or np.all(steps < 0))
    # a family whose level 0 is not on its scale (gimbal_motor: 0 is the ideal servo, then
    # torque limits from high to low) is drawn at evenly spaced levels, in order
    x = levels if monotonic else np.arange(levels.size, dtype=float)
    names = [n for n in report["policies"] if any((n, family, lv) in index for lv in levels)]
    kinds = {n: report["policies"][n]["kind"] for n in names}
    groups = seed_groups(names, kinds)
    fig, axes = plt.subplots(2, 1, figsize=(10, 7.5), sharex=True)
    colors = plt.get_cmap("tab20").colors
    # Lines that coincide (many policies at 100%) are offset by up to +-2 points to stay visible.
    offsets = np.linspace(-2.0, 2.0, len(groups)) if len(groups) > 1 else np.zeros(1)
    for k, (label, members) in enumerate(groups.items()):
        entries = [[index.get((m, family, lv)) for lv in levels] for m in members]
        ok = np.array([[e is not None and e["status"] == "ok" for e in row] for row in entries])
        success = np.array([[100 * success_of(e) for e in row] for row in entries])
        measure = np.array(
            [
                [
                    e["min_singularity_measure_min"] if o else np.nan
                    for e, o in zip(row, oks, strict=True)
                ]
                for row, oks in zip(entries, ok, strict=True)
            ]
        )
        agent = kinds[members[0]] != "classical"
        color = colors[(2 * k) % 20 + (k // 10) % 2]
        style = {"color": color, "ls": "--" if agent else "-", "marker": "s" if agent else "o",
                 "ms": 4, "lw": 1.4}  # fmt: skip
        if len(members) > 1:
            label += f" ({len(members)} seeds)"
            for ax, values in ((axes[0], success + offsets[k]), (axes[1], measure)):
                with warnings.catch_warnings():  # all-NaN columns: every seed raised there
                    warnings.simplefilter("ignore", RuntimeWarning)
                    low, high = np.nanmin(values, axis=0), np.nanmax(values, axis=0)
                ax.fill_between(x, low, high, color=color, alpha=0.12, lw=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            axes[0].plot(x, np.median(success, axis=0) + offsets[k], label=label, **style)
            axes[1].plot(x, np.nanmedian(measure, axis=0), **style)
        raised = ~ok.all(axis=0)
        if raised.any():
            axes[0].plot(x[raised], np.median(success, axis=0)[raised] + offsets[k], "x",
                         color=color, ms=9, mew=2)  # fmt: skip
    axes[0].set_ylabel("success rate (%)\n(lines offset by up to +-2 points)")
    axes[0].set_ylim(-5, 105)
    raised = any(
        index[(n, family, lv)]["status"] != "ok"
        for n in names
        for lv in levels
        if (n, family, lv) in index
    )
    axes[0].set_title(
        f"{family}: {report['episodes']} episodes per level, seeds {report['seed']} + i"
        + (" (x: the policy raised, counted as 0%)" if raised else ""),
        fontsize=10,
    )
    axes[1].axhline(
        MIN_MEASURE_TARGET, color="k", lw=0.8, ls=":", label=f"m = {MIN_MEASURE_TARGET:g}"
    )
    axes[1].set_ylabel("min m over episodes")
    axes[1].set_ylim(bottom=0)
    axes[1].set_xlabel(
        info["parameter"]
        + (" (harder to the right)" if levels[-1] < levels[0] or not monotonic else "")
    )
    positive = levels[levels > 0]
    if monotonic and positive.size and positive.max() / positive.min() >= 20:
        # Levels spanning decades (disturbance torques): linear near 0, logarithmic above.
        axes[1].set_xscale("symlog", linthresh=float(positive.min()))
        axes[1].set_xlim(levels.min() - 0.2 * positive.min(), 1.15 * levels.max())

    axes[1].set_xticks(x, [f"{lv:g}" for lv in levels])
    if monotonic and levels[-1] < levels[0]:
        axes[1].invert_xaxis()
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(
        fontsize=8,
        loc="center left",
        bbox_to_anchor=(1.01, 0.5),
        title="solid: classical\ndashed: agents (median\nover seeds, band: range)",
        title_fontsize=8,
    )
    axes[1].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    target = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return target
