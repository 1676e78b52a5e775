"""Ship trained agents in the safe format, and convert SB3 runs to it.

``python -m training.ship RUN_DIR NAME [--model final|best] [--wall-time-s S] [--trust]``
copies a run's final (or ``best/``) agent into ``training/pretrained/<NAME>/``:
``agent.json``, ``policy.safetensors``, ``normalization.json`` (the safe format of
:mod:`training.agent_format`), ``config.yml``, ``run.json``, ``COMMAND`` (the run's
command lines, one per line) and a ``summary.json`` recomputed for the copied agent
(the fixed evaluation set of training and the paper-slew check), so the shipped
summary describes exactly the shipped agent, also when it is the ``best/`` snapshot.
Then it rewrites ``training/pretrained/MANIFEST.json``. A run from before the safe
format is converted first, which needs ``--trust`` (it unpickles the run's files).

``python -m training.ship convert DIR [DIR ...] [--remove-sb3]`` writes the safe format
beside SB3's files in each DIR (a run directory, its ``best/``, an agent directory):
it loads ``model.zip`` and ``vecnormalize.pkl``, which runs their code, so only for
files you trust; exports; and checks that the exported agent's actions equal the SB3
model's. ``--remove-sb3`` then deletes the SB3 files. A manifest beside DIR is rewritten.

``python -m training.ship manifest [ROOT]`` rewrites ``ROOT/MANIFEST.json`` (default
``training/pretrained``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from cmg_gym.io import write_json, write_text
from training.agent_format import (
    AGENT_FILE,
    MANIFEST_FILE,
    NORMALIZATION_FILE,
    WEIGHTS_FILE,
    ObsNormalization,
    export_agent,
    write_manifest,
)
from training.agents import (
    DEFAULT_ENV_ID,
    PRETRAINED_DIR,
    UnsafeAgentWarning,
    load_agent,
    load_model,
    read_run_json,
)
from training.train import final_evaluation, paper_slew_check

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


def convert(agent_dir: str | Path, remove_sb3: bool = False) -> dict[str, Any]:
    """Write the safe format beside the SB3 files of ``agent_dir`` (trusted: they are
    unpickled) and check it acts exactly as the SB3 model; returns what was checked."""
    agent_dir = Path(agent_dir)
    print(f"convert: loading SB3 files of {agent_dir} (trusted: this runs their code)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeAgentWarning)
        model, vn, run = load_model(agent_dir, trust=True)
    if not isinstance(run.get("env_kwargs"), dict):
        raise ValueError(f"convert: {agent_dir} has no run.json with env_kwargs beside it")
    env_id = str(run.get("env_id", DEFAULT_ENV_ID))
    algo = run.get("algo") or type(model).__name__.lower()
    normalization = ObsNormalization.from_vec_normalize(vn)
    export_agent(
        model.policy,
        algo,
        agent_dir,
        env_id=env_id,
        env_kwargs=run["env_kwargs"],
        normalization=normalization,
        num_timesteps=model.num_timesteps,
        residual=run.get("residual"),
        residual_scale=run.get("residual_scale"),
    )
    _add_env_id(agent_dir / "run.json", env_id)
    _add_env_id(agent_dir / "summary.json", env_id)
    if (agent_dir.parent / MANIFEST_FILE).is_file():
        write_manifest(agent_dir.parent)
    _, policy, safe_norm = load_agent(agent_dir)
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
            f"convert: {agent_dir}: the exported agent's actions differ from the SB3 model's "
            f"by up to {np.max(np.abs(expected - got)):.3g}"
        )
    removed = []
    if remove_sb3:
        for name in SB3_FILES:
            if (agent_dir / name).is_file():
                (agent_dir / name).unlink()
                removed.append(name)
        if (agent_dir.parent / MANIFEST_FILE).is_file():
            write_manifest(agent_dir.parent)
    return {
        "agent": str(agent_dir),
        "algo": algo,
        "env_id": env_id,
        "num_timesteps": int(model.num_timesteps),
        "checked_observations": CHECK_OBSERVATIONS,
        "actions_equal": True,
        "removed": removed,
    }


def ship(
    run_dir: str | Path,
    name: str,
    model: str = "final",
    wall_time_s: float | None = None,
    trust: bool = False,
    root: Path = PRETRAINED_DIR,
) -> dict[str, Any]:
    """Copy the run's final (or best) agent into ``root/name`` and write its summary."""
    if model not in ("final", "best"):
        raise ValueError(f"model: 'final' or 'best', got {model!r}")
    run_dir = Path(run_dir)
    src = run_dir if model == "final" else run_dir / "best"
    if not (src / AGENT_FILE).is_file():
        if not trust:
            raise ValueError(
                f"ship: {src} has no {AGENT_FILE} (a run from before the safe format); "
                "pass --trust to convert its SB3 files (this unpickles them)"
            )
        convert(src)
    run = read_run_json(run_dir / "run.json")
    if not run:
        raise FileNotFoundError(f"ship: {run_dir / 'run.json'} not found")
    meta, _, _ = load_agent(src)
    dest = root / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in (*SB3_FILES, NORMALIZATION_FILE):
        (dest / f).unlink(missing_ok=True)
    for f in (WEIGHTS_FILE, NORMALIZATION_FILE, AGENT_FILE):
        if (src / f).is_file():
            shutil.copy(src / f, dest / f)
    shutil.copy(run_dir / "config.yml", dest / "config.yml")
    write_json(dest / "run.json", {**run, "env_id": meta.env_id})
    write_text(dest / "COMMAND", "\n".join(run["commands"]) + "\n")
    write_manifest(root)
    summary = {
        "algo": run["algo"],
        "env_id": meta.env_id,
        "residual": run["residual"],
        "model": model,
        "timesteps": meta.num_timesteps,
        "n_envs": run["n_envs"],
        "vec_env": run["vec_env"],
        "wall_time_s": float(wall_time_s if wall_time_s is not None else run["wall_time_s"]),
        "seed": run["seed"],
        "env_kwargs": meta.env_kwargs,
        **final_evaluation(dest, run["eval_episodes"]),
        **paper_slew_check(dest),
        "command": run["commands"][0],
        "commands": run["commands"],
    }
    write_json(dest / "summary.json", summary)
    write_manifest(root)
    return summary


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["convert"]:
        parser = argparse.ArgumentParser(
            prog="python -m training.ship convert",
            description="write the safe agent format beside trusted SB3 files",
        )
        parser.add_argument("dirs", nargs="+", metavar="DIR")
        parser.add_argument(
            "--remove-sb3", action="store_true", help="delete model.zip and vecnormalize.pkl"
        )
        args = parser.parse_args(argv[1:])
        out: Any = [convert(d, args.remove_sb3) for d in args.dirs]
    elif argv[:1] == ["manifest"]:
        parser = argparse.ArgumentParser(
            prog="python -m training.ship manifest", description="rewrite ROOT/MANIFEST.json"
        )
        parser.add_argument("root", nargs="?", default=str(PRETRAINED_DIR))
        out = {"manifest": str(write_manifest(parser.parse_args(argv[1:]).root))}
    else:
        parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
        parser.add_argument("run_dir")
        parser.add_argument("name")
        parser.add_argument("--model", choices=("final", "best"), default="final")
        parser.add_argument(
            "--wall-time-s",
            type=float,
            default=None,
            help="wall time to record (default run.json's)",
        )
        parser.add_argument(
            "--trust", action="store_true", help="convert a run without agent.json (unpickles it)"
        )
        args = parser.parse_args(argv)
        out = ship(args.run_dir, args.name, args.model, args.wall_time_s, args.trust)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
