"""Importing trained agents: SB3 and RL Zoo runs (model zip, ``vecnormalize.pkl``,
``run.json`` or the Zoo's ``args.yml``/``config.yml``) converted to the safe format of
:mod:`training.agents.format`.

:func:`convert` loads the model zip and its ``VecNormalize`` pickle, which runs their
code, so only for files you trust; reads the env id and kwargs from what the run records
(a plain zip needs them given); exports; and checks that the exported agent's actions
equal the SB3 model's on :data:`CHECK_OBSERVATIONS` observations. ``cmg-gym export SRC
--trust --out DIR`` (:mod:`training.agents.export`) and ``python -m training.ship
convert`` call it.
"""

from __future__ import annotations

import argparse
import ast
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from cmg_gym.io import write_json
from training.agents.format import (
    MANIFEST_FILE,
    ObsNormalization,
    export_agent,
    write_manifest,
)
from training.agents.inference import agent_policy, rounding_bound
from training.agents.loading import (
    UnsafeAgentWarning,
    acting_env,
    load_agent,
    load_agent_files,
    load_model,
)
from training.agents.sb3_files import RUN_FILE, SB3Files, find_sb3_files, read_run_json

SB3_FILES = ("model.zip", "best_model.zip", "vecnormalize.pkl")
CHECK_OBSERVATIONS = 4096
"""Observations (uniform in the observation box, seed 0) on which a conversion's actions
must equal the SB3 model's."""


def _add_env_id(path: Path, env_id: str) -> None:
    """Record ``env_id`` in a run.json or summary.json that predates env ids."""
    if path.is_file():
        items = list(read_run_json(path).items())
        if all(key != "env_id" for key, _ in items):
            at = next((i + 1 for i, (key, _) in enumerate(items) if key == "algo"), 0)
            items.insert(at, ("env_id", env_id))
            write_json(path, dict(items))


def _box_differs(model_space: Any, env_space: Any) -> str | None:
    """How a model's Box space differs from an env's (shape or bounds), or ``None``."""
    if tuple(model_space.shape) != tuple(env_space.shape):
        return f"shape {tuple(model_space.shape)}, the env's {tuple(env_space.shape)}"
    for name in ("low", "high"):
        mine, theirs = getattr(model_space, name), getattr(env_space, name)
        if not np.array_equal(mine, theirs):
            k = int(np.flatnonzero(mine.ravel() != theirs.ravel())[0])
            return f"{name}[{k}] {mine.ravel()[k]:g}, the env's {theirs.ravel()[k]:g}"
    return None


def _conversion_env(
    files: SB3Files, env_id: str | None, env_kwargs: dict[str, Any] | None
) -> tuple[str, dict[str, Any]]:
    """The env id and kwargs to record: the run's, where it records them (an ``env_id`` or
    ``env_kwargs`` given too must agree), else the given ones (both required)."""
    record = files.record
    if record is None:
        if env_id is None or not env_kwargs or "scenario" not in env_kwargs:
            raise ValueError(
                f"convert: {files.model} records no env (no run.json, nor the RL Zoo's "
                "args.yml and config.yml, beside it): give the env it was trained in with "
                "--env-id ID and --env-kwarg KEY=VALUE, at least scenario=NAME"
            )
        return env_id, dict(env_kwargs)
    if env_id is not None and env_id != record.env_id:
        raise ValueError(
            f"convert: {record.source} records env id {record.env_id!r}; --env-id {env_id!r} "
            "disagrees"
        )
    if env_kwargs is not None and env_kwargs != record.env_kwargs:
        raise ValueError(
            f"convert: {record.source} records env kwargs {record.env_kwargs!r}; "
            f"--env-kwarg gives {env_kwargs!r}"
        )
    return record.env_id, dict(record.env_kwargs)


def convert(
    src: str | Path,
    out_dir: str | Path | None = None,
    *,
    trust: bool = False,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    remove_sb3: bool = False,
) -> dict[str, Any]:
    """Write the safe format of SB3's own files at ``src`` to ``out_dir`` (default: beside
    the model zip) and check that it acts as the SB3 model; returns what was checked.

    ``src``: a ``cmg-gym train`` run directory or its ``best/``, an RL Zoo run directory
    (its final model) or any model or checkpoint zip of either, or a plain
    ``model.save()`` zip with its ``vecnormalize.pkl`` beside it, if any (see
    :mod:`training.agents.sb3_files`). Loading them runs their code, so ``trust=True`` is
    required. The env id and kwargs come from what the run records; where nothing does,
    ``env_id`` and ``env_kwargs`` (with the scenario) are required. The model's spaces
    must equal that env's. The exported agent must act exactly as the SB3 model when
    rebuilt in SB3, and within float32 rounding of it through
    :mod:`training.agents.inference`. ``remove_sb3`` (in place only) then deletes the SB3 files.
    A manifest beside the output is rewritten. Every failure is a one-line
    ``ValueError`` naming the file.
    """
    src = Path(src)
    files = find_sb3_files(src)
    if not trust:
        raise ValueError(
            f"convert: {files.model} is SB3's own format, which can run arbitrary code when "
            "loaded; convert only files you trust, with trust=True (--trust)"
        )
    env_id, env_kwargs = _conversion_env(files, env_id, env_kwargs)
    try:
        env = acting_env(env_id, env_kwargs)
    except ValueError as exc:
        raise ValueError(f"convert: {files.model}: {exc}") from None
    out = Path(out_dir) if out_dir is not None else files.model.parent
    in_place = out.resolve() == files.model.parent.resolve()
    if remove_sb3 and not in_place:
        raise ValueError("convert: --remove-sb3 only when converting in place (no --out)")
    print(f"convert: loading SB3 files {files.model} (trusted: this runs their code)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeAgentWarning)
        model, vn, record = load_model(files.model, trust=True)
    for what, mine, theirs in (
        ("observation", model.observation_space, env.observation_space),
        ("action", model.action_space, env.action_space),
    ):
        differs = _box_differs(mine, theirs)
        if differs is not None:
            raise ValueError(
                f"convert: {files.model}'s {what} space is not that of {env_id} with "
                f"env_kwargs {env_kwargs}: {differs} (another env id or kwargs?)"
            )
    from training.agents.format import ALGOS

    algo = next(k for k, c in ALGOS.items() if isinstance(model, c))
    normalization = ObsNormalization.from_vec_normalize(vn)
    try:
        export_agent(
            model.policy,
            algo,
            out,
            env_id=env_id,
            env_kwargs=env_kwargs,
            normalization=normalization,
            num_timesteps=model.num_timesteps,
            residual=record.residual if record is not None else None,
            residual_scale=record.residual_scale if record is not None else None,
            action_map=record.action_map if record is not None else None,
            residual_projection=record.residual_projection if record is not None else None,
        )
    except ValueError as exc:
        raise ValueError(f"convert: {files.model}: {exc}") from None
    if in_place and record is not None and record.source.name == RUN_FILE:
        _add_env_id(record.source, env_id)
        _add_env_id(record.source.parent / "summary.json", env_id)
    if (out.parent / MANIFEST_FILE).is_file():
        write_manifest(out.parent)
    check = _check_conversion(model, vn, out)
    removed = []
    if remove_sb3:
        for f in (files.model, files.vecnormalize):
            if f is not None and f.is_file():
                f.unlink()
                removed.append(f.name)
        if (out.parent / MANIFEST_FILE).is_file():
            write_manifest(out.parent)
    return {
        "agent": str(out),
        "model": str(files.model),
        "vecnormalize": str(files.vecnormalize) if files.vecnormalize is not None else None,
        "recorded_by": str(record.source) if record is not None else None,
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "residual": record.residual if record is not None else None,
        "action_map": record.action_map if record is not None else None,
        "num_timesteps": int(model.num_timesteps),
        **check,
        "removed": removed,
    }


def _check_conversion(model: Any, vn: Any, out: Path) -> dict[str, Any]:
    """Actions of the exported agent against the SB3 model's on :data:`CHECK_OBSERVATIONS`
    observations: equal to the bit when rebuilt in SB3, within float32 rounding through
    the compiled path; ``ValueError`` otherwise."""
    meta, policy, safe_norm = load_agent(out)
    space = model.observation_space
    obs = np.random.default_rng(0).uniform(
        space.low, space.high, (CHECK_OBSERVATIONS, *space.shape)
    )
    obs = obs.astype(np.float32)
    expected, _ = model.predict(
        vn.normalize_obs(obs).astype(np.float32) if vn is not None else obs, deterministic=True
    )
    got, _ = policy.predict(
        safe_norm.apply(obs).astype(np.float32) if safe_norm is not None else obs,
        deterministic=True,
    )
    if not np.array_equal(expected, got):
        raise ValueError(
            f"convert: {out}: the exported agent's actions differ from the SB3 model's "
            f"by up to {np.max(np.abs(expected - got)):.3g}"
        )
    _, state, _ = load_agent_files(out)
    compiled = agent_policy(meta, state, safe_norm, f"convert: {out}")
    flat = obs.reshape(len(obs), -1)
    fast, _ = compiled.predict(obs)
    # SB3's policy acts in the agent's units; the env saw them through its action map
    if not meta.action_map.is_identity:
        expected = meta.action_map.apply(expected)
    diff = np.abs(fast.reshape(len(obs), -1) - expected.reshape(len(obs), -1))
    bound = rounding_bound(compiled.actor, flat)
    if np.any(diff > bound):
        raise ValueError(
            f"convert: {out}: the compiled forward pass differs from the SB3 model by up to "
            f"{diff.max():.3g}, beyond float32 rounding"
        )
    return {
        "checked_observations": CHECK_OBSERVATIONS,
        "actions_equal": True,
        "compiled_max_difference": float(diff.max()),
    }


# -- the command-line arguments of a conversion ------------------------------------------------


def parse_env_kwargs(items: list[str] | None) -> dict[str, Any] | None:
    """``--env-kwarg KEY=VALUE`` items as the env kwargs to record (``None`` if none):
    values are Python literals (``model_uncertainty={'inertia': 0.2}``), else strings.
    ``scenario`` is allowed here: it is part of what an agent was trained on."""
    from baselines.cli_evaluate import parse_env_kwargs as parse_overrides

    if not items:
        return None
    scenario = [i for i in items if i.partition("=")[0].strip() == "scenario"]
    out = parse_overrides([i for i in items if i not in scenario])
    for item in scenario:
        raw = item.partition("=")[2].strip()
        try:
            out["scenario"] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            out["scenario"] = raw
    return out


def add_conversion_arguments(parser: argparse.ArgumentParser) -> None:
    """``--trust``, ``--env-id`` and ``--env-kwarg`` of a conversion from SB3's files."""
    parser.add_argument(
        "--trust",
        action="store_true",
        help="load SB3's own files (zip, vecnormalize.pkl), which can run code: only files you trust",
    )
    parser.add_argument(
        "--env-id", default=None, help="the env id it was trained in, where its files record none"
    )
    parser.add_argument(
        "--env-kwarg", action="append", default=None, metavar="KEY=VALUE",
        help="an env kwarg it was trained with (repeatable; at least scenario=NAME), where "
        "its files record none",
    )  # fmt: skip


def conversion_env(args: argparse.Namespace) -> tuple[str | None, dict[str, Any] | None]:
    """``(env_id, env_kwargs)`` given on the command line."""
    return args.env_id, parse_env_kwargs(args.env_kwarg)
