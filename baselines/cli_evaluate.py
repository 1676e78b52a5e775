"""``cmg-gym evaluate``: one policy on one scenario, per-episode and aggregate numbers.

``--policy`` is a classical name (:mod:`baselines.registry`, the names ``compare`` and
``benchmark`` take too) or anything a loader of the ``cmg_gym.policy_loaders``
entry-point group accepts (training registers its agent directories, and SB3 zips with
``--trust``). Loaders are tried in name order; each raises ``ValueError`` or
``FileNotFoundError`` for what it does not take.

``--family F --level I`` runs a classical policy on level ``I`` (an index into the
family's levels, 0 the nominal one) of a task family of :mod:`baselines.families` as
the benchmark runs that cell: the level's env kwargs and scenario, its reset options
(the ``yaw_offset`` family), the policy built for the level (``gsr_tuned`` with that
level's gains, :data:`baselines.families.TUNED_GAINS`; without ``--family`` it has the
paper's gains and is ``gsr``), in the benchmark's env id, seeds and episodes unless
``--env-id``, ``--seed`` or ``--episodes`` say otherwise. So ``cmg-gym evaluate
--policy gsr_tuned --family disturbance --level 3`` gives the numbers of that cell of
``cmg-gym benchmark``. ``--env-kwarg`` goes on top of the level's kwargs.

A loader is called ``loader(spec, config)``, with the keywords ``env_id``, ``trust``
and ``allow_env_mismatch`` added when its signature takes them. A loader may carry
``loader.trained_env(spec) -> (env_id, env_kwargs) | None``, the env an agent was
trained in (read without loading it): an agent is then evaluated in that env id and
with those kwargs, its training scenario included, unless ``--env-id``,
``--scenario`` or ``--env-kwarg`` say otherwise. A kwarg set to another value than
the agent was trained with is refused by the loader unless ``--allow-env-mismatch``;
the scenario is meant to vary and is always accepted.

More episodes than ``--chunk-episodes`` are evaluated in chunks of that many
(:mod:`baselines.campaign`), one after the other or, with ``--ray [ADDRESS]``, as Ray
tasks, each loading its own copy of the policy: the same numbers either way.
"""

from __future__ import annotations

import argparse
import ast
import functools
import inspect
import math
import textwrap
from importlib.metadata import entry_points
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.campaign import (
    add_chunk_argument,
    check_chunk_episodes,
    evaluate_campaign,
    one_blas_thread,
)
from baselines.cluster import add_ray_argument, runner
from baselines.evaluation import ENV_KWARGS, EvaluationResult, evaluate, yaw_offset_options
from baselines.families import (
    BENCHMARK_ENV_ID,
    BENCHMARK_EPISODES,
    BENCHMARK_SEED,
    FAMILIES,
    Family,
)
from baselines.policies import make_policy
from baselines.policy import Policy
from baselines.registry import POLICIES, policy_names, unknown_policy_reason
from cmg_gym.config import SlewConfig
from cmg_gym.scenarios import SCENARIOS

DEFAULT_ENV_ID = "CMGSlew-v0"


def parse_env_kwargs(items: list[str] | None) -> dict[str, Any]:
    """``["horizon=100", "terminate_on_singularity=0.01"]`` -> a kwargs dict.

    Values are Python literals (numbers, ``None``, ``True``); anything else is kept
    as a string.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"--env-kwarg: expected key=value, got {item!r}")
        if key not in ENV_KWARGS or key in ("spacecraft", "cluster"):
            known = sorted(ENV_KWARGS - {"spacecraft", "cluster"})
            raise ValueError(f"--env-kwarg: unknown key {key!r}; known: {', '.join(known)}")
        try:
            out[key] = ast.literal_eval(raw.strip())
        except (ValueError, SyntaxError):
            out[key] = raw.strip()
    return out


def _loaders() -> list[tuple[str, Any]]:
    """``(name, loader)`` of the installed policy loaders in name order; the loader is the
    ``ImportError`` instead where it cannot be imported."""
    out: list[tuple[str, Any]] = []
    for ep in sorted(entry_points(group="cmg_gym.policy_loaders"), key=lambda e: e.name):
        try:
            out.append((ep.name, ep.load()))
        except ImportError as exc:
            out.append((ep.name, exc))
    return out


def agent_env(spec: str) -> tuple[str, dict[str, Any]] | None:
    """``(env_id, env_kwargs)`` the agent ``spec`` was trained with, from the first loader
    whose ``trained_env`` knows it; ``None`` if none does (or it is a classical name)."""
    if spec in POLICIES:
        return None
    for _, loader in _loaders():
        reader = getattr(loader, "trained_env", None)
        if reader is None:
            continue
        try:
            found = reader(spec)
        except (ValueError, FileNotFoundError):
            continue  # the loader itself will say what is wrong
        if found is not None:
            return found
    return None


def _call(loader: Any, spec: str, config: Any, options: dict[str, Any]) -> Policy:
    """``loader(spec, config, **options)``, or without the options it does not take."""
    try:
        params = inspect.signature(loader).parameters
    except (TypeError, ValueError):
        params = {}
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    kwargs = {k: v for k, v in options.items() if takes_any or k in params}
    return loader(spec, config, **kwargs)


def load_policy(
    spec: str,
    config: SlewConfig,
    *,
    family: str | Family | None = None,
    level: float | None = None,
    **options: Any,
) -> tuple[Policy, str]:
    """A classical policy by name, or one from the first loader that accepts ``spec``.

    ``family`` and ``level`` (a level value): the classical policy built for that family
    level (:func:`baselines.policies.make_policy`); an agent is refused with them.
    ``options`` (``env_id``, ``trust``, ``allow_env_mismatch``) go to the loaders that
    take them. Returns the policy and a label. ``ValueError`` says which names and
    loaders were tried and why each declined.
    """
    if spec in POLICIES:
        return make_policy(spec, config, family=family, level=level), spec
    if family is not None:
        raise ValueError(_family_needs_classical(spec))
    reasons = []
    for name, loader in _loaders():
        if isinstance(loader, ImportError):
            reasons.append(f"{name}: unavailable ({loader})")
            continue
        try:
            return _call(loader, spec, config, options), spec
        except (ValueError, FileNotFoundError) as exc:
            reasons.append(f"{name}: {exc}")
    tried = "; ".join(reasons) if reasons else "no loaders are installed"
    raise ValueError(
        f"policy: {unknown_policy_reason(spec)}, and no policy loader accepted it "
        f"(cmg_gym.policy_loaders: {tried})"
    )


def _family_needs_classical(spec: str) -> str:
    return (
        f"--family: only for a classical policy; {unknown_policy_reason(spec)} (an agent on "
        "a family level: cmg-gym benchmark --policy PATH --family NAME)"
    )


def _levels_text(family: Family) -> str:
    listed = ", ".join(f"{i} -> {v:g}" for i, v in enumerate(family.levels))
    return f"{family.name}'s levels ({family.parameter}): {listed}"


def family_cell(family: str | None, level: int | None) -> tuple[Family, float] | None:
    """``(Family, level value)`` of ``--family NAME --level INDEX``, ``None`` for neither;
    ``ValueError`` naming the flag for an unknown family, a missing or out-of-range
    index, or a level without a family."""
    if family is None:
        if level is not None:
            raise ValueError(f"--level: needs --family (one of {', '.join(FAMILIES)})")
        return None
    if family not in FAMILIES:
        raise ValueError(f"--family: unknown {family!r}; known: {', '.join(FAMILIES)}")
    fam = FAMILIES[family]
    if level is None:
        raise ValueError(f"--level: --family {family} needs a level index; {_levels_text(fam)}")
    if isinstance(level, bool) or not isinstance(level, int) or not 0 <= level < len(fam.levels):
        raise ValueError(f"--level: index {level!r} out of range; {_levels_text(fam)}")
    return fam, float(fam.levels[level])


def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return format(value, spec)


def summary(result: EvaluationResult) -> str:
    """The human table: one line per episode, then the aggregate."""
    head = (
        f"{'seed':>6} {'yaw0 deg':>8} {'ok':>3} {'err deg':>9} {'settle s':>8} "
        f"{'min m':>8} {'drift deg':>9} {'effort':>8} {'return':>9}"
    )
    lines = [f"policy {result.policy} on scenario {result.scenario}", head]
    for e in result.episodes:
        lines.append(
            f"{e['seed']:>6} {_fmt(e['initial_yaw_offset_deg'], '.1f'):>8} "
            f"{_fmt(e['success']):>3} {_fmt(e['final_error_deg']):>9} "
            f"{_fmt(e['settling_time_s'], '.1f'):>8} {_fmt(e['min_singularity_measure']):>8} "
            f"{_fmt(e['final_gimbal_drift_deg'], '.1f'):>9} "
            f"{_fmt(e['gimbal_effort_rad2_per_s']):>8} {_fmt(e['episode_return'], '.2f'):>9}"
        )
    a = result.aggregate
    lines += [
        "",
        f"episodes {a['episodes']}: success {a['success_rate']:.0%}, "
        f"terminated {a['terminated_rate']:.0%}",
        f"final error deg: median {_fmt(a['final_error_deg_median'])}, "
        f"p95 {_fmt(a['final_error_deg_p95'])}, max {_fmt(a['final_error_deg_max'])}",
        f"settling time s (settled {a['settled_rate']:.0%}): median "
        f"{_fmt(a['settling_time_s_median'], '.1f')}, p95 {_fmt(a['settling_time_s_p95'], '.1f')}",
        f"min singularity measure: min {_fmt(a['min_singularity_measure_min'])}, "
        f"median {_fmt(a['min_singularity_measure_median'])}",
        f"gimbal drift deg: median {_fmt(a['final_gimbal_drift_deg_median'], '.1f')}, "
        f"max {_fmt(a['final_gimbal_drift_deg_max'], '.1f')}; "
        f"effort rad^2/s mean {_fmt(a['gimbal_effort_rad2_per_s_mean'])}; "
        f"return mean {_fmt(a['episode_return_mean'], '.2f')}",
    ]
    return "\n".join(lines)


def _env_config(env_id: str, scenario: str, env_kwargs: dict[str, Any]) -> Any:
    """The validated config of ``env_id`` with these arguments (errors name the argument)."""
    try:
        env = gym.make(env_id, disable_env_checker=True, scenario=scenario, **env_kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"--env-id: {exc}") from None
    except TypeError as exc:
        raise ValueError(f"--env-kwarg: {exc}") from None
    try:
        return env.unwrapped.config
    finally:
        env.close()


def _load_for_chunk(
    spec: str,
    config: SlewConfig,
    options: dict[str, Any],
    family: str | None = None,
    level: float | None = None,
) -> Policy:
    # the family by name: a Family holds lambdas, and a Ray worker looks it up itself
    return load_policy(spec, config, family=family, level=level, **options)[0]


def _cell_settings(
    args: argparse.Namespace, cell: tuple[Family, float], overrides: dict[str, Any]
) -> tuple[str, str, dict[str, Any], int, int]:
    """``(env_id, scenario, env_kwargs, seed, episodes)`` of a benchmark cell as
    ``training.evaluation.benchmark.run_chunk`` runs it: the level's env and scenario, the benchmark's
    env id, seeds and episodes unless the flags say otherwise; the flags that cannot go
    with a family are refused."""
    family, value = cell
    if args.policy not in POLICIES:
        raise ValueError(_family_needs_classical(args.policy))
    if args.yaw_offsets_deg is not None:
        raise ValueError("--yaw-offsets-deg: not with --family (the family sets the start)")
    if args.scenario is not None and args.scenario != family.scenario:
        raise ValueError(
            f"--scenario: --family {family.name} runs scenario {family.scenario!r}, got "
            f"{args.scenario!r}"
        )
    return (
        args.env_id or BENCHMARK_ENV_ID,
        family.scenario,
        {**family.kwargs(value), **overrides},
        BENCHMARK_SEED if args.seed is None else args.seed,
        BENCHMARK_EPISODES if args.episodes is None else args.episodes,
    )


def run(args: argparse.Namespace) -> int:
    """The ``evaluate`` subcommand."""
    from cmg_gym.io import write_json

    overrides = parse_env_kwargs(args.env_kwarg)
    cell = family_cell(args.family, args.level)
    env_id, scenario, env_kwargs = args.env_id, args.scenario, dict(overrides)
    trained = None if cell is not None else agent_env(args.policy)
    seed, episodes = args.seed, args.episodes
    if cell is not None:
        env_id, scenario, env_kwargs, seed, episodes = _cell_settings(args, cell, overrides)
    seed = 0 if seed is None else seed
    if trained is not None:
        trained_kwargs = dict(trained[1])
        trained_scenario = trained_kwargs.pop("scenario", None)
        env_id = env_id or trained[0]
        scenario = scenario or trained_scenario
        env_kwargs = {**trained_kwargs, **overrides}
    env_id = env_id or DEFAULT_ENV_ID
    scenario = scenario or "paper"
    config = _env_config(env_id, scenario, env_kwargs)
    options = None
    if cell is not None and cell[0].options is not None:
        if episodes < 1:
            raise ValueError(f"--episodes: must be >= 1, got {episodes}")
        options = cell[0].options(cell[1], episodes)
    if args.yaw_offsets_deg is not None:
        if scenario not in ("paper", "paper_yaw_offset"):
            raise ValueError("--yaw-offsets-deg: only for the paper scenarios")
        options = yaw_offset_options(np.radians(args.yaw_offsets_deg))
        if episodes is not None and episodes != len(options):
            raise ValueError(
                f"--episodes {episodes} disagrees with {len(options)} --yaw-offsets-deg values"
            )
        episodes = len(options)
    loading = {
        # The env id asked for or the agent's own: never a default for an agent that
        # records none (the loader then asks for --env-id).
        "env_id": args.env_id or (trained[0] if trained is not None else None),
        "trust": args.trust,
        "allow_env_mismatch": args.allow_env_mismatch,
    }
    family_name, level = (cell[0].name, cell[1]) if cell is not None else (None, None)
    policy, label = load_policy(args.policy, config, family=family_name, level=level, **loading)
    episodes = episodes if episodes is not None else 10
    if args.ray is None and episodes <= check_chunk_episodes(args.chunk_episodes):
        with one_blas_thread():  # as every chunk of a campaign runs
            result = evaluate(
                policy,
                scenario,
                episodes,
                seed,
                env_kwargs=env_kwargs,
                progress=not args.no_progress,
                options=options,
                policy_name=label,
                env_id=env_id,
            )
    else:
        # Each chunk loads its own copy where it runs (the policy above checked the spec).
        with runner(args.ray, progress=not args.no_progress) as run:
            result = evaluate_campaign(
                functools.partial(
                    _load_for_chunk, args.policy, config, loading, family_name, level
                ),
                scenario,
                episodes,
                seed,
                chunk_episodes=args.chunk_episodes,
                runner=run,
                env_kwargs=env_kwargs,
                options=options,
                policy_name=label,
                env_id=env_id,
            )
    data = result.to_dict()
    if cell is not None:
        data.update(family=family_name, level=level, level_index=args.level)
        print(f"family {family_name}, level {args.level}: {cell[0].parameter} = {level:g}")
    gains = _gains(policy)
    if gains:
        print(f"{args.policy}: {gains}")
    print(summary(result))
    if args.json:
        print(f"wrote {write_json(args.json, data)}")
    return 0


def _gains(policy: Policy) -> str:
    """The regulator's gains, printed so a user sees which ``gsr_tuned`` ran."""
    from baselines.policies import RegulatorPolicy

    if not isinstance(policy, RegulatorPolicy):
        return ""
    return f"k {policy.k:g}, k1 {policy.k1:g}, momentum_fraction {policy.momentum_fraction}"


def policies_epilog() -> str:
    """Every registered classical policy with its description and what it needs, for
    ``--help`` (from :mod:`baselines.registry`, so the list cannot drift)."""
    lines = ["classical policies (baselines.registry):"]
    for name, entry in POLICIES.items():
        text = entry.description + (f"; needs: {entry.needs}" if entry.needs else "")
        lines += textwrap.wrap(text, 92, initial_indent=f"  {name}: ", subsequent_indent="    ")
    return "\n".join(lines)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` to the ``cmg-gym`` command."""
    p = subparsers.add_parser(
        "evaluate",
        help="run one policy on a scenario: per-episode and aggregate numbers",
        description=textwrap.fill(
            "Evaluate a classical policy or a trained agent on CMGSlew-v0 episodes seeded "
            "seed, seed+1, ...; prints per-episode and aggregate numbers. A trained agent "
            "is evaluated in the env id and env kwargs it was trained with (its scenario "
            "included) unless --env-id, --scenario or --env-kwarg say otherwise. "
            "--family F --level I runs a classical policy as cmg-gym benchmark runs that cell.",
            92,
        ),
        epilog=policies_epilog(),
        # the epilog is one entry per policy: keep its lines (both texts come wrapped)
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--policy",
        required=True,
        help=f"{', '.join(policy_names())}, or a path a policy loader accepts (an agent "
        "directory); gsr_tuned has the gains of --family/--level (baselines.families."
        "TUNED_GAINS), without them the paper's (it is then gsr)",
    )
    p.add_argument(
        "--family",
        default=None,
        metavar="NAME",
        help=f"a benchmark task family ({', '.join(FAMILIES)}), with --level: run a classical "
        "policy as the benchmark runs that cell (the level's env kwargs, scenario and reset "
        f"options; default env id {BENCHMARK_ENV_ID}, seed {BENCHMARK_SEED}, "
        f"{BENCHMARK_EPISODES} episodes)",
    )
    p.add_argument(
        "--level",
        type=int,
        default=None,
        metavar="INDEX",
        help="index into the --family's levels, 0 the nominal one (e.g. --family disturbance "
        "--level 3: 3 N m)",
    )
    p.add_argument(
        "--scenario",
        default=None,
        help=f"one of {', '.join(SCENARIOS)} (default: the agent's training scenario, else paper)",
    )
    p.add_argument("--env-id", default=None, help="env id (default: the agent's, else CMGSlew-v0)")
    p.add_argument(
        "--episodes", type=int, default=None,
        help=f"number of episodes (default 10; {BENCHMARK_EPISODES} with --family)",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=int, default=None,
        help=f"seed of episode 0 (default 0; {BENCHMARK_SEED} with --family)",
    )  # fmt: skip
    p.add_argument(
        "--yaw-offsets-deg",
        type=float,
        nargs="+",
        default=None,
        metavar="DEG",
        help="paper slew from these initial yaw offsets, one episode each",
    )
    p.add_argument(
        "--env-kwarg",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="CMGSlew-v0 keyword argument, repeatable (e.g. horizon=300); for an agent, "
        "one that differs from its training value needs --allow-env-mismatch",
    )
    p.add_argument(
        "--trust",
        action="store_true",
        help="also load SB3's own files (a model zip, an RL Zoo run directory; zips and "
        "pickles can run code): only files you made yourself",
    )
    p.add_argument(
        "--allow-env-mismatch",
        action="store_true",
        help="evaluate an agent in env kwargs other than its training ones (with a warning)",
    )
    p.add_argument("--json", default=None, metavar="PATH", help="also write the numbers as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_ray_argument(p, "run the episode chunks")
    add_chunk_argument(p)
    p.set_defaults(func=run)
