"""SB3's own files of a trained agent, and what they record of the env it was trained in.

Three layouts are recognised (nothing here unpickles or imports torch):

=====================  =====================================================================
``cmg-gym train`` run  ``RUN/{model.zip, vecnormalize.pkl, run.json, config.yml}``, its
                       ``RUN/best/{best_model.zip, vecnormalize.pkl}`` and
                       ``RUN/checkpoints/model_<N>_steps.zip`` with
                       ``model_vecnormalize_<N>_steps.pkl``; ``run.json`` records the env
                       id (runs before env ids were recorded trained ``CMGSlew-v0``), the
                       env kwargs, the algorithm, the residual base and scale and the
                       action map
RL Baselines3 Zoo run  ``logs/<algo>/<ENV>_<k>/{<ENV>.zip, best_model.zip,
                       rl_model_<N>_steps.zip, <ENV>/{args.yml, config.yml,
                       vecnormalize.pkl}}``; ``args.yml`` records the env id (``env``), the
                       algorithm and command-line env kwargs, ``config.yml`` the
                       hyperparameters: ``env_kwargs`` (overridden by the command line's, as
                       the Zoo does), ``normalize``, ``env_wrapper`` (the residual wrapper
                       and, outside it, :data:`~training.agents.action_map.ZOO_WRAPPER`:
                       the action map), ``frame_stack``
a plain zip            ``model.save()``'s zip, with a ``vecnormalize.pkl`` beside it if the
                       run normalized; it records no env
=====================  =====================================================================

The Zoo writes its YAML files with a python tag (``!!python/object/apply:
collections.OrderedDict``); :func:`read_zoo_yaml` reads them with a safe loader that
admits that tag and ``!!python/tuple`` as plain data and refuses every other python tag.

Every problem is a one-line ``ValueError`` (``FileNotFoundError`` for a missing path)
naming the file and what is missing or wrong.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from cmg_gym.io import read_json_object
from training.agents.action_map import ZOO_WRAPPER, check_action_map
from training.agents.residual import DEFAULT_SCALE, check_projection, check_scale

RUN_FILE = "run.json"
CMG_V0 = "CMGSlew-v0"
"""The env id of ``cmg-gym train`` runs whose run.json records none (all runs before env
ids were recorded trained it)."""
RESIDUAL_WRAPPER = "training.residual.ResidualWrapper"
"""The one Zoo ``env_wrapper`` an agent can be converted with: it makes the agent residual."""
_CHECKPOINT = re.compile(r"(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip")
_ZOO_FILES = ("args.yml", "config.yml")


@dataclass(frozen=True)
class TrainingRecord:
    """What a run's own files (JSON or YAML, nothing unpickled) say trained an agent."""

    env_id: str
    env_kwargs: dict[str, Any]
    source: Path
    """The file that records the env id."""
    algo: str | None = None
    residual: str | None = None
    residual_scale: float | None = None
    residual_projection: str | None = None
    """A cmg-gym run's residual correction projection (``None``: not recorded, ``"none"``)."""
    normalize_obs: bool | None = None
    """Whether the run normalized observations (``None``: not recorded)."""
    action_map: dict[str, Any] | None = None
    """The agent's action map as JSON (``None``: the identity)."""


@dataclass(frozen=True)
class SB3Files:
    """A model zip, the ``VecNormalize`` pickle that goes with it and what records its env."""

    model: Path
    vecnormalize: Path | None
    record: TrainingRecord | None
    """``None`` where nothing records the env (a plain zip)."""
    algo: tuple[str, Path] | None = None
    """The algorithm the run's files name, and the file (also where they record no env)."""


# -- the RL Zoo's YAML ----------------------------------------------------------------------


class _ZooLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` plus the two python tags the Zoo writes, as plain data."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[Any, Any]:
    # The Zoo dumps OrderedDict([(k, v), ...]) as a sequence holding one list of pairs.
    args = loader.construct_sequence(node, deep=True)
    pairs = args[0] if args else []
    if not isinstance(pairs, list) or not all(
        isinstance(p, list) and len(p) == 2 and isinstance(p[0], str) for p in pairs
    ):
        raise yaml.constructor.ConstructorError(
            None, None, "an OrderedDict must hold [key, value] pairs", node.start_mark
        )
    return dict(pairs)


def _tuple(loader: yaml.SafeLoader, node: yaml.Node) -> tuple[Any, ...]:
    return tuple(loader.construct_sequence(node, deep=True))


_ZooLoader.add_constructor(
    "tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict
)
_ZooLoader.add_constructor("tag:yaml.org,2002:python/tuple", _tuple)


def read_zoo_yaml(path: Path) -> dict[str, Any]:
    """An RL Zoo ``args.yml`` or ``config.yml`` as a dict; ``ValueError`` naming the file
    for a missing file, YAML that is not a mapping, or any python tag but the Zoo's."""
    if not path.is_file():
        raise ValueError(f"policy: {path} is missing")
    try:
        # The loader class is _ZooLoader: SafeLoader's constructors plus two data-only tags.
        data = yaml.load(path.read_text(), Loader=_ZooLoader)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ValueError(
            f"policy: {path} is not YAML this loader admits: {problem}{where}"
        ) from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"policy: {path} is not text: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"policy: {path} must hold a mapping, got {type(data).__name__}")
    return data


def _normalizes_obs(value: Any, path: Path) -> bool:
    """Whether a Zoo ``normalize`` entry normalizes observations: ``true``, a mapping or a
    string such as ``"dict(norm_obs=True, norm_reward=False)"`` (read, not run)."""
    if value is None or isinstance(value, bool):
        return bool(value)
    if isinstance(value, str):
        try:
            node = ast.parse(value.strip(), mode="eval").body
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id == "dict"
            ):
                value = {k.arg: ast.literal_eval(k.value) for k in node.keywords}
            else:
                value = ast.literal_eval(node)
        except (SyntaxError, ValueError):
            raise ValueError(
                f"policy: {path}: normalize {value!r} is not a dict of literals"
            ) from None
    if not isinstance(value, dict):
        raise ValueError(f"policy: {path}: normalize must be a bool or a dict, got {value!r}")
    return bool(value.get("norm_obs", True))


def _zoo_residual(
    hp: dict[str, Any], path: Path
) -> tuple[str | None, float | None, dict[str, Any] | None]:
    """The residual base and scale and the action map an ``env_wrapper`` entry sets, or
    ``(None, None, None)``; ``ValueError`` for any wrapper that is not
    :data:`RESIDUAL_WRAPPER` or :data:`~training.agents.action_map.ZOO_WRAPPER` (outside
    it: the map shapes the correction), a ``frame_stack`` or a ``vec_env_wrapper`` (they
    change what the agent sees or does)."""
    for key in ("frame_stack", "vec_env_wrapper"):
        if hp.get(key) is not None:
            raise ValueError(
                f"policy: {path}: {key} {hp[key]!r} changes what the agent observes; "
                "such an agent cannot be run without the Zoo's wrappers"
            )
    wrapper = hp.get("env_wrapper")
    if wrapper is None:
        return None, None, None
    items = list(wrapper) if isinstance(wrapper, list) else [wrapper]
    action_map = None
    last = items[-1] if items else None
    if isinstance(last, dict) and len(last) == 1 and next(iter(last)) == ZOO_WRAPPER:
        # the Zoo applies its wrappers in order: the last is outermost, next to the agent
        action_map = check_action_map(last[ZOO_WRAPPER], f"policy: {path}: {ZOO_WRAPPER}")
        items.pop()
        if not items:
            return None, None, action_map
    if len(items) != 1:
        raise ValueError(
            f"policy: {path}: env_wrapper {wrapper!r}: only {RESIDUAL_WRAPPER}, then "
            f"{ZOO_WRAPPER} outermost, can be converted"
        )
    item = items[0]
    name, kwargs = (
        next(iter(item.items())) if isinstance(item, dict) and len(item) == 1 else (item, {})
    )
    if name != RESIDUAL_WRAPPER or not isinstance(kwargs, dict) or set(kwargs) - {"base", "scale"}:
        raise ValueError(
            f"policy: {path}: env_wrapper {wrapper!r} changes what the agent observes or does; "
            f"only {RESIDUAL_WRAPPER} (base, scale) can be converted"
        )
    base = kwargs.get("base", "reference")
    if not isinstance(base, str):
        raise ValueError(f"policy: {path}: the residual base must be a policy name, got {base!r}")
    try:
        scale = check_scale(kwargs.get("scale", DEFAULT_SCALE))
    except ValueError as exc:
        raise ValueError(f"policy: {path}: {exc}") from None
    return base, scale, action_map


def zoo_record(params_dir: Path) -> TrainingRecord:
    """What a Zoo run's ``args.yml`` and ``config.yml`` (in ``params_dir``) record."""
    args_path, config_path = (params_dir / name for name in _ZOO_FILES)
    args = read_zoo_yaml(args_path)
    hp = read_zoo_yaml(config_path)
    env_id = args.get("env")
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"policy: {args_path} records no 'env' (the env id the agent trained in)")
    algo = args.get("algo")
    if not isinstance(algo, str):
        raise ValueError(f"policy: {args_path} records no 'algo'")
    kwargs = args.get("env_kwargs") or hp.get("env_kwargs") or {}
    if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
        raise ValueError(f"policy: {config_path}: env_kwargs must be a mapping, got {kwargs!r}")
    residual, scale, action_map = _zoo_residual(hp, config_path)
    return TrainingRecord(
        env_id=env_id,
        env_kwargs=dict(kwargs),
        source=args_path,
        algo=algo.lower(),
        residual=residual,
        residual_scale=scale,
        normalize_obs=_normalizes_obs(hp.get("normalize"), config_path),
        action_map=action_map,
    )


def _zoo_params_dir(run_dir: Path) -> Path | None:
    """The Zoo run's ``<ENV>/`` directory, or ``None`` if ``run_dir`` is not a Zoo run: the
    one subdirectory that holds args.yml or config.yml, or that a ``<name>.zip`` beside it
    names (a cmg-gym run's ``best/`` and ``checkpoints/`` are neither)."""
    found = sorted(
        d
        for d in run_dir.iterdir()
        if d.is_dir()
        and (any((d / n).is_file() for n in _ZOO_FILES) or (run_dir / f"{d.name}.zip").is_file())
    )
    if len(found) > 1:
        names = ", ".join(d.name for d in found)
        raise ValueError(f"policy: {run_dir} holds several RL Zoo parameter directories ({names})")
    return found[0] if found else None


# -- cmg-gym runs ---------------------------------------------------------------------------


def read_run_json(path: Path) -> dict[str, Any]:
    """``run.json`` as a dict (``{}`` if absent); ``ValueError`` naming it otherwise."""
    return read_json_object(path, "policy") if path.is_file() else {}


def run_record(path: Path) -> TrainingRecord | None:
    """What a ``cmg-gym train`` run.json records (``None`` if absent or without env kwargs)."""
    run = read_run_json(path)
    if not isinstance(run.get("env_kwargs"), dict):
        return None
    residual = run.get("residual")
    residual = residual if isinstance(residual, str) else None
    scale = run.get("residual_scale")
    if residual is not None and (isinstance(scale, bool) or not isinstance(scale, (int, float))):
        raise ValueError(f"policy: {path}: residual {residual!r} needs a numeric residual_scale")
    projection = run.get("residual_projection")
    if residual is not None and projection is not None:
        projection = check_projection(projection, f"policy: {path}: residual_projection")
    algo = run.get("algo")
    action_map = run.get("action_map")
    if action_map is not None:
        action_map = check_action_map(action_map, f"policy: {path}: action_map")
    return TrainingRecord(
        env_id=str(run.get("env_id", CMG_V0)),
        env_kwargs=dict(run["env_kwargs"]),
        source=path,
        algo=algo if isinstance(algo, str) else None,
        residual=residual,
        residual_scale=float(scale) if residual is not None else None,
        residual_projection=projection if residual is not None else None,
        action_map=action_map,
    )


# -- finding the files ----------------------------------------------------------------------


def find_sb3_files(path: str | Path) -> SB3Files:
    """The model zip, its ``VecNormalize`` pickle and its training record at ``path``: a
    cmg-gym run directory or its ``best/``, an RL Zoo run directory (its final
    ``<ENV>.zip``), or any model or checkpoint zip of either, or a plain zip."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"policy: no such file or directory {path}")
    if path.is_dir():
        params = _zoo_params_dir(path)
        names = (
            (f"{params.name}.zip", "best_model.zip") if params else ("model.zip", "best_model.zip")
        )
        zip_path = next((path / n for n in names if (path / n).is_file()), None)
        if zip_path is None:
            raise FileNotFoundError(
                f"policy: {path} has no agent.json or {' or '.join(names)} "
                "(not an agent or a training run?)"
            )
    else:
        zip_path = path
    run_dir = zip_path.parent
    checkpoint = _CHECKPOINT.fullmatch(zip_path.name)
    if checkpoint is not None and run_dir.name == "checkpoints":
        run_dir = run_dir.parent
    params = _zoo_params_dir(run_dir) if run_dir.is_dir() else None
    if params is not None:
        record: TrainingRecord | None = zoo_record(params)
        norm = params / "vecnormalize.pkl"
        algo = (record.algo, record.source) if record.algo is not None else None
    else:
        run_json = run_dir / RUN_FILE
        if not run_json.is_file() and zip_path.name == "best_model.zip":
            run_json = run_dir.parent / RUN_FILE  # a cmg-gym run's best/
        record = run_record(run_json)
        norm = zip_path.parent / "vecnormalize.pkl"
        declared = read_run_json(run_json).get("algo")
        algo = (declared.lower(), run_json) if isinstance(declared, str) else None
    if checkpoint is not None:
        # A checkpoint's statistics are its own (SB3's CheckpointCallback with
        # save_vecnormalize), never the run's final ones.
        norm = (
            zip_path.parent / f"{checkpoint['prefix']}_vecnormalize_{checkpoint['steps']}_steps.pkl"
        )
    if not norm.is_file():
        if record is not None and record.normalize_obs:
            raise ValueError(
                f"policy: {zip_path} has no VecNormalize statistics ({norm} is missing) but "
                f"{record.source.parent / 'config.yml'} normalizes observations"
            )
        norm = None
    return SB3Files(zip_path, norm, record, algo)
