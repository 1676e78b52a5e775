"""``cmg-gym compare``: the paper's controller, the steering laws and the trained agents,
on the same seeded scenarios, in one report.

Every policy runs through :func:`baselines.evaluation.evaluate` (the batched env, episode
``i`` seeded ``seed + i``): the paper's slew once, ``episodes`` paper slews from yaw
offsets up to ``max_yaw_offset_deg`` (40 deg) and ``episodes`` random rest-to-rest slews,
plus a sweep of the paper's slew over a grid of initial yaw offsets. The report is
``REPORT.md`` with one table and two figures (``compare_paper_trajectories.png``,
``compare_yaw_sweep.png``).

Every policy acts in the same env, the default ``CMGSlew-v0`` but for the scenario, so
their rows compare. An agent trained with other env kwargs is evaluated there all the
same when those kwargs only change rewards, success tolerances, termination or the
scenarios' parameters (:data:`OBSERVED_KWARGS` aside); the report lists each such
difference. One trained with other :data:`OBSERVED_KWARGS` is refused unless
``allow_env_mismatch``. Agents load in the safe format only (``trust`` admits SB3's
pickle-based files), and all of them before the first evaluation, so a bad agent
fails at once.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from baselines.campaign import one_blas_thread
from baselines.evaluation import (
    ENV_KWARGS,
    MIN_MEASURE_TARGET,
    EvaluationResult,
    evaluate,
    yaw_offset_options,
)
from baselines.policies import make_policy
from baselines.policy import Policy
from baselines.registry import POLICIES, policy_entry, policy_names
from cmg_gym.config import SlewConfig
from cmg_gym.io import write_text
from training.agents.loading import (
    EnvMismatchWarning,
    acting_env,
    load_policy,
    shipped_agents,
    trained_env,
)
from training.evaluation.stats import aggregate_runs, seed_base, seed_table
from training.learning.vec_env import ENV_ID

SCENARIOS = ("paper", "paper_yaw_offset", "random")
SWEEP_OFFSETS_DEG = np.arange(-40.0, 40.1, 5.0)
OBSERVED_KWARGS = frozenset({"dt", "substeps", "horizon", "omega_bound", "spacecraft", "cluster"})
"""Env kwargs that set what an agent observes and the plant it steers: an agent trained
with other values is refused (unless ``allow_env_mismatch``)."""
TOLERATED_KWARGS = ENV_KWARGS - OBSERVED_KWARGS
"""Env kwargs an agent may have been trained with other values of and still be compared
in the default env: rewards, success tolerances, termination, scenario parameters."""


def _agent_policy(path: Path, config: SlewConfig, trust: bool, allow_env_mismatch: bool) -> Policy:
    with warnings.catch_warnings():
        # compare() warns once per agent instead (and writes it into the report).
        warnings.simplefilter("ignore", EnvMismatchWarning)
        return load_policy(
            path,
            config,
            trust=trust,
            allow_env_mismatch=True if allow_env_mismatch else TOLERATED_KWARGS,
        )


def _row(
    name: str, kind: str, scenario: str, result: EvaluationResult, env_id: str = ENV_ID
) -> dict[str, Any]:
    a = result.aggregate
    return {
        "policy": name,
        "env_id": env_id,
        "kind": kind,
        "scenario": scenario,
        "episodes": a["episodes"],
        "success_rate": a["success_rate"],
        "final_error_deg_median": a["final_error_deg_median"],
        "final_error_deg_p95": a["final_error_deg_p95"],
        "min_singularity_measure": a["min_singularity_measure_min"],
        "final_gimbal_drift_deg_median": a["final_gimbal_drift_deg_median"],
        "gimbal_effort_rad2_per_s_mean": a["gimbal_effort_rad2_per_s_mean"],
        "episode_return_mean": a["episode_return_mean"],
        "final_body_rate_max": max(e["final_body_rate"] for e in result.episodes),
    }


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        if value != 0 and (abs(value) < 10 ** -(digits - 1) or abs(value) >= 1e4):
            return f"{value:.{digits - 1}e}"
        return f"{value:.{digits}g}" if abs(value) < 1 else f"{value:.{digits + 1}g}"
    return str(value)


TABLE_COLUMNS = (
    ("policy", "policy"),
    ("env_id", "env"),
    ("scenario", "scenario"),
    ("episodes", "N"),
    ("success_rate", "success"),
    ("final_error_deg_median", "final err median (deg)"),
    ("final_error_deg_p95", "final err p95 (deg)"),
    ("min_singularity_measure", "min m"),
    ("final_gimbal_drift_deg_median", "gimbal drift median (deg)"),
    ("gimbal_effort_rad2_per_s_mean", "effort (rad^2/s)"),
    ("episode_return_mean", "return"),
)


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The policy x scenario table as GitHub markdown."""
    lines = [
        "| " + " | ".join(h for _, h in TABLE_COLUMNS) + " |",
        "|" + "|".join("---" for _ in TABLE_COLUMNS) + "|",
    ]
    for r in rows:
        cells = []
        for key, _ in TABLE_COLUMNS:
            v = r[key]
            cells.append(f"{100 * v:.0f}%" if key == "success_rate" else _fmt(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _plot_trajectories(paper: dict[str, EvaluationResult], agents: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["reference", *agents]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    styles = ("-", "--", ":", "-.")
    for k, name in enumerate(names):
        traj = paper[name].trajectories[0]
        c = colors[k % len(colors)]
        t = traj["time"]
        axes[0].semilogy(t, np.maximum(traj["attitude_error_deg"], 1e-4), color=c, label=name)
        axes[1].plot(t, traj["singularity_measure"], color=c, label=name)
        sigma = np.degrees(traj["gimbal_angles"])
        for g in range(4):
            axes[2].plot(
                t, sigma[:, g], color=c, ls=styles[g], lw=1.2, label=f"{name}" if g == 0 else None
            )
    axes[0].axhline(1.0, color="k", lw=0.8, ls=":", label="1 deg tolerance")
    axes[0].set_ylabel("attitude error (deg)")
    axes[1].axhline(
        MIN_MEASURE_TARGET, color="k", lw=0.8, ls=":", label=f"m = {MIN_MEASURE_TARGET:g}"
    )
    axes[1].set_ylabel("singularity measure m")
    axes[1].set_ylim(bottom=0)
    axes[2].set_ylabel("gimbal angles (deg)\n(- 1, -- 2, : 3, -. 4)")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0].set_title("The paper's slew (0, -30, 0) -> (150, -30, 0) deg: reference vs agents")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_sweep(sweep: dict[str, EvaluationResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(sweep)
    fig, axes = plt.subplots(
        2, 1, figsize=(11, 4 + 0.3 * len(names)), height_ratios=[3, 0.4 + 0.25 * len(names)]
    )
    grid = []
    # tab20 and alternating line styles keep up to 20 policies apart (the default cycle has 10).
    colors = plt.get_cmap("tab20").colors
    for k, name in enumerate(names):
        episodes = sweep[name].episodes
        offsets = np.array([e["initial_yaw_offset_deg"] for e in episodes])
        err = np.array([e["final_error_deg"] for e in episodes])
        axes[0].semilogy(
            offsets, np.maximum(err, 1e-5), marker="o", ms=3, label=name,
            color=colors[(2 * k) % 20 + (k // 10) % 2], ls=("-", "--")[k % 2],
        )  # fmt: skip
        grid.append([float(e["success"]) for e in episodes])
    axes[0].axhline(1.0, color="k", lw=0.8, ls=":", label="1 deg tolerance")
    axes[0].set_ylabel("final pointing error (deg)")
    axes[0].set_xlabel("initial yaw offset from the paper's slew (deg)")
    axes[0].grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    axes[0].set_title("The paper's slew from initial yaw offsets")
    step = offsets[1] - offsets[0] if len(offsets) > 1 else 1.0
    extent = (offsets[0] - step / 2, offsets[-1] + step / 2, len(names) - 0.5, -0.5)
    axes[1].imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto", extent=extent)
    axes[1].set_yticks(range(len(names)), names, fontsize=8)
    axes[1].set_xlabel("initial yaw offset (deg); green: success (1 deg, at rest), red: failure")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _agent_summary(path: Path) -> dict[str, Any]:
    summary = path / "summary.json"
    return json.loads(summary.read_text()) if summary.is_file() else {}


def compare(
    out: str | os.PathLike[str] = "compare",
    episodes: int = 50,
    seed: int = 0,
    agents: list[str] | None = None,
    progress: bool = True,
    figures_dir: str | os.PathLike[str] | None = None,
    classical: tuple[str, ...] | None = None,
    command: str | None = None,
    trust: bool = False,
    allow_env_mismatch: bool = False,
) -> dict[str, Any]:
    """Evaluate every policy on every scenario and write ``REPORT.md`` and the figures.

    ``agents``: agent or run directories (default: :func:`shipped_agents`); ``trust``
    admits SB3's own files for them, ``allow_env_mismatch`` agents trained with other
    :data:`OBSERVED_KWARGS` (see the module docstring). ``classical``: names of
    :mod:`baselines.registry` (default: its ``compare`` line-up, every classical policy
    but ``gsr_tuned``, which outside a task family is ``gsr``). Figures go to ``figures_dir``
    (default ``out``); the report links them by relative path. Returns the table rows,
    the sweep, the env differences of the agents, the report path and the table as text.
    """
    start = time.monotonic()
    classical = policy_names("compare") if classical is None else tuple(classical)
    for name in classical:
        policy_entry(name)  # an unknown name is refused before any work, as everywhere
    out_dir = Path(out)
    fig_dir = Path(figures_dir) if figures_dir is not None else out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    fig_dir.mkdir(parents=True, exist_ok=True)
    agent_paths = [Path(a) for a in agents] if agents is not None else shipped_agents()
    names = {p: p.name if p.name not in ("best", "run") else p.parent.name for p in agent_paths}
    config = SlewConfig()
    # The paper's controller first: it is the yardstick of every other row.
    # REPORT.md's row order since 0.1.0: the paper's controller and its variants first
    # (reference, reference_no_null, reference_replan), then the laws in registry order.
    ordered = sorted(
        classical,
        key=lambda n: (not n.startswith("reference"), n != "reference", n == "reference_replan"),
    )
    policies: list[tuple[str, str, Any]] = [(n, "classical", n) for n in ordered]
    policies += [(names[p], "agent", p) for p in agent_paths]
    if "reference" not in classical:
        raise ValueError("classical: must include 'reference' (the comparison's yardstick)")

    sweep_opts = yaw_offset_options(np.radians(SWEEP_OFFSETS_DEG))
    jobs = [(pol, scen) for pol in policies for scen in (*SCENARIOS, "sweep")]
    rows: list[dict[str, Any]] = []
    paper: dict[str, EvaluationResult] = {}
    sweep: dict[str, EvaluationResult] = {}
    per_episode: dict[tuple[str, str], list[dict[str, Any]]] = {}
    cpu: dict[tuple[str, str], float] = {}  # CPU seconds of each evaluation (one thread)
    # Built for the scenario it acts in: the reference policy tracks the paper's plan
    # on the paper scenarios and plans each episode itself on the others.
    built: dict[tuple[str, str], Policy] = {}
    mismatch: dict[str, dict[str, tuple[Any, Any]]] = {}
    env_ids: dict[str, str] = {}  # each agent acts in the env id it was trained on
    for path in agent_paths:
        recorded = trained_env(path)
        env_id = recorded[0] if recorded is not None else ENV_ID
        env_ids[names[path]] = env_id
        base = config if env_id == ENV_ID else acting_env(env_id, {}).config
        for scenario in SCENARIOS:
            scen_config = dataclasses.replace(base, scenario=scenario)
            policy = _agent_policy(path, scen_config, trust, allow_env_mismatch)
            built[(names[path], scenario)] = policy
        if policy.env_mismatch:
            mismatch[names[path]] = policy.env_mismatch
            warnings.warn(
                f"compare: {names[path]} was trained with other env kwargs than the default "
                f"env it is compared in: {_mismatch_text(policy.env_mismatch)}",
                EnvMismatchWarning,
                stacklevel=2,
            )
    bar = tqdm(jobs, desc="compare", unit="eval", disable=not progress)
    # One BLAS thread, as every chunk of a campaign runs: the re-planning reference's SLSQP
    # picks its optimum by a few ulps of its linear algebra, which thread counts change.
    with one_blas_thread():
        for (name, kind, source), scenario in bar:
            bar.set_postfix_str(f"{name} on {scenario}")
            env_scenario = "paper" if scenario == "sweep" else scenario
            key = (name, env_scenario)
            if key not in built:
                built[key] = make_policy(source, dataclasses.replace(config, scenario=env_scenario))
            policy = built[key]
            env_id = env_ids.get(name, ENV_ID)
            if scenario == "sweep":
                sweep[name] = evaluate(
                    policy, "paper", len(sweep_opts), seed, options=sweep_opts, progress=False,
                    policy_name=name, env_id=env_id,
                )  # fmt: skip
                continue
            n = 1 if scenario == "paper" else episodes
            t0 = time.process_time()
            result = evaluate(
                policy, scenario, n, seed, progress=False, record=scenario == "paper",
                policy_name=name, env_id=env_id,
            )  # fmt: skip
            cpu[(name, scenario)] = time.process_time() - t0
            if scenario == "paper":
                paper[name] = result
            else:
                per_episode[(name, scenario)] = result.episodes
            rows.append(_row(name, kind, scenario, result, env_id))

    agent_names = [names[p] for p in agent_paths]
    traj_png = fig_dir / "compare_paper_trajectories.png"
    sweep_png = fig_dir / "compare_yaw_sweep.png"
    _plot_trajectories(paper, agent_names, traj_png)
    _plot_sweep(sweep, sweep_png)

    table = markdown_table(rows)
    seeds = seed_spread(per_episode, [names[p] for p in agent_paths])
    report = out_dir / "REPORT.md"
    command = command if command is not None else shlex.join(["cmg-gym", *sys.argv[1:]])
    text = _report_text(
        rows, sweep, agent_paths, names, table, episodes, seed, command,
        os.path.relpath(traj_png, out_dir), os.path.relpath(sweep_png, out_dir),
        time.monotonic() - start, mismatch, seeds,
        _learned_plan_section(per_episode, cpu, built),
    )  # fmt: skip
    write_text(report, text)
    return {
        "rows": rows,
        "sweep": {
            name: {
                "offset_deg": [e["initial_yaw_offset_deg"] for e in r.episodes],
                "success": [e["success"] for e in r.episodes],
                "final_error_deg": [e["final_error_deg"] for e in r.episodes],
            }
            for name, r in sweep.items()
        },
        "env_mismatch": {
            name: {k: [_plain(a), _plain(b)] for k, (a, b) in diffs.items()}
            for name, diffs in mismatch.items()
        },
        "seeds": seeds,
        "report": str(report),
        "figures": [str(traj_png), str(sweep_png)],
        "wall_time_s": time.monotonic() - start,
        "table_text": table,
    }


SEED_METRICS = (
    ("final_error_deg", "final error (deg)"),
    ("min_singularity_measure", "min m"),
    ("final_gimbal_drift_deg", "gimbal drift (deg)"),
)


def seed_spread(
    per_episode: dict[tuple[str, str], list[dict[str, Any]]], agents: list[str]
) -> dict[str, Any]:
    """Across the seeds of each agent (names ``<base>_s<k>``): per scenario and metric, the
    interquartile mean over seeds x episodes with its 95% stratified-bootstrap interval
    (:func:`training.evaluation.stats.aggregate_runs`, as rliable computes it) and the per-seed means."""
    groups: dict[str, list[str]] = {}
    for name in agents:
        base = seed_base(name)
        if base is not None:
            groups.setdefault(base, []).append(name)
    out: dict[str, Any] = {}
    for base, members in sorted(groups.items()):
        if len(members) < 2:
            continue
        for scenario in ("paper_yaw_offset", "random"):
            # success is 0/1 per episode, where an IQM trims to 0 or 1: its per-seed rates
            out.setdefault(base, {}).setdefault(scenario, {})["success_rate"] = {
                n: float(np.mean([e["success"] for e in per_episode[(n, scenario)]]))
                for n in members
            }
            for metric, _ in SEED_METRICS:
                scores = np.array(
                    [[float(e[metric]) for e in per_episode[(n, scenario)]] for n in members]
                )
                stats = aggregate_runs({base: scores})[base]
                stats["seeds"] = members
                out.setdefault(base, {}).setdefault(scenario, {})[metric] = stats
    return out


def _seed_section(seeds: dict[str, Any]) -> list[str]:
    if not seeds:
        return []
    lines = [
        "## Spread across seeds",
        "",
        "Interquartile mean over seeds x episodes with its 95% stratified-bootstrap "
        "confidence interval (`training.evaluation.stats`, rliable's method), and each seed's mean.",
        "",
    ]
    for scenario in ("paper_yaw_offset", "random"):
        rates = "; ".join(
            f"`{base}` "
            + ", ".join(f"{100 * v:.0f}%" for v in by[scenario]["success_rate"].values())
            for base, by in seeds.items()
        )
        lines += [f"**success rate per seed, `{scenario}`**: {rates}", ""]
        for metric, label in SEED_METRICS:
            stats = {base: by[scenario][metric] for base, by in seeds.items()}
            lines += [f"**{label}, `{scenario}`**", "", seed_table(stats), ""]
    return lines


LEARNED_PLANS = ("learned_plan", "learned_plan_polished")
PLANNER_YARDSTICK = "reference_replan"
"""The policy the learned plans are measured against: it plans every episode from its
first state by the optimizer (Eq. 8) and tracks the plan as they do."""


def _learned_plan_section(
    per_episode: dict[tuple[str, str], list[dict[str, Any]]],
    cpu: dict[tuple[str, str], float],
    built: dict[tuple[str, str], Policy],
) -> list[str]:
    """The learned plans against the optimizer's on the same episodes: per-episode min m
    ratio, the model's fallbacks, planning and evaluation CPU time (empty without them)."""
    names = [n for n in LEARNED_PLANS if (n, "random") in per_episode]
    if not names or (PLANNER_YARDSTICK, "random") not in per_episode:
        return []
    lines = [
        "## The learned planner",
        "",
        f"`learned_plan` tracks a plan predicted by a network from the episode's first state "
        f"(`baselines.learned_plan`), `learned_plan_polished` the same after at most 20 SLSQP "
        f"iterations; both are measured here against `{PLANNER_YARDSTICK}`, which plans every "
        "episode by the optimizer (Eq. 8) and tracks it with the same law. Min m ratio: each "
        "episode's min m over the yardstick's on the same episode. Fallbacks: episodes whose "
        "learned plan the policy's check rejected (then the optimizer planned them). CPU "
        "times are of this run, one BLAS thread; the yardstick's planning is most of its time. "
        "The model's training slews were drawn as these scenarios draw episode i from seed i "
        "(slews 0-9999, every 10th as `paper_yaw_offset`), so with this report's default seed "
        "these rows are in-sample; the held-out study (other seeds, the plans against a "
        "32-start optimizer, where the model fails, the reproduction of its dataset and "
        "training) is `docs/learned_plan.md`.",
        "",
        "| policy | scenario | min m ratio median | min m ratio worst | fallbacks "
        "| plan time median (ms) | evaluation CPU (s) | yardstick's CPU (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in names:
        for scenario in ("paper_yaw_offset", "random"):
            if (name, scenario) not in per_episode or (
                PLANNER_YARDSTICK,
                scenario,
            ) not in per_episode:
                continue
            ratio = np.array(
                [
                    e["min_singularity_measure"] / y["min_singularity_measure"]
                    for e, y in zip(
                        per_episode[(name, scenario)],
                        per_episode[(PLANNER_YARDSTICK, scenario)],
                        strict=True,
                    )
                ]
            )
            policy = built[(name, scenario)]
            times = getattr(policy, "plan_times", [])
            plan_ms = _fmt(1e3 * float(np.median(times))) if times else "-"
            lines.append(
                f"| {name} | {scenario} | {_fmt(float(np.median(ratio)))} | "
                f"{_fmt(float(ratio.min()))} | {getattr(policy, 'model_fallbacks', '-')} | "
                f"{plan_ms} | {_fmt(cpu[(name, scenario)])} | "
                f"{_fmt(cpu[(PLANNER_YARDSTICK, scenario)])} |"
            )
    lines.append("")
    return lines


def _plain(value: Any) -> Any:
    return value if isinstance(value, (int, float, str, bool, type(None))) else repr(value)


def _mismatch_text(diffs: dict[str, tuple[Any, Any]]) -> str:
    return ", ".join(f"{k} {_plain(a)!r} (here {_plain(b)!r})" for k, (a, b) in diffs.items())


def _report_text(
    rows: list[dict[str, Any]],
    sweep: dict[str, EvaluationResult],
    agent_paths: list[Path],
    names: dict[Path, str],
    table: str,
    episodes: int,
    seed: int,
    command: str,
    traj_png: str,
    sweep_png: str,
    wall: float,
    mismatch: dict[str, dict[str, tuple[Any, Any]]],
    seeds: dict[str, Any] | None = None,
    learned: list[str] | None = None,
) -> str:
    by = {(r["policy"], r["scenario"]): r for r in rows}
    cfg = SlewConfig()
    lines = [
        "# cmg-gym: classical steering vs trained agents",
        "",
        f"Produced by `{command}` in {wall:.0f} s ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}).",
        "",
        f"Scenarios: `paper` (the paper's slew, (0, -30, 0) -> (150, -30, 0) deg, 1 episode), "
        f"`paper_yaw_offset` (initial yaw uniform in +-{cfg.max_yaw_offset_deg:g} deg, "
        f"{episodes} episodes), `random` (random rest-to-rest slews up to "
        f"{cfg.random_max_angle_deg:g} deg from random zero-momentum gimbal states, {episodes} "
        f"episodes). Episode i is seeded {seed} + i, the same for every policy. Default env: "
        f"dt = {cfg.dt:g} s, horizon {cfg.horizon:g} s. Success: final error <= "
        f"{cfg.success_attitude_deg:g} deg and |omega| <= {cfg.success_rate:g} rad/s at the "
        "horizon. `min m` is the smallest singularity measure over all episodes; gimbal drift "
        "is |wrap(sigma_end - sigma_0)|; effort is sum |sigma_dot|^2 dt; return is the env's "
        "default reward. Classical policies (`baselines.registry`): "
        + "; ".join(
            f"`{r['policy']}`, {POLICIES[r['policy']].description}"
            for r in rows
            if r["kind"] == "classical" and r["scenario"] == "paper"
        )
        + ".",
        "",
        table,
        "",
    ]
    if agent_paths:
        lines += ["## Agents", ""]
        lines += [
            "| agent | algo | residual on | timesteps | wall (min) | paper slew: error (deg) "
            "| rate (rad/s) | min m | target met |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for p in agent_paths:
            s = _agent_summary(p)
            r = by[(names[p], "paper")]
            met = r["success_rate"] == 1.0 and r["min_singularity_measure"] > MIN_MEASURE_TARGET
            lines.append(
                f"| {names[p]} | {s.get('algo', '?')} | {s.get('residual') or '-'} | "
                f"{s.get('timesteps', '?')} | {_fmt(s.get('wall_time_s', 0) / 60)} | "
                f"{_fmt(r['final_error_deg_median'])} | {_fmt(r['final_body_rate_max'])} | "
                f"{_fmt(r['min_singularity_measure'])} | {'yes' if met else 'no'} |"
            )
        lines += [
            "",
            "Target: the paper's slew within 1 deg, at rest (|omega| <= 1e-3 rad/s), with min "
            f"m > {MIN_MEASURE_TARGET:g}. Agent wall times are training times on a 2-core x86-64 machine "
            "(one torch thread).",
            "",
        ]
        if mismatch:
            lines += [
                "Trained with other env kwargs than the default env every policy is compared "
                "in here (they change rewards, tolerances or scenario parameters, not what the "
                "agent observes; its return above is the default env's): "
                + "; ".join(f"`{n}`: {_mismatch_text(d)}" for n, d in mismatch.items())
                + ".",
                "",
            ]
        ref = by[("reference", "paper_yaw_offset")]
        best_path = max(
            agent_paths,
            key=lambda p: (
                by[(names[p], "paper_yaw_offset")]["success_rate"],
                by[(names[p], "paper_yaw_offset")]["episode_return_mean"],
            ),
        )
        best = by[(names[best_path], "paper_yaw_offset")]
        lines += [
            f"Yaw-offset scenario (+-{cfg.max_yaw_offset_deg:g} deg, {episodes} episodes): best "
            f"agent `{names[best_path]}` succeeds in {100 * best['success_rate']:.0f}% "
            f"(min m {_fmt(best['min_singularity_measure'])}, return "
            f"{_fmt(best['episode_return_mean'])}, effort "
            f"{_fmt(best['gimbal_effort_rad2_per_s_mean'])}), the reference policy in "
            f"{100 * ref['success_rate']:.0f}% (min m {_fmt(ref['min_singularity_measure'])}, "
            f"return {_fmt(ref['episode_return_mean'])}, effort "
            f"{_fmt(ref['gimbal_effort_rad2_per_s_mean'])}).",
            "",
        ]
    lines += [
        *(learned or []),
        *_seed_section(seeds or {}),
        "## Figures",
        "",
        f"![paper slew]({traj_png})",
        "",
        "Attitude error, singularity measure and gimbal angles on the paper's slew.",
        "",
        f"![yaw sweep]({sweep_png})",
        "",
        "Final pointing error and success over a grid of initial yaw offsets "
        f"({SWEEP_OFFSETS_DEG[0]:g} to {SWEEP_OFFSETS_DEG[-1]:g} deg, step 5).",
        "",
        "| policy | success over the yaw grid |",
        "|---|---|",
    ]
    for name, r in sweep.items():
        ok = sum(e["success"] for e in r.episodes)
        lines.append(f"| {name} | {ok}/{len(r.episodes)} |")
    lines.append("")
    return "\n".join(lines)
