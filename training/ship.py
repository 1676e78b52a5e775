"""Ship trained agents in the safe format, and convert SB3 runs to it.

``python -m training.ship RUN_DIR NAME [--model final|best] [--wall-time-s S] [--trust]``
copies a run's final (or ``best/``) agent into ``training/pretrained/<NAME>/``:
``agent.json``, ``policy.safetensors``, ``normalization.json`` (the safe format of
:mod:`training.agents.format`), ``config.yml``, ``run.json``, ``COMMAND`` (the run's
command lines, one per line) and a ``summary.json`` recomputed for the copied agent
(the fixed evaluation set of training and the paper-slew check), so the shipped
summary describes exactly the shipped agent, also when it is the ``best/`` snapshot.
Then it rewrites ``training/pretrained/MANIFEST.json``. A run from before the safe
format is converted first, which needs ``--trust`` (it unpickles the run's files).

``python -m training.ship convert DIR_OR_ZIP [...] --trust [--env-id ID] [--env-kwarg
K=V] [--remove-sb3]`` writes the safe format beside SB3's files in each place (a
``cmg-gym train`` run directory, its ``best/``, an RL Zoo run directory, a model zip):
:func:`convert` loads the model zip and its ``VecNormalize`` pickle, which runs their
code, so only for files you trust; reads the env id and kwargs from what the run records
(``run.json``, the Zoo's ``args.yml`` and ``config.yml``; a plain zip needs ``--env-id``
and ``--env-kwarg``); exports; and checks that the exported agent's actions equal the
SB3 model's. ``--remove-sb3`` then deletes the SB3 files. A manifest beside DIR is
rewritten. ``cmg-gym export SRC --trust --out DIR`` does the same into another directory.

``python -m training.ship manifest [ROOT]`` rewrites ``ROOT/MANIFEST.json`` (default
``training/pretrained``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from cmg_gym.io import write_json, write_text
from training.agents.convert import SB3_FILES, add_conversion_arguments, conversion_env, convert
from training.agents.format import (
    AGENT_FILE,
    NORMALIZATION_FILE,
    WEIGHTS_FILE,
    write_manifest,
)
from training.agents.loading import (
    PRETRAINED_DIR,
    load_agent,
)
from training.agents.sb3_files import read_run_json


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
        convert(src, trust=True)
    from training.learning.train import final_evaluation, paper_slew_check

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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        out = _run(argv)
    except (ValueError, FileNotFoundError) as exc:
        print(f"ship: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=2))
    return 0


def _run(argv: list[str]) -> Any:
    if argv[:1] == ["convert"]:
        parser = argparse.ArgumentParser(
            prog="python -m training.ship convert",
            description="write the safe agent format beside trusted SB3 files, in place "
            "(cmg-gym export converts to another directory)",
        )
        parser.add_argument("dirs", nargs="+", metavar="DIR_OR_ZIP")
        add_conversion_arguments(parser)
        parser.add_argument(
            "--remove-sb3", action="store_true", help="delete the model zip and its statistics"
        )
        args = parser.parse_args(argv[1:])
        env_id, env_kwargs = conversion_env(args)
        return [
            convert(
                d,
                trust=args.trust,
                env_id=env_id,
                env_kwargs=env_kwargs,
                remove_sb3=args.remove_sb3,
            )
            for d in args.dirs
        ]
    if argv[:1] == ["manifest"]:
        parser = argparse.ArgumentParser(
            prog="python -m training.ship manifest", description="rewrite ROOT/MANIFEST.json"
        )
        parser.add_argument("root", nargs="?", default=str(PRETRAINED_DIR))
        return {"manifest": str(write_manifest(parser.parse_args(argv[1:]).root))}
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
    return ship(args.run_dir, args.name, args.model, args.wall_time_s, args.trust)


if __name__ == "__main__":
    sys.exit(main())
