"""``cmg-gym benchmark``: every policy on every task family's difficulty levels.

The task families of :mod:`baselines.families` each vary one difficulty (model error,
sensing error, disturbance torque, actuator lag, a stuck gimbal, a shorter maneuver, a
larger initial yaw offset) from the nominal task at level 0. This module runs every
policy on every level of every family through :func:`baselines.evaluation.evaluate`
on held-out seeds (episode ``i`` seeded ``seed + i``, default ``seed`` 2,000,000: the
trainings use small seeds), and reports where each policy breaks: the first level
where its success rate drops below 100% and below 50%.

Each policy acts in its own env id with the family's env kwargs and reset options:

* classical policies (:data:`baselines.families.CLASSICAL` by default, any name of
  :mod:`baselines.registry` with ``--policy``, built for each level by
  :func:`baselines.families.classical_policy` from the nominal model) in
  ``CMGSlew-v1``; the numbers compared here (success, pointing, ``m``, drift, effort)
  do not depend on the env version, only the rewards do;
* a trained agent in the env id it records (``CMGSlew-v0``, ``CMGSlew-v1``, or
  ``CMGSteering-v0`` for a steering agent), with its training env kwargs and the
  family's on top, but for the task features and scenario parameters it was trained
  over (:data:`TRAINED_OVER_KWARGS`: a level's env is the family's, as for the
  classical policies). ``load_policy`` refuses an agent in another env than it was
  trained in; here it may differ in exactly the kwargs the family sets (task features,
  the horizon, the scenario's parameters), those it was trained over, and the success
  rule (:data:`PROTOCOL_KWARGS`, reset to the env's defaults so every policy is scored
  alike);
* any other ``Policy`` (SB3's ``predict``) through a :class:`PolicySpec`.

A job (policy, family, level) that raises, e.g. a plan that cannot be found for a
50 s slew, is recorded as failed with its message and counts as 0% success.

Each job's episodes are split into chunks of ``--chunk-episodes`` (:func:`run_chunk`,
:mod:`baselines.campaign`), run in this process or, with ``--ray``, as Ray tasks
(:mod:`baselines.cluster`), and put back together in episode order (:func:`level_entry`):
the same numbers either way. With an ``--out``, finished chunks are kept in
``<out>/chunks/`` (:class:`ChunkStore`) for ``--resume`` until the campaign completes.

Outputs: the result dict (``--json``), ``BENCHMARK.md`` (the families, a
policy x level table per family, where each policy breaks, the protocol for outside
methods; :mod:`training.evaluation.report`) and one figure per family,
``benchmark_<family>.png`` (:mod:`training.evaluation.plots`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shlex
import shutil
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from baselines.campaign import (
    DEFAULT_CHUNK_EPISODES,
    add_chunk_argument,
    check_chunk_episodes,
    chunks,
    one_blas_thread,
)
from baselines.cluster import RayRunner, RayTarget, Runner, add_ray_argument, runner
from baselines.evaluation import aggregate, evaluate
from baselines.families import CLASSICAL, FAMILIES, Family, classical_policy
from baselines.policy import Policy
from baselines.registry import POLICIES, policy_entry, unknown_policy_reason
from cmg_gym.io import jsonable, read_json_object, write_json, write_text
from cmg_gym.tasks import FEATURES
from training.evaluation.results import (
    CLASSICAL_ENV_ID,
    DEFAULT_EPISODES,
    DEFAULT_SEED,
    classical_rivals,
    result_index,
    success_of,
    win_bars,
)

QUICK_EPISODES = 4
QUICK_CLASSICAL = ("reference", "gsr", "gsr_tuned")
"""The classical policies of ``--quick``."""
PROTOCOL_KWARGS = ("success_attitude_deg", "success_rate", "terminate_on_singularity")
"""Env kwargs that set the success rule and episode end: an agent's training values
are dropped, so it is scored by the env defaults like every other policy."""

TRAINED_OVER_KWARGS = (
    *FEATURES,
    "max_yaw_offset_deg",
    "random_max_angle_deg",
    "random_min_measure",
)
"""Env kwargs of an agent's training env that may differ from a family level's: the task
features it was trained over (domain randomization, a privileged teacher's student) and
the scenario's parameters; the level's env is the family's, for agents as for classical
policies."""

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
    "min_time": {
        name: "it plans the paper's slew for a maneuver time, which only the agile family varies"
        for name in FAMILIES
        if name != "agile"
    },
    **{
        name: {
            "agile": "its model was trained on 150 s maneuvers only; the shorter maneuver "
            "times are outside it (the policy refuses them)",
            "sensing": "the rate noise and bias make the observed total momentum nonzero, "
            "outside the model's domain: every episode falls back to the optimizer (a "
            "LearnedPlanWarning each), so the row would be the optimizer's, not the model's",
        }
        for name in ("learned_plan", "learned_plan_polished")
    },
    "reference_replan": {
        "sensing": "the measured attitude bias trips its error trigger from the first step, so "
        "every episode re-plans the whole maneuver (about 4 s of SLSQP each) and again while "
        "the bias persists: a level of 20 episodes took 74 s at 0.25 deg and 210 s at 1 deg"
        + _OVER_BUDGET,
        "gimbal_motor": "from a 10 N m motor on the gimbal rates fall behind the plan and it "
        "re-plans to the end of every episode: 8 episodes at each level took 430 s" + _OVER_BUDGET,
        "fault": "with a gimbal stuck the plan cannot be followed: it re-plans every 10-15 s "
        "to the end of every episode (12-13 times at a 75 s lead), 20-120 s per level"
        + _OVER_BUDGET,
    },
}
"""Policy -> family -> why the default run leaves that family out for it (a policy named
explicitly, ``--policy NAME``, runs on every family)."""

CLASSICAL_DESCRIPTIONS = {name: entry.description for name, entry in POLICIES.items()}
"""Name -> one-line description of the built-in classical policies (kept for callers; the
descriptions live in :mod:`baselines.registry`)."""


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
    """The classical policy ``name`` (any name of :mod:`baselines.registry`)."""
    description = policy_entry(name).description
    return PolicySpec(
        name,
        "classical",
        CLASSICAL_ENV_ID,
        lambda family, level, config: classical_policy(name, family, level, CLASSICAL_ENV_ID),
        description=description,
    )


def agent_spec(
    path: str | os.PathLike[str], name: str | None = None, trust: bool = False
) -> PolicySpec:
    """A trained agent acting in its own env id: an agent directory in the safe format,
    or, with ``trust`` (they are unpickled), SB3's own files whose run records the env
    (a ``cmg-gym train`` run, an RL Zoo run directory or one of their zips)."""
    from training.agents.loading import load_policy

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
    # what an agent was trained over (task features it was randomized on, the scenario's
    # parameters) is not what it is: each level's env is the family's, as for every policy
    trained_over = {k for k in kwargs if k in TRAINED_OVER_KWARGS}
    base = {
        k: v
        for k, v in kwargs.items()
        if k != "scenario" and k not in dropped and k not in trained_over
    }

    def build(family: Family, level: float, config: Any) -> Policy:
        allowed = set(family.kwargs(level)) | dropped | trained_over
        with warnings.catch_warnings():
            # The differences allowed here are the benchmark's point; recorded per result.
            from training.agents.loading import EnvMismatchWarning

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
    if spec in POLICIES:
        return classical_spec(spec)
    if not Path(spec).exists():
        raise ValueError(f"policy: {unknown_policy_reason(spec)}, nor an existing agent directory")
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
    from training.agents.loading import acting_env

    return acting_env(
        spec.env_id, {"scenario": family.scenario, **spec.env_kwargs(family, level)}
    ).config


def run_chunk(
    spec: PolicySpec,
    family: Family,
    level: float,
    seed: int,
    start: int,
    stop: int,
    options: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Episodes ``start .. stop - 1`` of a job (a policy on a family level), by a new policy.

    ``options``: those episodes' reset options. The task of a campaign, run in this
    process or on a Ray worker. Returns ``{"status": "ok", "episodes": [...],
    "env_mismatch": [...], "wall_time_s": ...}``, or ``status = "failed"`` with the
    ``error`` message when building or evaluating the policy raised.
    """
    began = time.monotonic()
    try:
        with one_blas_thread():
            policy = spec.build(family, level, _acting_config(spec, family, level))
            result = evaluate(
                policy, family.scenario, stop - start, seed + start, options=options,
                env_kwargs=spec.env_kwargs(family, level), progress=False,
                policy_name=spec.name, env_id=spec.env_id,
            )  # fmt: skip
    except Exception as exc:  # a policy that cannot act on a level is a result, not a crash
        return {
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "wall_time_s": time.monotonic() - began,
        }
    return {
        "status": "ok",
        "episodes": result.episodes,
        "env_mismatch": sorted(getattr(policy, "env_mismatch", {})),
        "wall_time_s": time.monotonic() - began,
    }


def job_tasks(
    spec: PolicySpec, family: Family, level: float, episodes: int, seed: int, chunk_episodes: int
) -> list[tuple[Any, ...]]:
    """The :func:`run_chunk` arguments of one job's episode chunks, in episode order
    (:func:`baselines.campaign.chunks`)."""
    options = family.options(level, episodes) if family.options is not None else None
    return [
        (spec, family, level, seed, start, stop, None if options is None else options[start:stop])
        for start, stop in chunks(episodes, chunk_episodes)
    ]


def level_entry(
    spec: PolicySpec,
    family: Family,
    level: float,
    episodes: int,
    seed: int,
    parts: Sequence[dict[str, Any]],
) -> dict[str, Any]:
    """The benchmark's result entry of one job from its chunks (:func:`run_chunk`, in
    episode order): :data:`METRICS`, the full aggregate, each episode's success and the
    wall time (summed over the chunks); ``status = "failed"`` with the first failed
    chunk's message, and no metrics, if any chunk raised."""
    entry: dict[str, Any] = {
        "policy": spec.name,
        "family": family.name,
        "level": float(level),
        "env_id": spec.env_id,
        "env_kwargs": spec.env_kwargs(family, level),
        "episodes": int(episodes),
        "seed": int(seed),
    }
    wall = sum(p["wall_time_s"] for p in parts)
    failed = next((p for p in parts if p["status"] != "ok"), None)
    if failed is not None:
        entry.update(
            status="failed",
            error=failed["error"],
            wall_time_s=wall,
            **{key: None for _, key in METRICS},
        )
        return entry
    done = [e for p in parts for e in p["episodes"]]
    a = aggregate(done)
    entry.update(
        status="ok",
        error=None,
        wall_time_s=wall,
        **{key: a[src] for src, key in METRICS},
        env_mismatch=parts[0]["env_mismatch"],
        aggregate=a,
        episode_success=[e["success"] for e in done],
    )
    return entry


def run_level(
    spec: PolicySpec,
    family: Family,
    level: float,
    episodes: int,
    seed: int,
    chunk_episodes: int = DEFAULT_CHUNK_EPISODES,
) -> dict[str, Any]:
    """One job in this process: ``spec``'s policy on one family level, ``episodes``
    episodes from ``seed`` in chunks of ``chunk_episodes`` (:func:`level_entry`)."""
    tasks = job_tasks(spec, family, level, episodes, seed, chunk_episodes)
    return level_entry(spec, family, level, episodes, seed, [run_chunk(*t) for t in tasks])


class ChunkStore:
    """The finished chunks of a campaign, one JSON file each under ``directory``, so that
    an interrupted campaign run again with ``resume`` runs only the chunks it lacks; the
    store is removed when the campaign completes.

    ``directory/campaign.json`` records the settings the chunks belong to (seed,
    episodes, chunk size, levels, policies); ``resume`` refuses a store of other
    settings. Without ``resume`` the store starts empty. JSON keeps every float exactly
    (shortest repr), so a resumed campaign has the numbers of an uninterrupted one.
    """

    def __init__(self, directory: Path, settings: dict[str, Any], resume: bool) -> None:
        self.directory = directory
        settings = json.loads(json.dumps(jsonable(settings)))
        record = directory / "campaign.json"
        if resume and record.is_file():
            recorded = read_json_object(record, "--resume")
            differ = sorted(
                k for k in set(settings) | set(recorded) if settings.get(k) != recorded.get(k)
            )
            if differ:
                raise ValueError(
                    f"--resume: {directory} holds a campaign with other settings "
                    f"({', '.join(differ)}); run it with those, or without --resume"
                )
        else:
            for old in directory.glob("*/*.json"):
                old.unlink()
            write_json(record, settings)

    def path(self, task: tuple[Any, ...]) -> Path:
        spec, family, level, _, start, stop = task[:6]
        name = re.sub(r"[^A-Za-z0-9._-]", "_", spec.name)
        return self.directory / name / f"{family.name}_{level:g}_{start}-{stop}.json"

    def get(self, task: tuple[Any, ...]) -> dict[str, Any] | None:
        path = self.path(task)
        return read_json_object(path, "--resume") if path.is_file() else None

    def clear(self) -> None:
        """Remove the store: the campaign is complete, nothing is left to resume."""
        shutil.rmtree(self.directory, ignore_errors=True)

    def put(self, task: tuple[Any, ...], part: dict[str, Any]) -> None:
        # Compact: a 10,000-episode campaign keeps ~1e5 of these.
        write_text(self.path(task), json.dumps(jsonable(part), allow_nan=False))


# -- the summary: where each policy breaks ------------------------------------------------------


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
    index = result_index(report)
    by_policy: dict[str, dict[str, dict[str, Any]]] = {}
    for name in report["policies"]:
        by_policy[name] = {}
        for fam, info in report["families"].items():
            levels = [float(x) for x in info["levels"]]
            present = [lv for lv in levels if (name, fam, lv) in index]
            if not present:
                continue
            rates = {lv: success_of(index[(name, fam, lv)]) for lv in present}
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
                if all(
                    (n, fam, lv) in index and success_of(index[(n, fam, lv)]) < 1.0 for n in runs
                )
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
        if not any(success_of(index.get((n, fam, lv))) > 0 for n in report["policies"])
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
    index = result_index(report)
    by_level = classical_rivals(report)
    others = [n for n, p in report["policies"].items() if p["kind"] != "classical"]
    wins, success_only = [], []
    for name in others:
        for (fam, lv), rivals in by_level.items():
            mine = index.get((name, fam, lv))
            if mine is None or mine["status"] != "ok":
                continue
            if not rivals or any(success_of(mine) <= success_of(r) for r in rivals):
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
            best = max(rivals, key=success_of)
            row = {
                "policy": name,
                "family": fam,
                "level": lv,
                "success_rate": mine["success_rate"],
                "settling_time_s_median": mine.get("aggregate", {}).get("settling_time_s_median"),
                "best_classical": best["policy"],
                "best_classical_success_rate": success_of(best),
                "best_classical_settling_time_s_median": (best.get("aggregate") or {}).get(
                    "settling_time_s_median"
                ),
                "worse_pointing_or_margin_than": worse,
            }
            for key in ("final_gimbal_drift_deg_median", "gimbal_effort_rad2_per_s_mean"):
                theirs = [r[key] for r in rivals if r["status"] == "ok" and r.get(key) is not None]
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
        from training.agents.loading import shipped_agents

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
    ray: RayTarget = None,
    chunk_episodes: int = DEFAULT_CHUNK_EPISODES,
    resume: bool = False,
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

    The work is split into tasks of ``chunk_episodes`` episodes of one job (policy,
    family, level; :mod:`baselines.campaign`), run in this process or, with ``ray``
    (``True``: a local Ray instance; or a cluster address), as Ray tasks; the numbers do
    not depend on which. With ``out``, each finished chunk is kept in ``<out>/chunks/``
    until the campaign completes, and ``resume`` runs only the chunks an interrupted run
    of the same settings lacks.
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
    n, seed, chunk_episodes = int(n), int(seed), check_chunk_episodes(chunk_episodes)
    if resume and out is None:
        raise ValueError("--resume: needs --out, the directory of the campaign to continue")
    levels = {f.name: tuple(f.quick_levels or f.levels) if quick else f.levels for f in fams}
    jobs = [
        (s, f, lv) for s in specs for f in fams if f.name not in s.excluded for lv in levels[f.name]
    ]
    settings = {
        "seed": seed, "episodes": n, "chunk_episodes": chunk_episodes, "levels": levels,
        "policies": [[s.name, s.kind, s.env_id, s.source, s.base_kwargs] for s in specs],
    }  # fmt: skip
    store = ChunkStore(Path(out) / "chunks", settings, resume) if out is not None else None
    threads = _one_torch_thread() if any(s.kind != "classical" for s in specs) else None
    try:
        with runner(ray, progress=progress) as run:
            results = run_jobs(jobs, n, seed, chunk_episodes, run, store)
            cpus = run.cluster_cpus() if isinstance(run, RayRunner) else None
        if store is not None:
            store.clear()
    finally:
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
    report: dict[str, Any] = {
        "command": command if command is not None else shlex.join(["cmg-gym", *sys.argv[1:]]),
        "seed": seed,
        "episodes": n,
        "quick": bool(quick),
        "chunk_episodes": chunk_episodes,
        "ray": {"address": ray if isinstance(ray, str) else "local", "cpus": cpus} if ray else None,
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
    report["win_bars"] = win_bars(report)
    report["load_average_start"] = list(load_start)
    report["load_average_end"] = list(os.getloadavg())
    report["wall_time_s"] = time.monotonic() - start
    if out is not None:
        write_outputs(report, Path(out), figures_dir, json_path)
    if json_path is not None:
        write_json(json_path, report)
    return report


def run_jobs(
    jobs: Sequence[tuple[PolicySpec, Family, float]],
    episodes: int,
    seed: int,
    chunk_episodes: int,
    run: Runner,
    store: ChunkStore | None = None,
) -> list[dict[str, Any]]:
    """Every job's chunks as tasks of ``run``, and each job's entry from its chunks (in
    episode order) as soon as the last one is in; a job's chunks are then dropped, so
    the driver holds the episodes of unfinished jobs only. Chunks ``store`` already holds
    are not run again; each finished one is added to it."""
    per_job = len(chunks(episodes, chunk_episodes))
    tasks = [
        t
        for spec, fam, lv in jobs
        for t in job_tasks(spec, fam, lv, episodes, seed, chunk_episodes)
    ]
    parts: dict[int, dict[int, dict[str, Any]]] = {}
    results: list[dict[str, Any] | None] = [None] * len(jobs)

    def add(i: int, part: dict[str, Any]) -> None:
        job, k = divmod(i, per_job)
        parts.setdefault(job, {})[k] = part
        if len(parts[job]) == per_job:
            spec, fam, lv = jobs[job]
            mine = parts.pop(job)
            results[job] = level_entry(
                spec, fam, lv, episodes, seed, [mine[c] for c in range(per_job)]
            )

    todo = []
    for i, task in enumerate(tasks):
        kept = store.get(task) if store is not None else None
        if kept is None:
            todo.append(i)
        else:
            add(i, kept)
    for k, part in run.imap(run_chunk, [tasks[i] for i in todo], desc="benchmark"):
        if store is not None:
            store.put(tasks[todo[k]], part)
        add(todo[k], part)
    return cast(list[dict[str, Any]], results)  # every job's last chunk came in


def write_outputs(
    report: dict[str, Any],
    out_dir: Path,
    figures_dir: str | os.PathLike[str] | None,
    json_path: str | os.PathLike[str] | None,
) -> None:
    """``BENCHMARK.md`` in ``out_dir`` and one figure per family (in ``figures_dir``,
    default ``out_dir``); records their paths in ``report``."""
    from training.evaluation.plots import plot_family
    from training.evaluation.report import report_text

    fig_dir = Path(figures_dir) if figures_dir is not None else out_dir
    figures = {name: fig_dir / f"benchmark_{name}.png" for name in report["families"]}
    for name, path in figures.items():
        plot_family(report, name, path)
    report["figures"] = {k: str(v) for k, v in figures.items()}
    report["report"] = str(out_dir / "BENCHMARK.md")
    links = {k: os.path.relpath(v, out_dir) for k, v in figures.items()}
    json_link = os.path.relpath(json_path, out_dir) if json_path is not None else None
    write_text(out_dir / "BENCHMARK.md", report_text(report, links, json_link))


def _one_torch_thread() -> int:
    # Agents act on 20 observations at a time: torch's threads only fight over the cores
    # with the batched env (measured: a SAC level 0.8 s on one thread, 2-4 s on two).
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    return threads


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
    add_ray_argument(p, "run the episode chunks of every job")
    add_chunk_argument(p)
    p.add_argument(
        "--resume", action="store_true",
        help="continue an interrupted run of the same settings: run only the chunks "
        "missing from <out>/chunks/",
    )  # fmt: skip
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from training.evaluation.report import summary_text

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
        ray=args.ray,
        chunk_episodes=args.chunk_episodes,
        resume=args.resume,
    )
    print(summary_text(report))
    print(f"report: {report['report']}")
    if args.json:
        print(f"json: {args.json}")
    return 0
