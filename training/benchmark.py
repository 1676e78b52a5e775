"""``cmg-gym benchmark``: every policy on every task family's difficulty levels.

The task families of :mod:`baselines.families` each vary one difficulty (model error,
sensing error, disturbance torque, actuator lag, a stuck gimbal, a shorter maneuver, a
larger initial yaw offset) from the nominal task at level 0. This module runs every
policy on every level of every family through :func:`baselines.evaluation.evaluate`
on held-out seeds (episode ``i`` seeded ``seed + i``, default ``seed`` 2,000,000: the
trainings use small seeds), and reports where each policy breaks: the first level
where its success rate drops below 100% and below 50%.

Each policy acts in its own env id with the family's env kwargs and reset options:

* classical policies (:data:`baselines.families.CLASSICAL`, built for each level by
  :func:`baselines.families.classical_policy` from the nominal model) in
  ``CMGSlew-v1``; the numbers compared here (success, pointing, ``m``, drift, effort)
  do not depend on the env version, only the rewards do;
* a trained agent in the env id it records (``CMGSlew-v0``, ``CMGSlew-v1``, or
  ``CMGSteering-v0`` for a steering agent), with its training env kwargs and the
  family's on top. ``load_policy`` refuses an agent in another env than it was trained
  in; here it may differ in exactly the kwargs the family sets (task features, the
  horizon, the scenario's parameters) and in the success rule
  (:data:`PROTOCOL_KWARGS`, reset to the env's defaults so every policy is scored
  alike);
* any other ``Policy`` (SB3's ``predict``) through a :class:`PolicySpec`.

A job (policy, family, level) that raises, e.g. a plan that cannot be found for a
50 s slew, is recorded as failed with its message and counts as 0% success.

Outputs: the result dict (``--json``), ``BENCHMARK.md`` (the families, a
policy x level table per family, where each policy breaks, the protocol for outside
methods) and one figure per family, ``benchmark_<family>.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from baselines.evaluation import MIN_MEASURE_TARGET, evaluate
from baselines.families import CLASSICAL, FAMILIES, TUNED_GAINS, Family, classical_policy
from baselines.policy import Policy
from cmg_gym.io import atomic_write, write_json, write_text
from training.stats import seed_base

DEFAULT_SEED = 2_000_000
"""First held-out seed: episode ``i`` of every level uses ``DEFAULT_SEED + i``."""
DEFAULT_EPISODES = 20
QUICK_EPISODES = 4
QUICK_CLASSICAL = ("reference", "gsr", "gsr_tuned")
"""The classical policies of ``--quick``."""
CLASSICAL_ENV_ID = "CMGSlew-v1"
PROTOCOL_KWARGS = ("success_attitude_deg", "success_rate", "terminate_on_singularity")
"""Env kwargs that set the success rule and episode end: an agent's training values
are dropped, so it is scored by the env defaults like every other policy."""

METRICS = (
    ("success_rate", "success_rate"),
    ("final_error_deg_median", "final_error_deg_median"),
    ("final_error_deg_p95", "final_error_deg_p95"),
    ("min_singularity_measure_min", "min_singularity_measure_min"),
    ("min_singularity_measure_median", "min_singularity_measure_median"),
    ("final_gimbal_drift_deg_median", "final_gimbal_drift_deg_median"),
    ("gimbal_effort_rad2_per_s_mean", "gimbal_effort_rad2_per_s_mean"),
)
"""(key of ``evaluate``'s aggregate, key of a benchmark result): the numbers per level."""

_OVER_BUDGET = (
    " (measured on the 2-core machine under the load of two trainings); with it the default "
    "run would not fit its 10 min budget; `--policy reference_replan` runs it on every family"
)
DEFAULT_EXCLUSIONS: dict[str, dict[str, str]] = {
    "reference_replan": {
        "sensing": "the measured attitude bias trips its error trigger from the first step, so "
        "every episode re-plans the whole maneuver (about 4 s of SLSQP each) and again while "
        "the bias persists: a level of 20 episodes took 74 s at 0.25 deg and 210 s at 1 deg"
        + _OVER_BUDGET,
        "fault": "with a gimbal stuck the plan cannot be followed: it re-plans every 10-15 s "
        "to the end of every episode (12-13 times at a 75 s lead), 20-120 s per level"
        + _OVER_BUDGET,
    },
}
"""Policy -> family -> why the default run leaves that family out for it (a policy named
explicitly, ``--policy NAME``, runs on every family)."""

CLASSICAL_DESCRIPTIONS = {
    "reference": "the paper's controller: its open-loop plan (Eq. 8) tracked by the Lyapunov "
    "law (Eq. 18) with null motion (Eq. 19)",
    "reference_replan": "the same, re-planning from the measured state when the tracking error "
    "or m crosses a threshold",
    "reference_no_null": "the paper's controller without null motion",
    "pinv": "Eq. (18) regulator (saturated body rate), Moore-Penrose pseudoinverse steering",
    "sr": "Eq. (18) regulator, singularity-robust inverse",
    "gsr": "Eq. (18) regulator, generalized singularity-robust inverse",
    "gradient": "Eq. (18) regulator, local gradient null motion",
    "sda": "Eq. (18) regulator, singular direction avoidance",
    "gsr_tuned": "Eq. (18) regulator with GSR and the gains tuned per family "
    "(`baselines.families.TUNED_GAINS`)",
}


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """A policy of the benchmark: how to build it for a family level and where it acts.

    ``build(family, level, config)`` returns the policy for that level; ``config`` is
    the config of the env it acts in (``env_id`` with :meth:`env_kwargs`), whose
    ``spacecraft`` and ``cluster`` are the nominal model whatever the task features draw.
    ``base_kwargs``: env kwargs of the policy's own env (an agent's training kwargs),
    under the family's.
    """

    name: str
    kind: str
    """``"classical"``, ``"agent"`` or ``"custom"``."""
    env_id: str
    build: Callable[[Family, float, Any], Policy]
    base_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str | None = None
    description: str = ""
    excluded: dict[str, str] = dataclasses.field(default_factory=dict)
    """Family -> why this policy does not run on it."""

    def env_kwargs(self, family: Family, level: float) -> dict[str, Any]:
        """The env kwargs this policy acts with on a family level."""
        return {**self.base_kwargs, **family.kwargs(level)}


def classical_spec(name: str) -> PolicySpec:
    """The classical policy ``name`` of :data:`baselines.families.CLASSICAL`."""
    if name not in CLASSICAL:
        raise ValueError(
            f"policy: unknown classical policy {name!r}; known: {', '.join(CLASSICAL)}"
        )
    return PolicySpec(
        name,
        "classical",
        CLASSICAL_ENV_ID,
        lambda family, level, config: classical_policy(name, family, level, CLASSICAL_ENV_ID),
        description=CLASSICAL_DESCRIPTIONS.get(name, ""),
    )


def agent_spec(
    path: str | os.PathLike[str], name: str | None = None, trust: bool = False
) -> PolicySpec:
    """A trained agent acting in its own env id: an agent directory in the safe format,
    or, with ``trust`` (they are unpickled), SB3's own files whose run records the env
    (a ``cmg-gym train`` run, an RL Zoo run directory or one of their zips)."""
    from training.agents import load_policy

    p = Path(path)
    if not p.exists():
        raise ValueError(f"policy: no such agent directory {str(p)!r}")
    trained = load_policy.trained_env(p)
    if trained is None:
        raise ValueError(
            f"policy: {p} records no training env (env id and env kwargs): convert it with "
            f"`cmg-gym export {p} --trust --out DIR --env-id ID --env-kwarg scenario=NAME` "
            "and benchmark DIR"
        )
    env_id, kwargs = trained
    dropped = {k for k in PROTOCOL_KWARGS if k in kwargs}
    base = {k: v for k, v in kwargs.items() if k != "scenario" and k not in dropped}

    def build(family: Family, level: float, config: Any) -> Policy:
        allowed = set(family.kwargs(level)) | dropped
        with warnings.catch_warnings():
            # The differences allowed here are the benchmark's point; recorded per result.
            from training.agents import EnvMismatchWarning

            warnings.simplefilter("ignore", EnvMismatchWarning)
            return load_policy(p, config, allow_env_mismatch=allowed, trust=trust)

    label = name or (p.name if p.name not in ("best", "run") else p.parent.name)
    trained_on = kwargs.get("scenario", "?")
    try:
        source = str(p.resolve().relative_to(Path.cwd()))
    except ValueError:  # outside the working directory
        source = str(p.resolve())
    return PolicySpec(
        label, "agent", env_id, build, base, source, f"agent trained in {env_id} on `{trained_on}`"
    )


def resolve_policy(spec: str | PolicySpec, trust: bool = False) -> PolicySpec:
    """A ``--policy`` argument as a :class:`PolicySpec`: a classical name or an agent path
    (``trust``: SB3's own files too)."""
    if isinstance(spec, PolicySpec):
        return spec
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"policy: expected a classical name or an agent path, got {spec!r}")
    if spec in CLASSICAL:
        return classical_spec(spec)
    if not Path(spec).exists():
        raise ValueError(
            f"policy: {spec!r} is neither a classical policy ({', '.join(CLASSICAL)}) nor an "
            "existing agent directory"
        )
    return agent_spec(spec, trust=trust)


def resolve_families(names: Sequence[str] | None) -> list[Family]:
    """The families named (default: all, in :data:`baselines.families.FAMILIES` order)."""
    if names is None:
        return list(FAMILIES.values())
    if isinstance(names, str) or not names:
        raise ValueError(f"families: expected a non-empty list of names, got {names!r}")
    unknown = [n for n in names if n not in FAMILIES]
    if unknown:
        raise ValueError(f"family: unknown {unknown}; known: {', '.join(FAMILIES)}")
    return [FAMILIES[n] for n in dict.fromkeys(names)]


def _acting_config(spec: PolicySpec, family: Family, level: float) -> Any:
    if spec.kind == "classical":
        return family.config(level, spec.env_id)
    from training.agents import acting_env

    return acting_env(
        spec.env_id, {"scenario": family.scenario, **spec.env_kwargs(family, level)}
    ).config


def run_level(
    spec: PolicySpec, family: Family, level: float, episodes: int, seed: int
) -> dict[str, Any]:
    """One job: ``spec``'s policy on one family level, ``episodes`` episodes from ``seed``.

    Returns the benchmark's result entry (:data:`METRICS`, the full aggregate, each
    episode's success, wall time); an exception while building or evaluating the policy
    gives ``status = "failed"`` with its message and no metrics.
    """
    start = time.monotonic()
    kwargs = spec.env_kwargs(family, level)
    entry: dict[str, Any] = {
        "policy": spec.name,
        "family": family.name,
        "level": float(level),
        "env_id": spec.env_id,
        "env_kwargs": kwargs,
        "episodes": int(episodes),
        "seed": int(seed),
    }
    try:
        policy = spec.build(family, level, _acting_config(spec, family, level))
        options = family.options(level, episodes) if family.options is not None else None
        result = evaluate(
            policy, family.scenario, episodes, seed, env_kwargs=kwargs, options=options,
            progress=False, policy_name=spec.name, env_id=spec.env_id,
        )  # fmt: skip
    except Exception as exc:  # a policy that cannot act on a level is a result, not a crash
        entry.update(
            status="failed",
            error=f"{type(exc).__name__}: {exc}",
            wall_time_s=time.monotonic() - start,
            **{key: None for _, key in METRICS},
        )
        return entry
    a = result.aggregate
    entry.update(
        status="ok",
        error=None,
        wall_time_s=time.monotonic() - start,
        **{key: a[src] for src, key in METRICS},
        env_mismatch=sorted(getattr(policy, "env_mismatch", {})),
        aggregate=a,
        episode_success=[e["success"] for e in result.episodes],
    )
    return entry


# -- the summary: where each policy breaks ------------------------------------------------------


def _success(entry: dict[str, Any] | None) -> float:
    """Success rate of a result entry; a failed (raised) job counts as 0."""
    if entry is None or entry["status"] != "ok":
        return 0.0
    return float(entry["success_rate"])


def _index(report: dict[str, Any]) -> dict[tuple[str, str, float], dict[str, Any]]:
    return {(r["policy"], r["family"], float(r["level"])): r for r in report["results"]}


def where_it_breaks(report: dict[str, Any]) -> dict[str, Any]:
    """Where each policy breaks, from a benchmark result dict.

    ``report`` needs ``families`` (name -> ``{"levels": [...]}``, easiest first),
    ``policies`` (name -> ``{"kind": ...}``) and ``results`` (entries with ``policy``,
    ``family``, ``level``, ``status`` and ``success_rate``). Returns ``by_policy``:
    policy -> family -> ``below_100_level`` / ``below_50_level`` (the first level, in
    the family's order, whose success rate is below 100% / 50%; ``None`` if none;
    a failed job counts as 0%) and ``failed_levels``; and ``every_classical_fails``:
    the families in which every classical policy drops below 100% at some level, each
    with ``first_level_all_below_100`` (the first level where all of them are below
    100% at once, or ``None``); and ``no_success_levels``: the family levels at which no
    policy succeeds in a single episode.
    """
    index = _index(report)
    by_policy: dict[str, dict[str, dict[str, Any]]] = {}
    for name in report["policies"]:
        by_policy[name] = {}
        for fam, info in report["families"].items():
            levels = [float(x) for x in info["levels"]]
            present = [lv for lv in levels if (name, fam, lv) in index]
            if not present:
                continue
            rates = {lv: _success(index[(name, fam, lv)]) for lv in present}
            by_policy[name][fam] = {
                "below_100_level": next((lv for lv in present if rates[lv] < 1.0), None),
                "below_50_level": next((lv for lv in present if rates[lv] < 0.5), None),
                "failed_levels": [lv for lv in present if index[(name, fam, lv)]["status"] != "ok"],
            }
    classical = [n for n, p in report["policies"].items() if p["kind"] == "classical"]
    every = []
    for fam, info in report["families"].items():
        runs = [n for n in classical if fam in by_policy[n]]
        if not runs or any(by_policy[n][fam]["below_100_level"] is None for n in runs):
            continue
        levels = [float(x) for x in info["levels"]]
        together = next(
            (
                lv
                for lv in levels
                if all((n, fam, lv) in index and _success(index[(n, fam, lv)]) < 1.0 for n in runs)
            ),
            None,
        )
        every.append(
            {
                "family": fam,
                "first_level_all_below_100": together,
                "policies": {n: by_policy[n][fam]["below_100_level"] for n in runs},
            }
        )
    unsolved = [
        {"family": fam, "level": lv}
        for fam, info in report["families"].items()
        for lv in (float(x) for x in info["levels"])
        if not any(_success(index.get((n, fam, lv))) > 0 for n in report["policies"])
    ]
    return {"by_policy": by_policy, "every_classical_fails": every, "no_success_levels": unsolved}


def agent_wins(report: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Family levels where a non-classical policy beats every classical one.

    ``wins``: its success rate is higher than every classical policy's at that level,
    with a median final error no larger and a min m (over episodes) no smaller than each
    of theirs (a classical policy that raised there is beaten). ``success_only``: a
    higher success rate than every classical policy, but worse pointing or margin than
    one of them.
    """
    index = _index(report)
    classical = [n for n, p in report["policies"].items() if p["kind"] == "classical"]
    others = [n for n, p in report["policies"].items() if p["kind"] != "classical"]
    wins, success_only = [], []
    for name in others:
        for fam, info in report["families"].items():
            for lv in (float(x) for x in info["levels"]):
                mine = index.get((name, fam, lv))
                if mine is None or mine["status"] != "ok":
                    continue
                rivals = [index[(c, fam, lv)] for c in classical if (c, fam, lv) in index]
                if not rivals or any(_success(mine) <= _success(r) for r in rivals):
                    continue
                worse = [
                    r["policy"]
                    for r in rivals
                    if r["status"] == "ok"
                    and (
                        mine["final_error_deg_median"] > r["final_error_deg_median"]
                        or mine["min_singularity_measure_min"] < r["min_singularity_measure_min"]
                    )
                ]
                best = max(rivals, key=_success)
                row = {
                    "policy": name,
                    "family": fam,
                    "level": lv,
                    "success_rate": mine["success_rate"],
                    "settling_time_s_median": mine.get("aggregate", {}).get(
                        "settling_time_s_median"
                    ),
                    "best_classical": best["policy"],
                    "best_classical_success_rate": _success(best),
                    "best_classical_settling_time_s_median": (best.get("aggregate") or {}).get(
                        "settling_time_s_median"
                    ),
                    "worse_pointing_or_margin_than": worse,
                }
                for key in ("final_gimbal_drift_deg_median", "gimbal_effort_rad2_per_s_mean"):
                    theirs = [
                        r[key] for r in rivals if r["status"] == "ok" and r.get(key) is not None
                    ]
                    row[key] = mine.get(key)
                    row[f"classical_{key}_range"] = [min(theirs), max(theirs)] if theirs else None

                (success_only if worse else wins).append(row)
    return {"wins": wins, "success_only": success_only}


# -- the run ------------------------------------------------------------------------------------


def _policies(
    classical: Sequence[str] | None,
    agents: bool | Sequence[str | os.PathLike[str]] | None,
    policies: Sequence[str | PolicySpec] | None,
    quick: bool,
    trust: bool = False,
) -> list[PolicySpec]:
    if classical is not None:
        specs = [classical_spec(n) for n in classical]
    else:
        specs = [
            dataclasses.replace(classical_spec(n), excluded=DEFAULT_EXCLUSIONS.get(n, {}))
            for n in (QUICK_CLASSICAL if quick else CLASSICAL)
        ]
    if agents is None:
        agents = not quick
    if agents is True:
        from training.agents import shipped_agents

        specs += [agent_spec(p) for p in shipped_agents()]
    elif agents is not False:
        specs += [agent_spec(p, trust=trust) for p in agents]
    specs += [resolve_policy(p, trust) for p in policies or ()]
    unique: dict[str, PolicySpec] = {}
    for s in specs:
        if s.name in unique:
            if (unique[s.name].kind, unique[s.name].source) != (s.kind, s.source):
                raise ValueError(
                    f"policy: two policies named {s.name!r} ({unique[s.name].source or 'classical'} "
                    f"and {s.source or 'classical'}); pass PolicySpec(name=...) to tell them apart"
                )
            if s.excluded:
                continue
        # Named again explicitly (no exclusions): it runs on every family.
        unique[s.name] = s
    if not unique:
        raise ValueError("policy: nothing to benchmark (no classical policy, agent or --policy)")
    return list(unique.values())


def benchmark(
    families: Sequence[str] | None = None,
    policies: Sequence[str | PolicySpec] | None = None,
    *,
    classical: Sequence[str] | None = None,
    agents: bool | Sequence[str | os.PathLike[str]] | None = None,
    episodes: int | None = None,
    seed: int = DEFAULT_SEED,
    quick: bool = False,
    out: str | os.PathLike[str] | None = "benchmark",
    figures_dir: str | os.PathLike[str] | None = None,
    json_path: str | os.PathLike[str] | None = None,
    progress: bool = True,
    command: str | None = None,
    trust: bool = False,
) -> dict[str, Any]:
    """Run every policy on every level of every family; write the report and figures.

    ``families``: names (default all). Policies: ``classical`` names (default
    :data:`~baselines.families.CLASSICAL`, with ``quick`` :data:`QUICK_CLASSICAL`),
    ``agents`` (``True``: the shipped agents, ``False``: none, or agent paths; default
    ``True`` unless ``quick``), then ``policies`` (classical names, agent paths or
    :class:`PolicySpec`). ``episodes`` per level (default 20, with ``quick`` 4), episode
    ``i`` seeded ``seed + i``; ``quick`` runs each family's ``quick_levels``. ``out``:
    where ``BENCHMARK.md`` goes (``None``: no report, no figures); ``figures_dir``:
    the PNGs (default ``out``). ``trust``: agent paths may be SB3's own files (they are
    unpickled). Returns the result dict (also written to ``json_path``).
    """
    start = time.monotonic()
    load_start = os.getloadavg()
    fams = resolve_families(families)
    specs = _policies(classical, agents, policies, quick, trust)
    n = episodes if episodes is not None else (QUICK_EPISODES if quick else DEFAULT_EPISODES)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"episodes: must be an integer >= 1, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
    levels = {f.name: tuple(f.quick_levels or f.levels) if quick else f.levels for f in fams}
    jobs = [
        (s, f, lv) for s in specs for f in fams if f.name not in s.excluded for lv in levels[f.name]
    ]
    threads = _one_torch_thread() if any(s.kind != "classical" for s in specs) else None
    results = []
    try:
        bar = tqdm(jobs, desc="benchmark", unit="job", disable=not progress)
        for spec, fam, lv in bar:
            bar.set_postfix_str(f"{spec.name} on {fam.name} {lv:g}")
            results.append(run_level(spec, fam, lv, int(n), int(seed)))
    finally:
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
    report: dict[str, Any] = {
        "command": command if command is not None else shlex.join(["cmg-gym", *sys.argv[1:]]),
        "seed": int(seed),
        "episodes": int(n),
        "quick": bool(quick),
        "families": {
            f.name: {
                "description": f.description,
                "parameter": f.parameter,
                "scenario": f.scenario,
                "base_kwargs": f.base_kwargs,
                "levels": list(levels[f.name]),
            }
            for f in fams
        },
        "policies": {
            s.name: {
                "kind": s.kind,
                "env_id": s.env_id,
                "source": s.source,
                "description": s.description,
                "base_kwargs": s.base_kwargs,
                "wall_time_s": sum(r["wall_time_s"] for r in results if r["policy"] == s.name),
                "failed_jobs": sum(r["status"] != "ok" for r in results if r["policy"] == s.name),
                "excluded_families": {f: why for f, why in s.excluded.items() if f in levels},
            }
            for s in specs
        },
        "results": results,
    }
    report["where_it_breaks"] = where_it_breaks(report)
    report["agent_wins"] = agent_wins(report)
    report["load_average_start"] = list(load_start)
    report["load_average_end"] = list(os.getloadavg())
    report["wall_time_s"] = time.monotonic() - start
    if out is not None:
        out_dir = Path(out)
        fig_dir = Path(figures_dir) if figures_dir is not None else out_dir
        figures = {f.name: fig_dir / f"benchmark_{f.name}.png" for f in fams}
        for fam in fams:
            plot_family(report, fam.name, figures[fam.name])
        report["figures"] = {k: str(v) for k, v in figures.items()}
        report["report"] = str(out_dir / "BENCHMARK.md")
        links = {k: os.path.relpath(v, out_dir) for k, v in figures.items()}
        json_link = os.path.relpath(json_path, out_dir) if json_path is not None else None
        write_text(out_dir / "BENCHMARK.md", report_text(report, links, json_link))
    if json_path is not None:
        write_json(json_path, report)
    return report


def _one_torch_thread() -> int:
    # Agents act on 20 observations at a time: torch's threads only fight over the cores
    # with the batched env (measured: a SAC level 0.8 s on one thread, 2-4 s on two).
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    return threads


# -- report and figures -------------------------------------------------------------------------


def _num(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    v = float(value)
    if v != 0 and (abs(v) < 10**-digits or abs(v) >= 1e4):
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}" if abs(v) < 1 else f"{v:.{digits + 1}g}"


def _level(value: float | None) -> str:
    return "-" if value is None else f"{value:g}"


def _cell(entry: dict[str, Any] | None) -> str:
    if entry is None:
        return ""
    if entry["status"] != "ok":
        return "raised"
    return f"{100 * entry['success_rate']:.0f}% / {_num(entry['min_singularity_measure_min'])}"


def family_table(report: dict[str, Any], family: str) -> str:
    """Policy x level of one family: success rate / min m (over episodes), as markdown."""
    index = _index(report)
    info = report["families"][family]
    levels = [float(x) for x in info["levels"]]
    head = "| policy | " + " | ".join(f"{info['parameter']} = {lv:g}" for lv in levels) + " |"
    lines = [head, "|" + "---|" * (len(levels) + 1)]
    for name, pol in report["policies"].items():
        if family in pol.get("excluded_families", {}):
            lines.append(f"| {name} | " + " | ".join("not run" for _ in levels) + " |")
        elif any((name, family, lv) in index for lv in levels):
            cells = [_cell(index.get((name, family, lv))) for lv in levels]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _breaks_cell(report: dict[str, Any], name: str, family: str) -> str:
    b = report["where_it_breaks"]["by_policy"][name].get(family)
    if b is not None:
        return f"{_level(b['below_100_level'])} / {_level(b['below_50_level'])}"
    return "not run" if family in report["policies"][name].get("excluded_families", {}) else ""


def breaks_table(report: dict[str, Any]) -> str:
    """Policy x family: the first level below 100% and below 50% success, as markdown."""
    fams = list(report["families"])
    lines = ["| policy | " + " | ".join(fams) + " |", "|" + "---|" * (len(fams) + 1)]
    for name in report["policies"]:
        cells = [_breaks_cell(report, name, fam) for fam in fams]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_text(report: dict[str, Any]) -> str:
    """The human summary: where each policy breaks, per family, and each policy's wall time."""
    fams = list(report["families"])
    width = max(len(n) for n in report["policies"])
    cols = [max(len(f), 11) for f in fams]
    lines = [
        "first level below 100% / below 50% success ('-': never), per family:",
        " " * width
        + "  "
        + "  ".join(f.ljust(c) for f, c in zip(fams, cols, strict=True))
        + "  wall (s)",
    ]
    for name, pol in report["policies"].items():
        cells = [_breaks_cell(report, name, f).ljust(c) for f, c in zip(fams, cols, strict=True)]

        lines.append(f"{name.ljust(width)}  " + "  ".join(cells) + f"  {pol['wall_time_s']:.1f}")
    every = report["where_it_breaks"]["every_classical_fails"]
    lines.append(
        "every classical policy fails some episodes in: "
        + (", ".join(e["family"] for e in every) if every else "no family")
    )
    unsolved = report["where_it_breaks"]["no_success_levels"]
    lines.append(
        "no policy succeeds in any episode at: "
        + (", ".join(f"{u['family']} {u['level']:g}" for u in unsolved) if unsolved else "-")
    )
    wins = report["agent_wins"]["wins"]
    lines.append(
        "a non-classical policy beats every classical one at equal or better pointing and margin: "
        + (
            ", ".join(f"{w['policy']} on {w['family']} {w['level']:g}" for w in wins)
            if wins
            else "nowhere"
        )
    )
    lines.append(f"total wall time {report['wall_time_s']:.0f} s")
    return "\n".join(lines)


def _grouped(
    names: list[str], by: dict[str, Any], family: str, key: str, levels: list[float]
) -> str:
    """``"1 (a, b), 3 (c)"``: the policies grouped by their ``key`` level, easiest first."""
    groups: dict[float, list[str]] = {}
    for n in names:
        lv = by[n][family][key]
        if lv is not None:
            groups.setdefault(float(lv), []).append(n)
    order = [float(x) for x in levels]
    return ", ".join(f"{lv:g} ({', '.join(groups[lv])})" for lv in sorted(groups, key=order.index))


def _win_text(w: dict[str, Any]) -> str:
    settle = w.get("settling_time_s_median")
    rival = w.get("best_classical_settling_time_s_median")
    text = (
        f"`{w['policy']}` on {w['family']} {w['level']:g} ({100 * w['success_rate']:.0f}% "
        f"against at most {100 * w['best_classical_success_rate']:.0f}% for a classical policy"
    )
    if settle is not None:
        text += f"; median settling time {settle:.0f} s"
        if rival is not None:
            text += f", `{w['best_classical']}` in {rival:.0f} s"
    for key, what, unit in (
        ("final_gimbal_drift_deg_median", "gimbal drift", " deg"),
        ("gimbal_effort_rad2_per_s_mean", "effort", " rad^2/s"),
    ):
        span = w.get(f"classical_{key}_range")
        if w.get(key) is not None and span is not None:
            text += f"; {what} {_num(w[key])}{unit} against {_num(span[0])}-{_num(span[1])}{unit}"
    return text + ")"


def _family_clause(names: list[str], by: dict[str, Any], family: str, levels: list[float]) -> str:
    holds = [n for n in names if by[n][family]["below_100_level"] is None]
    if len(holds) == len(names):
        return "100% at every level"
    text = "below 100% first at " + _grouped(names, by, family, "below_100_level", levels)
    below_50 = _grouped(names, by, family, "below_50_level", levels)
    if below_50:
        text += ", below 50% first at " + below_50
    if holds:
        text += ", 100% at every level: " + ", ".join(holds)
    return text


def _findings(report: dict[str, Any]) -> list[str]:
    """Headline sentences of the report, from the numbers."""
    by = report["where_it_breaks"]["by_policy"]
    policies = report["policies"]
    classical = [n for n, p in policies.items() if p["kind"] == "classical"]
    families = report["families"]
    nominal_fail = [
        n
        for n in policies
        if by[n]
        and all(b["below_100_level"] == float(families[f]["levels"][0]) for f, b in by[n].items())
    ]
    lines = []
    if nominal_fail:
        lines.append(
            "- " + ", ".join(f"`{n}`" for n in nominal_fail) + " already fail the nominal "
            "task (level 0) of every family; they are left out of the lines below."
        )
    others = [n for n, p in policies.items() if p["kind"] != "classical" and n not in nominal_fail]
    for fam, info in families.items():
        parts = []
        for label, group in (("classical", classical), ("agents", others)):
            ran = [n for n in group if fam in by[n]]
            if ran:
                parts.append(f"{label}: " + _family_clause(ran, by, fam, info["levels"]))
        text = f"- **{fam}** ({info['parameter']}): " + "; ".join(parts)
        raised = [n for n in policies if fam in by[n] and by[n][fam]["failed_levels"]]
        if raised:
            text += "; raised (counted as 0%): " + ", ".join(
                f"{n} at {', '.join(f'{lv:g}' for lv in by[n][fam]['failed_levels'])}"
                for n in raised
            )
        lines.append(text + ".")
    lines.append("")
    every = report["where_it_breaks"]["every_classical_fails"]
    if not classical:
        lines.append("No classical policy ran.")
    elif every:
        for e in every:
            together = e["first_level_all_below_100"]
            absent = [n for n in classical if n not in e["policies"]]
            lines.append(
                f"- Every classical policy fails a fraction of the episodes on **{e['family']}**"
                + (f" (of those run on it; not run: {', '.join(absent)})" if absent else "")
                + (
                    f", all of them at one level first at {together:g}"
                    if together is not None
                    else " (at different levels, never all at one level)"
                )
                + "."
            )
    else:
        lines.append(
            "No family makes every classical policy fail: on each, at least one of them "
            "succeeds in every episode of every level."
        )
    unsolved = report["where_it_breaks"]["no_success_levels"]
    if unsolved:
        lines += [
            "",
            "No policy succeeds in a single episode at: "
            + ", ".join(f"{u['family']} {u['level']:g}" for u in unsolved)
            + ".",
        ]
    lines.append("")
    wins = report["agent_wins"]

    others = [n for n, p in policies.items() if p["kind"] != "classical"]
    if not others:
        lines.append("No agent ran.")
    elif wins["wins"]:
        lines.append(
            "A non-classical policy beats every classical one (higher success, median final "
            "error no larger, min m no smaller) at: "
            + "; ".join(_win_text(w) for w in wins["wins"])
            + "."
        )
    else:
        lines.append(
            "No agent (or other non-classical policy) beats every classical policy on any "
            "family level with a higher success rate at equal or better "
            "pointing (median final error) and margin (min m)."
        )
    if wins["success_only"]:
        lines.append("")
        lines.append(
            "Higher success than every classical policy, but worse pointing or margin than "
            "some: "
            + "; ".join(
                _win_text(w)[:-1]
                + f"; worse than {', '.join(f'`{c}`' for c in w['worse_pointing_or_margin_than'])})"
                for w in wins["success_only"]
            )
            + "."
        )
    return lines


def _tuned_text(family: str) -> str:
    if family == "agile":
        return "momentum budget 0.35 x 150 / T of capacity (at most 0.9)"
    gains = TUNED_GAINS.get(family, {})
    return ", ".join(f"{k} = {v:g}" for k, v in gains.items()) or "the paper's gains"


def report_text(
    report: dict[str, Any], figures: dict[str, str], json_link: str | None = None
) -> str:
    """``BENCHMARK.md``; ``figures``: family -> the PNG's path relative to the report."""
    n, seed = report["episodes"], report["seed"]
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    load = report["load_average_start"][0]
    policies = report["policies"]
    lines = [
        "# cmg-gym benchmark: where classical steering breaks",
        "",
        f"Produced by `{report['command']}` in {report['wall_time_s']:.0f} s ({when}; 1-min "
        f"load average {load:.1f} at the start on this 2-core machine)"
        + (f"; every number is in [`{json_link}`]({json_link})." if json_link else "."),
        "",
        f"{len(report['families'])} task families, each varying one difficulty from the "
        "nominal task (level 0, the "
        "first column). Every policy runs every level on the same held-out seeds: "
        f"{n} episodes per level, episode i seeded {seed} + i"
        + (" (`--quick`: the families' quick levels only)" if report["quick"] else "")
        + ". Each cell of the tables is `success rate / min m` (the smallest singularity "
        "measure over all episodes of the level); `raised`: the policy could not act on "
        "that level (its message is in the JSON) and counts as 0% success. With "
        f"{n} episodes a success rate is known to about +-{100 * np.sqrt(0.25 / n):.0f} "
        "points (one binomial sigma at 50%).",
        "",
        "## Findings",
        "",
        *_findings(report),
        "",
        "## Where each policy breaks",
        "",
        "The first level at which the success rate drops below 100% / below 50% ('-': "
        "never, within the levels run).",
        "",
        breaks_table(report),
        "",
        "## The families",
        "",
        "| family | what varies | difficulty | levels | scenario | `gsr_tuned` |",
        "|---|---|---|---|---|---|",
    ]
    for name, info in report["families"].items():
        base = ", ".join(f"{k} = {v}" for k, v in info["base_kwargs"].items())
        lines.append(
            f"| {name} | {info['description']} | {info['parameter']} | "
            f"{', '.join(f'{lv:g}' for lv in info['levels'])} | `{info['scenario']}`"
            + (f" ({base})" if base else "")
            + f" | {_tuned_text(name)} |"
        )
    lines += [
        "",
        "## Policies",
        "",
        f"Classical policies act in `{CLASSICAL_ENV_ID}` (the numbers here do not depend on "
        "the env version) and know only the nominal model; on `agile` the reference "
        "controllers track the paper's slew re-planned (Eq. 8) for the maneuver time. No "
        "policy is told what a task feature draws: the classical laws steer all four gimbals "
        "even when one is stuck, except `pinv_fdi`, which detects a stuck gimbal from its "
        "observations and steers with the other three. Each agent acts in the env it was "
        "trained in, with the family's env kwargs on top; the agents were trained on the "
        "nominal task, except `ppo_v1_dr_*` (domain randomization over the model, sensing, "
        "disturbance and actuator families, `training/configs/ppo_v1_dr.yml`; never a "
        "fault).",
        "",
        "| policy | kind | env | what | wall (s) |",
        "|---|---|---|---|---|",
    ]
    for name, p in policies.items():
        lines.append(
            f"| {name} | {p['kind']} | {p['env_id']} | {p['description']} | "
            f"{p['wall_time_s']:.1f} |"
        )
    excluded = [
        f"`{name}` is not run on {fam} by default: {why}."
        for name, p in policies.items()
        for fam, why in p.get("excluded_families", {}).items()
    ]
    if excluded:
        lines += ["", *(f"- {e}" for e in excluded)]
    for name, info in report["families"].items():
        what = info["description"][:1].upper() + info["description"][1:]
        lines += ["", f"## {name}", "", f"{what}.", "", family_table(report, name)]
        if name in figures:
            lines += ["", f"![{name}]({figures[name]})"]
    lines += ["", *protocol_text(report)]
    return "\n".join(lines) + "\n"


def protocol_text(report: dict[str, Any]) -> list[str]:
    """The protocol section: what a new method runs to be placed on these maps."""
    return [
        "## Protocol",
        "",
        "To place a new method on these maps, run it on exactly this grid:",
        "",
        "- **Families and levels**: all seven families of `baselines.families.FAMILIES`, every "
        "level of each (the table above; level 0 is the nominal task). Each level is "
        "`family.kwargs(level)` as env keyword arguments on `family.scenario`, with the "
        "per-episode reset options `family.options(level, episodes)` where the family has "
        "them (`yaw_offset`).",
        f"- **Seeds**: {DEFAULT_EPISODES} episodes per level, episode i reset with seed "
        f"{DEFAULT_SEED} + i (held out: trainings use small seeds), through "
        "`baselines.evaluation.evaluate` (the batched env; sub-env i seeded so is the single "
        "env seeded so).",
        "- **Success**: at the end of the episode (the horizon: 200 s, or T + 50 s on "
        "`agile`) the true pointing error is at most 1 deg and the true body rate at most "
        '1e-3 rad/s (`info["is_success"]`; under `sensing` the truth, not the measurement). '
        "An agent's own training tolerances are not used.",
        "- **Metrics** per level: success rate; final pointing error (deg), median and 95th "
        "percentile over episodes; min m, the smallest normalized singularity measure "
        "`det(Cn Cn^T)` over each episode (initial state included), its minimum and median "
        "over episodes; gimbal drift, `|wrap(sigma_end - sigma_0)|` (2-norm over the four "
        "gimbals, deg), median; effort, `sum |sigma_dot|^2 dt` of the applied rates "
        "(rad^2/s), mean; and the wall time. A method that raises on a level scores 0% there.",
        "- **Command**: a trained agent in the safe format (an agent directory with "
        "`agent.json`, e.g. from `cmg-gym train`): `cmg-gym benchmark --policy PATH` (it acts "
        "in the env id and env kwargs it records, the family's kwargs on top; "
        "`CMGSteering-v0` agents included). Any other controller: a Python object with "
        "SB3's `predict(observation, state=None, episode_start=None, deterministic=True)`, "
        'through `training.benchmark.benchmark(policies=[PolicySpec(name, "custom", '
        "env_id, build)])` with `build(family, level, config) -> policy` (`config`: the "
        "env's config, nominal model).",
        "",
        "Report the JSON's `results` entries (one per policy, family and level) beside ours.",
    ]


def seed_groups(names: Sequence[str], kinds: dict[str, str]) -> dict[str, list[str]]:
    """Plot lines: each classical policy alone, agents grouped by the agent they are a
    seed of (:func:`training.stats.seed_base`: ``ppo_v1_s0``, ``ppo_v1_s1`` -> ``ppo_v1``;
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

    index = _index(report)
    info = report["families"][family]
    levels = np.array([float(x) for x in info["levels"]])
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
        success = np.array([[100 * _success(e) for e in row] for row in entries])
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
                ax.fill_between(levels, low, high, color=color, alpha=0.12, lw=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            axes[0].plot(levels, np.median(success, axis=0) + offsets[k], label=label, **style)
            axes[1].plot(levels, np.nanmedian(measure, axis=0), **style)
        raised = ~ok.all(axis=0)
        if raised.any():
            axes[0].plot(levels[raised], np.median(success, axis=0)[raised] + offsets[k], "x",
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
        info["parameter"] + (" (harder to the right)" if levels[-1] < levels[0] else "")
    )
    positive = levels[levels > 0]
    if positive.size and positive.max() / positive.min() >= 20:
        # Levels spanning decades (disturbance torques): linear near 0, logarithmic above.
        axes[1].set_xscale("symlog", linthresh=float(positive.min()))
        axes[1].set_xlim(levels.min() - 0.2 * positive.min(), 1.15 * levels.max())

    axes[1].set_xticks(levels, [f"{lv:g}" for lv in levels])
    if levels[-1] < levels[0]:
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


# -- the command ---------------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    """Add ``cmg-gym benchmark`` (a plugin of the ``cmg_gym.commands`` group)."""
    p = subparsers.add_parser(
        "benchmark",
        help="every policy on every task family's difficulty levels: where each breaks",
        description=(
            "Evaluate the classical policies, the shipped agents and any --policy on every "
            "level of every task family (baselines.families) on held-out seeds; write "
            "BENCHMARK.md and one figure per family, and print where each policy breaks."
        ),
    )
    p.add_argument(
        "--family", action="append", default=None, metavar="NAME",
        help=f"a family to run (repeatable; default all: {', '.join(FAMILIES)})",
    )  # fmt: skip
    p.add_argument(
        "--policy", action="append", default=None, metavar="NAME_OR_PATH",
        help="a classical policy name or an agent directory to add (repeatable)",
    )  # fmt: skip
    p.add_argument(
        "--agents", action=argparse.BooleanOptionalAction, default=None,
        help="include the shipped agents of training/pretrained (default: yes, but not with --quick)",
    )  # fmt: skip
    p.add_argument(
        "--episodes", type=int, default=None,
        help=f"episodes per level (default {DEFAULT_EPISODES}; {QUICK_EPISODES} with --quick)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help="episode i uses seed + i")
    p.add_argument(
        "--quick", action="store_true",
        help=f"quick levels, {QUICK_EPISODES} episodes, classical {', '.join(QUICK_CLASSICAL)} (CI)",
    )  # fmt: skip
    p.add_argument(
        "--out", default="benchmark", help="where BENCHMARK.md goes (default benchmark/)"
    )
    p.add_argument("--figures-dir", default=None, help="where the PNGs go (default --out)")
    p.add_argument("--json", default=None, metavar="PATH", help="write every number here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--trust", action="store_true",
        help="also load agents from SB3's own files (zips, pickles: they can run code), "
        "e.g. an RL Zoo run directory; only files you made yourself",
    )  # fmt: skip
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    report = benchmark(
        families=args.family,
        policies=args.policy,
        agents=args.agents,
        episodes=args.episodes,
        seed=args.seed,
        quick=args.quick,
        out=args.out,
        figures_dir=args.figures_dir,
        json_path=args.json,
        progress=not args.no_progress,
        trust=args.trust,
    )
    print(summary_text(report))
    print(f"report: {report['report']}")
    if args.json:
        print(f"json: {args.json}")
    return 0
